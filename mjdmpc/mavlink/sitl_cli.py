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
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TypeVar

from bridge import LinkError, LinkSigning
from mjdmpc import scenario
from mjdmpc.arguments import positive_float
from mjdmpc.mavlink.access import AcceptEntry, parse_accept
from mjdmpc.mavlink.commander import CommanderSettings
from mjdmpc.mavlink.geodetic import PX4_SITL_ORIGIN, GeodeticOrigin
from mjdmpc.mavlink.peer_link import parse_address
from mjdmpc.mavlink.px4_autopilot import Px4Settings
from mjdmpc.mavlink.sitl import (
    PAPER_V_MAX,
    SitlAutopilot,
    SitlSettings,
    SitlVehicles,
    limits_for,
)
from mjdmpc.sim import vehicles

T = TypeVar("T")

PORTS_HELP = """\
Connecting, either way:
  a client that dials (MAVSDK udpout://127.0.0.1:14540, pymavlink udpout:): the SITL listens
    (--listen udpin:127.0.0.1:14540) and answers whoever writes to it;
  a client that listens (MAVSDK udpin://0.0.0.0:14540, PX4's convention): the SITL binds its
    own port and sends there from the start, as PX4 SITL instance i does (local port
    14580+i, offboard API at 14540+i):
      --listen udpin:127.0.0.1:14580 --send-to 127.0.0.1:14540
All vehicles share the one link; vehicle i answers as system id i+1, component 1."""


def _typed(parse: Callable[[str], T]) -> Callable[[str], T]:
    """An argparse type from a parser that raises ValueError (shown as a usage error)."""

    def convert(text: str) -> T:
        try:
            return parse(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    return convert


def _add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", help="a built-in name (see `mjdmpc scenarios`) or a .toml file")
    parser.add_argument(
        "--vehicle",
        metavar="PATH_OR_NAME",
        help="MuJoCo vehicle of every UAV: a built-in name (see `mjdmpc vehicles`) or a "
        "multirotor MJCF (default: the scenario's, else quadrotor)",
    )
    parser.add_argument(
        "--listen",
        default="udpin:127.0.0.1:14540",
        metavar="URL",
        help="mavutil connection string to serve (default: udpin:127.0.0.1:14540; port 0 picks "
        "a free one, printed at start)",
    )
    parser.add_argument(
        "--send-to",
        action="append",
        type=_typed(parse_address),
        default=[],
        metavar="HOST:PORT",
        help="also send to this address from the start, so a client that listens connects "
        "(PX4's way; needs a udpin: --listen; may be repeated)",
    )
    parser.add_argument(
        "--autopilot",
        choices=[kind.value for kind in SitlAutopilot],
        default=SitlAutopilot.PX4.value,
        help="px4: a PX4 stand-in (boots disarmed; arm, modes, takeoff, land, offboard rules, "
        "only its controller flies it); plain: always armed, setpoints from anyone, no "
        "commands (default: px4)",
    )
    parser.add_argument(
        "--accept",
        type=_typed(parse_accept),
        default=(),
        metavar="SYSID[:COMPID],...",
        help="px4: sources that may always fly the vehicles; without it, the source that arms "
        "a vehicle (or takes it into offboard) is its only controller until it disarms",
    )
    parser.add_argument(
        "--origin",
        type=_typed(GeodeticOrigin.parse),
        default=PX4_SITL_ORIGIN,
        metavar="LAT,LON,ALT",
        help="px4: geodetic point of the world origin [deg, deg, m AMSL] for "
        "GLOBAL_POSITION_INT and HOME_POSITION (default: PX4's SITL home, "
        "47.397742,8.545594,488)",
    )
    parser.add_argument(
        "--offboard-loss-s",
        type=positive_float,
        default=CommanderSettings().offboard_loss_s,
        metavar="S",
        help="px4: offboard setpoint silence after which a vehicle holds (COM_OF_LOSS_T) [s] "
        "(default: 1)",
    )
    parser.add_argument(
        "--rate-hz",
        type=positive_float,
        default=50.0,
        help="LOCAL_POSITION_NED and ATTITUDE rate per UAV [Hz], dividing 100 (default: 50)",
    )
    parser.add_argument("--tlog", type=Path, metavar="PATH", help="record the link to this .tlog")
    parser.add_argument(
        "--signing-key",
        "--mavlink-key",
        dest="signing_key",
        type=Path,
        metavar="PATH",
        help="MAVLink 2 signing: sign every frame sent with this key (a file of 64 hex digits "
        "or 32 raw bytes, the run command's --mavlink-key) and drop and count unsigned or badly "
        "signed frames",
    )
    parser.add_argument(
        "--duration",
        type=positive_float,
        metavar="S",
        help="stop after S seconds (default: Ctrl-C)",
    )
    parser.add_argument(
        "--v-max",
        type=positive_float,
        default=PAPER_V_MAX,
        metavar="M/S",
        help="per-axis body velocity bound [m/s]; world setpoints beyond sqrt(3) times it are "
        "clamped and counted (default: 2.5, the paper's)",
    )
    parser.add_argument(
        "--failsafe-s",
        type=positive_float,
        default=0.5,
        metavar="S",
        help="plain: setpoint silence after which a UAV brakes and hovers [s] (default: 0.5)",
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
        "MAVLink system id (1..n) as a PX4 autopilot would (or, with --autopilot plain, as a "
        "bare setpoint endpoint). Prints its counters on exit.",
        epilog=PORTS_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _add_arguments(parser)
    parser.set_defaults(func=cmd_sitl)
    return parser


def _signing(path: Path | None) -> LinkSigning | None:
    """The signing ``--signing-key`` asks for; ValueError names the flag and the file."""
    if path is None:
        return None
    try:
        return LinkSigning.from_key_file(path)
    except ValueError as exc:
        raise ValueError(f"--signing-key: {exc}") from None


def cmd_sitl(args: argparse.Namespace) -> int:
    """Run ``mjdmpc sitl`` from parsed arguments; prints the address, then the counters."""
    scn = scenario.load(args.scenario)
    signing = _signing(args.signing_key)
    accept: tuple[AcceptEntry, ...] = args.accept
    commander = CommanderSettings(offboard_loss_s=args.offboard_loss_s, accept=accept)
    settings = SitlSettings(
        autopilot=SitlAutopilot(args.autopilot),
        px4=Px4Settings(commander=commander, origin=args.origin),
        limits=limits_for(args.v_max),
        failsafe_s=args.failsafe_s,
        telemetry_hz=args.rate_hz,
    )
    chosen = args.vehicle if args.vehicle is not None else scn.vehicles or None
    sitl = SitlVehicles(
        args.listen,
        scn.starts,
        scn.attitudes[:, 2],
        settings,
        tlog_path=args.tlog,
        send_to=tuple(args.send_to),
        model_path=[entry.path for entry in vehicles.fleet(chosen, scn.n)],
        signing=signing,
    )
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    with sitl:
        address = sitl.local_address
        where = f"{address[0]}:{address[1]}" if address is not None else sitl.url
        peers = "".join(f", sending to {host}:{port}" for host, port in args.send_to)
        signed = ", signed" if signing is not None else ""
        print(
            f"mjdmpc sitl: {scn.name} ({args.autopilot}), system ids 1..{sitl.n}{peers}"
            f"{signed}, on {where}",
            flush=True,
        )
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
        prog="mjdmpc sitl",
        description="Serve a scenario's UAVs in MuJoCo over MAVLink, as PX4 would.",
        epilog=PORTS_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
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
