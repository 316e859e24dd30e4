"""The compiled solver's settings on the recorded steps of one flight (prints figures).

Flies CASE (safe preset, kinematic plant, the default solver) for --t-max seconds, keeping each
step's problem as the centralized MPC builds it (state, last input, warm start, the pairs that
can meet), then solves every kept step with the compiled interior-point method and --max-iter
iterations in each setting of --settings: ``exact``, the exact Hessian with IPOPT's inertia
correction (``InteriorPointSettings()``); ``model``, the Gauss-Newton model where the exact
Hessian is not positive definite (``gauss_newton=True``); ``elastic``, the latter on the
elastic problem (every collision row relaxed at ``RELAX_WEIGHT``, as the MPC solves it beyond
20 UAVs where the hard problem does not converge; the worst row's violation printed as
``viol``). Per step: the status, iterations, time and cost of each (docs/centralized.md,
"Beyond 20 UAVs"). With --keep FILE the kept steps are written to FILE (.npz), or read from it
where it exists, so that two versions of the code replay the same problems without flying
again; the last column is a hash of each solution, equal where two versions compute the same
bits.

    python benchmarks/centralized_replay.py [CASE] [--t-max 4] [--max-iter 200]
        [--keep FILE] [--settings exact,model,elastic]
"""

from __future__ import annotations

import argparse
import hashlib
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from controllers.mpc import centralized, formulation  # noqa: E402
from controllers.mpc.centralized import CentralizedMPC  # noqa: E402
from controllers.solvers.interior_point import InteriorPointSettings  # noqa: E402
from controllers.solvers.team_problem import TeamStep  # noqa: E402
from mjdmpc import loop, presets, scenario  # noqa: E402
from mjdmpc.sim.plant import KinematicPlant  # noqa: E402


def _record(mpc: CentralizedMPC, scn: scenario.Scenario, t_max: float) -> list[tuple]:
    """(state, u_prev, warm start) of each step of the closed loop."""
    kept = []
    step = mpc.step

    def keep(state):
        kept.append((state.copy(), mpc.u_prev.copy(), None if mpc._warm is None else mpc._warm))
        return step(state)

    mpc.step = keep
    loop.run_closed_loop(mpc, KinematicPlant(scn.initial_state(), mpc.params.T_c), scn.goals,
                         t_max=t_max)  # fmt: skip
    return kept


def _save(path: Path, steps: list[tuple]) -> None:
    """The kept steps as arrays (a step without a warm start has an empty one)."""
    arrays = {}
    for k, (state, u_prev, warm) in enumerate(steps):
        arrays[f"state_{k}"], arrays[f"u_prev_{k}"] = state, u_prev
        arrays[f"warm_{k}"] = np.empty(0) if warm is None else warm
    np.savez(path, count=len(steps), **arrays)


def _load(path: Path) -> list[tuple]:
    with np.load(path) as data:
        return [
            (
                data[f"state_{k}"],
                data[f"u_prev_{k}"],
                data[f"warm_{k}"] if data[f"warm_{k}"].size else None,
            )
            for k in range(int(data["count"]))
        ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("case", nargs="?", default="swap-30")
    ap.add_argument("--t-max", type=float, default=4.0, help="simulated seconds flown")
    ap.add_argument("--max-iter", type=int, default=200, help="iterations of each replay")
    ap.add_argument(
        "--keep", type=Path, help="the steps' file (.npz): written, or read if it exists"
    )
    ap.add_argument("--settings", default="exact,model", help="which settings to replay")
    args = ap.parse_args()
    pre = presets.get("safe")
    p, limits = pre.params_for("centralized"), pre.limits
    scn = scenario.load(args.case)
    mpc = CentralizedMPC(scn.goals, p, limits)
    if mpc.team is None:
        raise SystemExit(f"{args.case}: the default solver has no compiled problem here")
    model = InteriorPointSettings(max_iter=args.max_iter, gauss_newton=True)
    known = {  # the settings and the elastic price (0: the hard problem)
        "exact": (InteriorPointSettings(max_iter=args.max_iter), 0.0),
        "model": (model, 0.0),
        "elastic": (model, centralized.RELAX_WEIGHT),
    }
    chosen = args.settings.split(",")
    unknown = sorted(set(chosen) - set(known))
    if unknown:
        ap.error(f"--settings: unknown {', '.join(unknown)} (choose from exact, model, elastic)")
    settings = {name: known[name] for name in chosen}
    converged = dict.fromkeys(settings, 0)
    if args.keep is not None and args.keep.exists():
        steps = _load(args.keep)
        print(f"{args.case}, the {len(steps)} steps kept in {args.keep}", end="")
    else:
        steps = _record(mpc, scn, args.t_max)
        if args.keep is not None:
            _save(args.keep, steps)
        print(f"{args.case}, first {args.t_max:g} s", end="")
    print(f", {args.max_iter} iterations allowed")
    for k, (state, u_prev, warm) in enumerate(steps):  # as CentralizedMPC.step builds them
        bounds = [formulation.move_bounds(u_prev[i], p, limits) for i in range(scn.n)]
        lbx = np.concatenate([b[0] for b in bounds])
        ubx = np.concatenate([b[1] for b in bounds])
        guess = np.tile(u_prev, (1, p.N_c)).ravel() if warm is None else warm
        guess = np.clip(guess, lbx, ubx)
        shift = p.right_hand * formulation.left_unit(state[:, :3], scn.goals)
        pv = np.concatenate([state.ravel(), scn.goals.ravel(), u_prev.ravel(), shift.ravel()])
        reach = centralized.reach(lbx, ubx, p, limits)
        pairs = centralized.pairs_that_can_meet(
            state[:, :3], shift, reach, mpc._pair_index, p.D_eff
        )
        problem = mpc.team.at(TeamStep.from_parameters(pv, scn.n), pairs)
        line = f"  step {k:3d}  {len(pairs) * p.N_D:5d} rows"
        for name, (st, price) in settings.items():
            out = problem.solve(guess, lbx, ubx, st, elastic=price)
            converged[name] += out.success
            f, _ = problem.values(out.x)
            digest = hashlib.sha1(out.x.tobytes()).hexdigest()[:8]
            line += f" | {name}: {out.status:18s} {out.iterations:3d} it {out.time_s:6.3f} s"
            violated = f" viol {out.violation:.2e}" if price else ""
            line += f" f {f:.6e}{violated} {digest}"
        print(line, flush=True)
    print("  converged: " + ", ".join(f"{k} {v} of {len(steps)}" for k, v in converged.items()))


if __name__ == "__main__":
    main()
