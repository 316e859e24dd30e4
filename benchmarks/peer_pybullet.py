"""Real-time factors of N drones tracking velocities: this MuJoCo plant beside gym-pybullet-drones.

Flies N drones (default 1, 5, 10, 50, 100) for ``--sim`` simulated seconds (default 10), headless,
three ways, each repetition interleaving them (``--reps``, default 3; medians printed):

- ``plant``: this project's MuJoCo plant alone (:class:`mjdmpc.sim.mujoco_plant.MujocoPlant`,
  quadrotors on a 4 m grid at 10 m, its velocity loops at 100 Hz), every drone tracking the
  same world-velocity profile ``v(t)`` (below), yaw held;
- ``mpc``: this plant under the distributed MPC, the ``swap-N`` scenario (safe preset) cut at
  ``--sim`` seconds, the whole :func:`mjdmpc.runner.execute` timed (scene and solvers built,
  the closed loop, the metrics);
- ``peer``: gym-pybullet-drones where it is installed: ``CtrlAviary`` (Crazyflie 2.x, PyBullet
  at 240 Hz, ``Physics.PYB``: no drag, ground effect or downwash) with one ``DSLPIDControl``
  per drone at 48 Hz (the peer's examples' rate), the same drones, grid and ``v(t)``, flown as
  the peer's ``VelocityAviary`` flies a velocity: the PID's position target is the drone's own
  position and its velocity target ``v(t)``.

``v(t) = [0.5 sin(0.5 t), 0.5 cos(0.5 t) - 0.5, 0.2 sin(t)]`` m/s (world ENU; the peer's world
is ENU too). Set-up (building the scene or the aviary) is timed apart and left out of the
``plant`` and ``peer`` factors.

    python benchmarks/peer_pybullet.py [--n 1 5 10 50 100] [--sim 10] [--reps 3]
        [--only plant mpc peer]

gym-pybullet-drones is imported only when present (``pip install pybullet scipy gymnasium
transforms3d`` and ``pip install --no-deps -e`` of its source); without it the ``peer`` column
says so.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.metadata
import io
import math
import os
import statistics
import time
import warnings
from dataclasses import dataclass

import numpy as np

from controllers import kinematics
from mjdmpc import families, runner
from mjdmpc.runner import ControllerKind, RunRequest
from mjdmpc.sim.mujoco_plant import MujocoPlant

SPACING = 4.0
"""Grid spacing of the drones (m)."""
ALTITUDE = 10.0
"""Start height of the drones (m)."""
PEER_PHYSICS_HZ = 240
PEER_CTRL_HZ = 48


@dataclass(frozen=True)
class Flight:
    """One timed flight."""

    sim: float
    """Simulated time (s)."""
    wall: float
    """Wall time of the flight, set-up left out except for the MPC runs (s)."""
    cpu: float
    """CPU time of this process over the same span (s)."""
    setup: float
    """Wall time of the set-up timed apart (s)."""
    v_err_rms: float
    """RMS error of the tracked velocity (m/s)."""


def velocity(t: float) -> np.ndarray:
    """The velocity every drone tracks at time t, world ENU, (3,) (m/s)."""
    return np.array([0.5 * math.sin(0.5 * t), 0.5 * math.cos(0.5 * t) - 0.5, 0.2 * math.sin(t)])


def grid(n: int) -> np.ndarray:
    """Start positions of n drones on a square grid at ALTITUDE, (n, 3) (m)."""
    side = math.ceil(math.sqrt(n))
    i = np.arange(n)
    return np.column_stack(
        [SPACING * (i % side), SPACING * (i // side), np.full(n, ALTITUDE)]
    ).astype(float)


def fly_plant(n: int, sim: float) -> Flight:
    """This plant alone."""
    t0 = time.perf_counter()
    plant = MujocoPlant(grid(n), np.zeros(n), 0.2)
    setup = time.perf_counter() - t0
    u = np.zeros((n, kinematics.NU))
    steps = round(sim / plant.T_c)
    t0, c0 = time.perf_counter(), time.process_time()
    for k in range(steps):
        # yaw held at 0 and no virtual roll or pitch: the body command is the world velocity
        u[:, : kinematics.PHI] = velocity(k * plant.T_c)
        plant.step(u)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return Flight(sim, wall, cpu, setup, plant.summary()["v_err_rms_mps"])


def fly_mpc(n: int, sim: float) -> Flight:
    """This plant under the distributed MPC (swap-N, cut at ``sim``), set-up included."""
    req = RunRequest(
        families.generate(f"swap-{n}"), ControllerKind.DISTRIBUTED, "safe", "mujoco", t_max=sim
    )
    t0, c0 = time.perf_counter(), time.process_time()
    run = runner.execute(req, progress=False)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    s = run.summary()
    return Flight(float(s["duration_s"]), wall, cpu, 0.0, s["plant_summary"]["v_err_rms_mps"])


def peer_version() -> str | None:
    """gym-pybullet-drones' and PyBullet's versions, or None when the peer is not installed."""
    try:
        import gym_pybullet_drones  # noqa: F401
        import pybullet  # noqa: F401
    except ImportError:
        return None
    versions = [importlib.metadata.version(p) for p in ("gym-pybullet-drones", "pybullet")]
    return f"gym-pybullet-drones {versions[0]}, PyBullet {versions[1]}"


def fly_peer(n: int, sim: float) -> Flight:
    """gym-pybullet-drones."""
    from gym_pybullet_drones.control.DSLPIDControl import DSLPIDControl
    from gym_pybullet_drones.envs.CtrlAviary import CtrlAviary
    from gym_pybullet_drones.utils.enums import DroneModel, Physics

    t0 = time.perf_counter()
    with (
        contextlib.redirect_stdout(io.StringIO()),  # the aviary prints its parameters
        warnings.catch_warnings(),  # and gymnasium warns about its float32 observation box
    ):
        warnings.simplefilter("ignore", UserWarning)
        env = CtrlAviary(
            drone_model=DroneModel.CF2X,
            num_drones=n,
            initial_xyzs=grid(n),
            initial_rpys=np.zeros((n, 3)),
            physics=Physics.PYB,
            pyb_freq=PEER_PHYSICS_HZ,
            ctrl_freq=PEER_CTRL_HZ,
            gui=False,
            record=False,
            obstacles=False,
            user_debug_gui=False,
        )
        pids = [DSLPIDControl(drone_model=DroneModel.CF2X) for _ in range(n)]
        obs, _ = env.reset()
    setup = time.perf_counter() - t0
    T = 1.0 / PEER_CTRL_HZ
    action = np.zeros((n, 4))
    err_sq, samples = 0.0, 0
    t0, c0 = time.perf_counter(), time.process_time()
    for k in range(round(sim * PEER_CTRL_HZ)):
        v = velocity(k * T)
        for i in range(n):
            action[i], _, _ = pids[i].computeControlFromState(
                control_timestep=T,
                state=obs[i],
                target_pos=obs[i][0:3],
                target_rpy=np.array([0.0, 0.0, obs[i][9]]),
                target_vel=v,
            )
        obs, _, _, _, _ = env.step(action)
        e = obs[:, 10:13] - velocity((k + 1) * T)
        err_sq += float((e * e).sum())
        samples += n
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    env.close()
    return Flight(sim, wall, cpu, setup, math.sqrt(err_sq / samples))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=[1, 5, 10, 50, 100])
    ap.add_argument("--sim", type=float, default=10.0, help="simulated seconds per flight")
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--only", nargs="+", choices=["plant", "mpc", "peer"], default=None)
    args = ap.parse_args()
    kinds = args.only or ["plant", "mpc", "peer"]
    peer = peer_version()
    if "peer" in kinds and peer is None:
        print("gym-pybullet-drones is not installed: the peer column is left out")
        kinds.remove("peer")
    print(
        f"{args.sim:g} s simulated per flight, {args.reps} interleaved repetitions, medians; "
        f"this plant: MuJoCo, loops 100 Hz"
        + (f"; peer: {peer}, {PEER_PHYSICS_HZ} Hz physics, PID {PEER_CTRL_HZ} Hz" if peer else "")
    )
    flights: dict[tuple[str, int], list[Flight]] = {}
    fly = {"plant": fly_plant, "mpc": fly_mpc, "peer": fly_peer}
    load = os.getloadavg()[0]
    for _ in range(args.reps):
        for n in args.n:
            for kind in kinds:
                flights.setdefault((kind, n), []).append(fly[kind](n, args.sim))
    print(
        f"real-time factors, wall clock (CPU time of the process in brackets); load average "
        f"{load:.1f} before, {os.getloadavg()[0]:.1f} after"
    )
    header = f"{'N':>4} {'plant':>14} {'plant + MPC':>14}"
    if "peer" in kinds:
        header += f" {'peer':>14} {'plant/peer':>10}"
    print(header + "   set-up [s] and RMS velocity error [m/s] of the plant / the peer")
    for n in args.n:
        cells, med = [], {}
        for kind in ("plant", "mpc", "peer"):
            if kind not in kinds:
                continue
            runs = flights[(kind, n)]
            med[kind] = statistics.median(f.sim / f.wall for f in runs)
            cpu = statistics.median(f.sim / f.cpu for f in runs)
            cells.append(f"{med[kind]:6.1f}x ({cpu:5.1f}x)")
        row = f"{n:4d} " + " ".join(f"{c:>14}" for c in cells)
        if "peer" in med and "plant" in med:
            row += f" {med['plant'] / med['peer']:9.1f}x"
        notes = []
        for kind in ("plant", "peer"):
            if kind in kinds:
                runs = flights[(kind, n)]
                setup = statistics.median(f.setup for f in runs)
                err = statistics.median(f.v_err_rms for f in runs)
                notes.append(f"{setup:.2f} s, {err:.3f} m/s")
        print(row + "   " + " / ".join(notes))


if __name__ == "__main__":
    main()
