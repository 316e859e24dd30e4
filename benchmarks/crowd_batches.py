"""The compiled agent solver on a crowd's batches: every neighbour term against the screened
ones, and without its second-order stage (prints figures).

    python benchmarks/crowd_batches.py [SCENARIO] [--steps 90] [--every 25] [--skip 150]
        [--rounds 5] [--plant kinematic|mujoco]

Flies the scenario's first ``--steps`` control steps (safe preset, default solver, on the
kinematic plant or MuJoCo's), keeps every ``--every``-th batch the team hands to the compiled
solver after the first ``--skip`` (150: the crowd of swap-1000), then solves the kept batches
again on one thread with each setting in turn, ``--rounds`` times interleaved, and prints each
setting's median time per batch, its ratio to the screened default, whether its results are
those of the default bit for bit, and the solves it leaves unconverged (those IPOPT would
finish).
"""

from __future__ import annotations

import argparse
import copy
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from controllers.solvers import gauss_newton_native  # noqa: E402
from controllers.solvers.gauss_newton_native import NativeGaussNewton  # noqa: E402
from mjdmpc import runner, scenario  # noqa: E402

SETTINGS = (
    ("screened (default)", {}),
    ("every term", {"screen_radius": 0.0}),
    ("no second-order stage", {"second_max_iter": 0}),
)


def capture(
    name: str, steps: int, every: int, skip: int = 150, plant: str = "kinematic"
) -> tuple[list, object]:
    """The kept batches (the solver's arguments) of the flight's first ``steps`` steps."""
    kept, calls = [], [0]
    solve = NativeGaussNewton.solve

    def keeping(self, *args, **kwargs):
        calls[0] += 1
        if calls[0] > skip and calls[0] % every == 0:  # a copy: the team reuses its buffers
            kept.append(copy.deepcopy((args, kwargs)))
        return solve(self, *args, **kwargs)

    req = runner.RunRequest(scenario.load(name), runner.ControllerKind.DISTRIBUTED)
    params, _ = req.parameters()
    req = runner.RunRequest(req.scenario, req.controller, plant=plant, t_max=steps * params.T_c)
    NativeGaussNewton.solve = keeping
    try:
        runner.execute(req, progress=False)
    finally:
        NativeGaussNewton.solve = solve
    return kept, params


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", nargs="?", default="swap-1000")
    ap.add_argument("--steps", type=int, default=90)
    ap.add_argument("--every", type=int, default=25)
    ap.add_argument("--skip", type=int, default=150)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--plant", choices=("kinematic", "mujoco"), default="kinematic")
    args = ap.parse_args()
    for flag in ("steps", "every", "rounds"):
        if getattr(args, flag) < 1:
            ap.error(f"--{flag} must be at least 1, got {getattr(args, flag)}")
    if args.skip < 0:
        ap.error(f"--skip must be at least 0, got {args.skip}")
    batches, params = capture(args.scenario, args.steps, args.every, args.skip, args.plant)
    if not batches:
        raise SystemExit(f"no batch kept: fly more than {args.steps} steps or keep more often")
    agents = sum(len(a[0]) for a, _ in batches)
    rows = sum(int(a[6].counts.sum()) for a, _ in batches)
    print(
        f"{args.scenario} ({args.plant} plant): {len(batches)} batches of its first "
        f"{args.steps} steps, "
        f"{agents} agent solves, {rows / agents:.0f} neighbours an agent; one thread, "
        f"{args.rounds} rounds interleaved, medians"
    )
    solvers = [NativeGaussNewton(params, threads=1, **kw) for _, kw in SETTINGS]
    times = [[] for _ in SETTINGS]
    results = [None] * len(SETTINGS)
    for _ in range(args.rounds):
        for k, solver in enumerate(solvers):
            t0 = time.perf_counter()
            results[k] = [solver.solve(*a, **kw) for a, kw in batches]
            times[k].append((time.perf_counter() - t0) / len(batches))
    fields = ("x", "success", "iterations", "cost", "violation")
    default = results[0]
    base = np.median(times[0])
    for (label, _), t, out in zip(SETTINGS, times, results, strict=True):
        same = all(
            np.array_equal(getattr(a, f), getattr(b, f))
            for a, b in zip(out, default, strict=True)
            for f in fields
        )
        unconverged = sum(int((~b.success).sum()) for b in out)
        print(
            f"  {label:24} {np.median(t) * 1e3:8.1f} ms a batch ({np.median(t) / base:4.2f}x), "
            f"same as the default bit for bit: {same}, unconverged {unconverged} of {agents}"
        )
    print(
        f"(SCREEN_RADIUS {gauss_newton_native.SCREEN_RADIUS} m, "
        f"SECOND_MAX_ITER {gauss_newton_native.SECOND_MAX_ITER})"
    )


if __name__ == "__main__":
    main()
