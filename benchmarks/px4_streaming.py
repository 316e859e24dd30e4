"""What keeps D on real PX4s that follow a streamed run (prints figures).

Flies paper-2's kinematic run streamed to two PX4 SITL instances (``../shared/px4-sitl``, fresh
ones for every flight, homes at paper-2's starts) in position + velocity mode with the offboard
takeover, once per case and round, the cases interleaved: without the run waiting for the
vehicles and with ``--max-lag`` tolerances, and with margins D_margin. Prints, per flight, the run's
wall time, the steps the run waited for the vehicles, the vehicles' closest approach (from
their own position estimates, placed by their homes) and how far each vehicle
lags behind the run in time (``tests.px4_fixtures.time_lags``: vehicles that lag alike keep the
run's separations, the difference of their lags moves them off them), then per case the median
and the range.

Usage: ``.venv/bin/python benchmarks/px4_streaming.py [--rounds 2] [--cases plain,max-lag-3,...]
[--load K]`` (K CPU-bound processes beside each flight, as ``mjdmpc bench --load``)
"""

from __future__ import annotations

import argparse
import logging
import statistics
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from bridge import SetpointMode  # noqa: E402
from mjdmpc import scenario  # noqa: E402
from mjdmpc.experiments.bench import busy_processes  # noqa: E402
from mjdmpc.mavlink.stream import FOLLOW_M, StreamSettings  # noqa: E402
from tests.px4_fixtures import PX4_SITL, fly_streamed, px4_instances  # noqa: E402

CASES = {
    # name: (--max-lag tolerance m or None, D_margin m)
    "plain": (None, 0.6),
    "max-lag-1": (1.0, 0.6),
    f"max-lag-{FOLLOW_M:g}": (FOLLOW_M, 0.6),
    "plain+margin-0.8": (None, 0.8),
    f"max-lag-{FOLLOW_M:g}+margin-0.8": (FOLLOW_M, 0.8),
    f"max-lag-{FOLLOW_M:g}+margin-1.0": (FOLLOW_M, 1.0),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=2, help="flights per case (default 2)")
    ap.add_argument("--cases", default=",".join(CASES), help="comma-separated case names")
    ap.add_argument(
        "--load", type=int, default=0, help="CPU-bound processes beside the flights (default 0)"
    )
    args = ap.parse_args()
    if not PX4_SITL.is_file():
        sys.exit(f"no PX4 SITL at {PX4_SITL}")
    names = args.cases.split(",")
    unknown = [n for n in names if n not in CASES]
    if unknown:
        sys.exit(f"--cases: unknown {unknown}; known: {list(CASES)}")
    logging.basicConfig(level=logging.WARNING)
    starts = scenario.load("paper-2").starts
    results: dict[str, list[float]] = {n: [] for n in names}
    print(
        "paper-2 kinematic run streamed to 2 PX4 SIH instances, position + velocity, takeover; "
        f"{args.load} CPU-bound processes beside"
    )
    for r in range(args.rounds):
        for name in names:
            follow, margin = CASES[name]
            settings = StreamSettings(
                mode=SetpointMode.POSITION_VELOCITY_LOCAL_NED,
                realtime=True,
                follow_m=follow,
            )
            with (
                tempfile.TemporaryDirectory() as tmp,
                px4_instances(Path(tmp), starts),
                busy_processes(args.load),
            ):
                flight = fly_streamed(settings, margin)
            run, f = flight["run"], flight["summary"]["follow"]
            held = "-" if f is None else f"{f['held_steps']} steps, {f['held_s']:.1f} s"
            lags = flight["lags"]
            spread = np.abs(lags[:, 0] - lags[:, 1])
            print(
                f"round {r + 1} {name:26s} run {run.outcome.value} {flight['run_s']:5.1f} s, "
                f"waited {held:16s} closest {flight['separation']:.3f} m, lag "
                f"{np.round(np.nanmedian(lags, axis=0), 2)} s, difference median "
                f"{np.nanmedian(spread):.2f} max {np.nanmax(spread):.2f} s",
                flush=True,
            )
            results[name].append((flight["separation"], float(np.nanmax(spread))))
    print("closest approach of the two vehicles (D = 2 m), largest difference of their lags:")
    print("median [min, max] over the rounds")
    for name, rows in results.items():
        seps, spreads = [r[0] for r in rows], [r[1] for r in rows]
        print(
            f"  {name:26s} {statistics.median(seps):.3f} m [{min(seps):.3f}, {max(seps):.3f}]"
            f"   {statistics.median(spreads):.2f} s [{min(spreads):.2f}, {max(spreads):.2f}]"
        )


if __name__ == "__main__":
    main()
