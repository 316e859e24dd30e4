"""What the centralized MPC relaxes and what its solves cost, per scenario (prints figures).

Each case flies the safe preset's centralized MPC on the kinematic plant in this process, one
after the other: outcome, flight time and minimum separation, the steps whose hard separation
constraints were relaxed (the elastic problem), the hand-overs from the compiled solver to
IPOPT, the median step and the run's wall time (docs/centralized.md, "Negative curvature
before any relaxation"; with swap-30 and swap-50 and a --t-max, "Beyond 20 UAVs").

    python benchmarks/centralized_relaxed.py [CASE ...] [--t-max T]
        (default: wall-5 grid-2 paper-2..5, 60 s)
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mjdmpc import runner, scenario  # noqa: E402
from mjdmpc.runner import ControllerKind, RunRequest  # noqa: E402

CASES = ("wall-5", "grid-2", "paper-2", "paper-3", "paper-4", "paper-5")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("cases", nargs="*", default=list(CASES), help="scenarios to fly")
    ap.add_argument("--t-max", type=float, default=60.0, help="simulated seconds per run")
    args = ap.parse_args()
    print(
        "| case | outcome | flight | min separation | relaxed steps | to IPOPT | step median "
        "| wall |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for name in args.cases:
        req = RunRequest(scenario.load(name), ControllerKind.CENTRALIZED, "safe", t_max=args.t_max)
        t0 = time.perf_counter()
        s = runner.execute(req, progress=False).summary()
        wall = time.perf_counter() - t0
        flight = "-" if s["flight_time_s"] is None else f"{s['flight_time_s']:.2f} s"
        print(
            f"| {name} | {s['outcome']} | {flight} | {s['min_separation_m']:.3f} m | "
            f"{s['relaxed_steps']} of {s['steps']} | {s['reference_solves']} | "
            f"{1e3 * s['step_time_s']['median']:.1f} ms | {wall:.1f} s |",
            flush=True,
        )


if __name__ == "__main__":
    main()
