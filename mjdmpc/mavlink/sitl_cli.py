"""``mjdmpc sitl``: the command line of the SITL-style MuJoCo vehicles (:mod:`mjdmpc.mavlink.sitl`).

``python -m mjdmpc.mavlink.sitl_cli SCENARIO --listen URL`` runs it without the ``mjdmpc`` command.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import signal
import sys
from collections.abc import Sequence
from pathlib import Path

from bridge import LinkError
from mjdmpc import scenario
from mjdmpc.mavlink.sitl import PAPER_V_MAX, SitlSettings, SitlVehicles, limits_for


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f"expected a positive finite number, got {text!r}")
    return value


def _add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", help="a built-in name (see `mjdmpc scenarios`) or a .toml file")
    parser.add_argument(
        "--listen",
        default="udpin:127.0.0.1:14540",
        metavar="URL",
        help="mavutil connection string to serve (default: udpin:127.0.0.1:14540; port 0 picks "
        "a free one, printed at start)",
    )
    parser.add_argument(
        "--rate-hz",
        type=_positive,
        default=50.0,
        help="LOCAL_POSITION_NED and ATTITUDE rate per UAV [Hz], dividing 100 (default: 50)",
    )
    parser.add_argument("--tlog", type=Path, metavar="PATH", help="record the link to this .tlog")
    parser.add_argument(
        "--duration", type=_positive, metavar="S", help="stop after S seconds (default: Ctrl-C)"
    )
    parser.add_argument(
        "--v-max",
        type=_positive,
        default=PAPER_V_MAX,
        metavar="M/S",
        help="per-axis body velocity bound [m/s]; world setpoints beyond sqrt(3) times it are "
        "clamped and counted (default: 2.5, the paper's)",
    )
    parser.add_argument(
        "--failsafe-s",
        type=_positive,
        default=0.5,
        metavar="S",
        help="setpoint silence after which a UAV brakes and hovers [s] (default: 0.5)",
    )


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``sitl`` command to the ``mjdmpc`` command's subparsers.

    Returns:
        The new subparser (its ``func`` default runs the command and returns the exit status).
    """
    parser = subparsers.add_parser(
        "sitl",
        help="serve a scenario's UAVs in MuJoCo over MAVLink, like a PX4 SITL",
        description="Fly a scenario's UAVs in MuJoCo in real time, each answering to its "
        "MAVLink system id (1..n): SET_POSITION_TARGET_LOCAL_NED in, HEARTBEAT, "
        "LOCAL_POSITION_NED and ATTITUDE out. Prints its counters on exit.",
    )
    _add_arguments(parser)
    parser.set_defaults(func=cmd_sitl)
    return parser


def cmd_sitl(args: argparse.Namespace) -> int:
    """Run ``mjdmpc sitl`` from parsed arguments; prints the address, then the counters."""
    scn = scenario.load(args.scenario)
    settings = SitlSettings(
        limits=limits_for(args.v_max), failsafe_s=args.failsafe_s, telemetry_hz=args.rate_hz
    )
    sitl = SitlVehicles(args.listen, scn.starts, scn.attitudes[:, 2], settings, tlog_path=args.tlog)
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    with sitl:
        address = sitl.local_address
        where = f"{address[0]}:{address[1]}" if address is not None else sitl.url
        print(f"mjdmpc sitl: {scn.name}, system ids 1..{sitl.n}, on {where}", flush=True)
        for sig in handlers:
            signal.signal(sig, lambda *_: sitl.request_stop())
        try:
            sitl.run_for(math.inf if args.duration is None else args.duration)
        finally:
            for sig, handler in handlers.items():
                signal.signal(sig, handler)
            print(json.dumps(sitl.stats().as_dict(), indent=2), flush=True)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m mjdmpc.mavlink.sitl_cli SCENARIO --listen URL ...``: exit status 0, or 2 on bad
    input."""
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    parser = argparse.ArgumentParser(
        prog="mjdmpc sitl", description="Serve a scenario's UAVs in MuJoCo over MAVLink."
    )
    _add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return cmd_sitl(args)
    except (LinkError, ValueError) as exc:
        print(f"mjdmpc sitl: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
