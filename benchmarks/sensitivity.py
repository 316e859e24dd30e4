"""How the paper cases respond to what the paper leaves open or the world perturbs.

Prints, for the distributed MPC, flight time and minimum separation against the Jacobi weight
w_i (the paper does not give it), and for both controllers of the safe preset the same figures
when every start is perturbed by a seeded 5 cm (std) offset.

    python benchmarks/sensitivity.py
"""

from __future__ import annotations

import dataclasses

import numpy as np

from controllers.mpc.centralized import CentralizedMPC
from controllers.mpc.distributed import DistributedMPC
from mjdmpc import loop, presets, scenario
from mjdmpc.experiments import paper
from mjdmpc.sim.plant import KinematicPlant

CONTROLLERS = {"centralized": CentralizedMPC, "distributed": DistributedMPC}


def fly(n: int, controller: str, preset: str, seed: int | None = None, **override) -> dict:
    s = scenario.paper_scenario(n)
    p = presets.get(preset)
    params = dataclasses.replace(p.params_for(controller), **override)
    x0 = s.initial_state()
    if seed is not None:
        x0[:, :3] += np.random.default_rng(seed).normal(0.0, 0.05, (n, 3))
        x0[:, 2] = np.abs(x0[:, 2])
    ctrl = CONTROLLERS[controller](s.goals, params, p.limits)
    rec, outcome, err = loop.run_closed_loop(
        ctrl, KinematicPlant(x0, params.T_c), s.goals, t_max=40.0
    )
    return loop.Run(
        s.name, controller, preset, "kinematic", params, p.limits, rec, outcome, {}, err
    ).summary()


def cell(s: dict) -> str:
    ft = s["flight_time_s"]
    return f"{'-' if ft is None else f'{ft:5.2f}'} s / {s['min_separation_m']:.2f} m"


def main() -> None:
    print("Jacobi weight w_i, distributed MPC: flight time / min separation")
    for preset in ("paper", "safe"):
        for w_i in (1.0, 0.7, 0.5):
            row = [cell(fly(n, "distributed", preset, w_i=w_i)) for n in (2, 3, 4, 5)]
            print(f"  {preset:5} w_i = {w_i:3}: " + " | ".join(row))
    print(
        "\nStarts perturbed by 5 cm (std), safe preset: flight time / min separation "
        "(limit 1.2 x Table III)"
    )
    for controller in ("centralized", "distributed"):
        for n in (2, 3, 4, 5):
            runs = [fly(n, controller, "safe", seed) for seed in (None, 1, 2, 3)]
            limit = 1.2 * paper.paper_flight_time(n, controller)
            print(
                f"  {controller:11} n = {n} (limit {limit:5.2f} s): "
                + " | ".join(cell(r) for r in runs)
            )


if __name__ == "__main__":
    main()
