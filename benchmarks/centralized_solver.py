"""The centralized MPC's step, compiled interior-point solver against IPOPT (prints figures).

Each paper case n = 2..5 (and the --swap sizes of swap-N) flies its closed loop on the
kinematic plant twice, once per solver, one after the other in this one process: the median
step of each, their ratio, the outcomes (flight time, minimum separation), which should agree
within one control step and 1 cm (the compiled solver's acceptance criterion), and how many
solves the compiled solver handed to IPOPT.

--no-paper leaves the paper cases out; --t-max cuts each flight short (the medians then cover
its first seconds; a flight cut short is "not reached").

    python benchmarks/centralized_solver.py [--preset safe] [--swap 10 20] [--t-max 40]
        [--no-paper]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from controllers.solvers.nlp import Solver  # noqa: E402
from mjdmpc import presets, runner, scenario  # noqa: E402
from mjdmpc.runner import ControllerKind, RunRequest  # noqa: E402


def _fly(name: str, preset: str, solver: Solver, t_max: float) -> dict:
    req = RunRequest(
        scenario.load(name), ControllerKind.CENTRALIZED, preset=preset, t_max=t_max, solver=solver
    )
    return runner.execute(req, progress=False).summary()


def _outcome(s: dict) -> str:
    flight = "not reached" if s["flight_time_s"] is None else f"{s['flight_time_s']:6.2f} s"
    return f"{flight} / {s['min_separation_m']:.3f} m"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="safe", choices=sorted(presets.PRESETS))
    ap.add_argument("--swap", type=int, nargs="*", default=[], help="swap-N sizes to add")
    ap.add_argument("--t-max", type=float, default=40.0, help="simulated seconds per run")
    ap.add_argument("--no-paper", action="store_true", help="only the --swap cases")
    args = ap.parse_args()
    T_c = presets.get(args.preset).params_for("centralized").T_c
    paper = [] if args.no_paper else [f"paper-{n}" for n in range(2, 6)]
    names = paper + [f"swap-{n}" for n in args.swap]
    print(f"centralized MPC, {args.preset} preset: median step [ms] IPOPT -> compiled, outcome")
    for name in names:
        ref = _fly(name, args.preset, Solver.IPOPT, args.t_max)
        fast = _fly(name, args.preset, Solver.NATIVE, args.t_max)
        t_ref, t_fast = ref["step_time_s"]["median"], fast["step_time_s"]["median"]
        flights = ref["flight_time_s"], fast["flight_time_s"]
        same = abs(ref["min_separation_m"] - fast["min_separation_m"]) <= 0.01 and (
            flights == (None, None)  # both cut short by --t-max
            or (None not in flights and abs(flights[0] - flights[1]) <= T_c + 1e-9)
        )
        print(
            f"  {name:9s} {1e3 * t_ref:8.2f} -> {1e3 * t_fast:7.2f} ({t_ref / t_fast:4.1f}x)  "
            f"IPOPT {_outcome(ref)} | compiled {_outcome(fast)}  "
            f"{'same' if same else 'DIFFERENT'}; handed to IPOPT {fast['reference_solves']} "
            f"of {fast['steps']} steps",
            flush=True,
        )


if __name__ == "__main__":
    main()
