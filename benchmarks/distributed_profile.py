"""Where the distributed step's time goes: wall time of each part over a run's first steps.

    python benchmarks/distributed_profile.py [--steps 60] [--plant mujoco] [SCENARIO]
        (default swap-200, kinematic plant)

Flies the scenario's first ``--steps`` control steps (safe preset) with a
timer around each part of the compiled path (the agents' batched solves, the team's views of
its pairs, the IPOPT finishes and the building of their problems, the neighbour search, the
predictions) and prints each part's total, its share of the steps' time and its calls; then the
run's median step (and quartiles: where a crowd takes half of the steps, the median falls between
the crowded steps and the others, and moves with either) and peak resident memory (getrusage
maxrss), and its outcome: arrivals, flight
time, minimum separation, relaxed steps, IPOPT hand-overs and the largest pitch.
"""

from __future__ import annotations

import argparse
import collections
import resource
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from controllers.mpc import distributed, neighbours  # noqa: E402
from controllers.solvers import gauss_newton_native  # noqa: E402
from mjdmpc import runner, scenario  # noqa: E402

PARTS = (
    (distributed.DistributedMPC, "step", "step (all of it)"),
    (gauss_newton_native.NativeGaussNewton, "solve", "agents' batched solves (C)"),
    (distributed.DistributedMPC, "_team_views", "team views of the pairs"),
    (distributed.DistributedMPC, "_finish", "IPOPT finishes"),
    (distributed.ProblemCache, "get", "  of which building problems"),
    (neighbours, "neighbour_arrays", "neighbour search"),
    (gauss_newton_native.NativeGaussNewton, "predict", "predictions (C)"),
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", nargs="?", default="swap-200")
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--plant", choices=("kinematic", "mujoco"), default="kinematic")
    args = ap.parse_args()
    if args.steps < 1:
        ap.error(f"--steps must be at least 1, got {args.steps}")
    total: dict[str, float] = collections.defaultdict(float)
    calls: dict[str, int] = collections.defaultdict(int)

    def timed(f, label):
        def g(*a, **k):
            t0 = time.perf_counter()
            try:
                return f(*a, **k)
            finally:
                total[label] += time.perf_counter() - t0
                calls[label] += 1

        return g

    for owner, name, label in PARTS:
        setattr(owner, name, timed(getattr(owner, name), label))
    req = runner.RunRequest(scenario.load(args.scenario), runner.ControllerKind.DISTRIBUTED)
    params, _ = req.parameters()
    req = runner.RunRequest(
        req.scenario, req.controller, plant=args.plant, t_max=args.steps * params.T_c
    )
    run = runner.execute(req, progress=False)
    summary = run.summary()
    max_pitch = float(np.abs(run.recorder.arrays()["states"][..., 4]).max())
    steps = total["step (all of it)"]
    print(
        f"{args.scenario} on the {args.plant} plant, first {summary['steps']} steps: "
        f"{steps:.1f} s in the steps"
    )
    for _, _, label in PARTS:
        share = total[label] / steps if steps else 0.0
        print(f"  {label:30} {total[label]:8.2f} s  {share:6.1%}  {calls[label]:6d} calls")
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    median = summary["step_time_s"]["median"] * 1e3
    q1, q3 = np.percentile(run.recorder.arrays()["step_time_s"], [25, 75]) * 1e3
    print(
        f"median step {median:.1f} ms (quartiles {q1:.1f} and {q3:.1f} ms); "
        f"peak resident memory {rss:.0f} MiB"
    )
    flight = summary["flight_time_s"]
    print(
        f"{summary['outcome']}: {sum(t is not None for t in summary['arrival_times_s'])} of "
        f"{summary['n']} arrived, flight {'-' if flight is None else f'{flight:.2f} s'}, "
        f"min separation {summary['min_separation_m']:.4f} m, "
        f"{summary['relaxed_steps']} relaxed steps, {summary['reference_solves']} IPOPT "
        f"hand-overs; largest |pitch| {np.degrees(max_pitch):.2f} deg"
    )


if __name__ == "__main__":
    main()
