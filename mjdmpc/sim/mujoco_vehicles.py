"""n multirotors in one MuJoCo scene, flown by velocity loops toward world-frame targets.

:class:`MujocoVehicles` owns the scene (:mod:`mjdmpc.sim.scene`), the nominal vehicle models, one
group of velocity loops per vehicle model (a mixed fleet has several) and the simulated air; the
MPC's plant (:class:`mjdmpc.sim.mujoco_plant.MujocoPlant`) and the SITL endpoint
(``mjdmpc.mavlink.sitl``) fly it. Also what the simulated world does that the loops do not model
(:class:`mjdmpc.sim.disturbances.Disturbances`) and when the simulation counts as diverged
(:class:`SafetyBounds`).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from controllers.vehicle.model import UnflyableModelError, VehicleModel
from controllers.vehicle.tuning import Tuning, derive_gains
from controllers.vehicle.velocity_loops import (
    LoopRates,
    VelocityLoopController,
    VelocityLoopGains,
)
from mjdmpc.sim import compiled_loops, vehicle_limits, vehicles
from mjdmpc.sim.actuation import FleetActuation, world_force
from mjdmpc.sim.disturbances import Disturbances
from mjdmpc.sim.scene import (
    MODEL_PATH,
    build_scene,
    compile_vehicle,
    uav_prefix,
    uav_root_bodies,
)

M_REF = vehicles.M_REF
"""Mass of the reference quadrotor, for which ``Disturbances.c_d`` is stated (kg)."""

__all__ = [
    "Disturbances",
    "FleetOutput",
    "MujocoVehicles",
    "SafetyBounds",
    "SimulationUnstableError",
    "VehicleGroup",
]

logger = logging.getLogger(__name__)


class SimulationUnstableError(RuntimeError):
    """The simulation diverged: NaN, a runaway vehicle, or a MuJoCo warning."""


@dataclass(frozen=True)
class SafetyBounds:
    """Beyond these the simulation counts as diverged."""

    p_max: float = 1000.0
    """Bound on each position coordinate of a vehicle (m)."""
    v_max: float = 50.0
    """Bound on the speed of a vehicle (m/s)."""
    omega_max: float = 100.0
    """Bound on the angular speed of a vehicle (rad/s)."""
    tilt_max: float = math.pi / 2.0
    """Bound on the angle between body z and world z (rad); beyond it the loops have lost the
    vehicle."""

    def __post_init__(self) -> None:
        for name in ("p_max", "v_max", "omega_max", "tilt_max"):
            value = getattr(self, name)
            if not value > 0.0:
                raise ValueError(f"{name} must be positive, got {value}")


@dataclass(frozen=True)
class FleetOutput:
    """One inner-loop update of every vehicle of a (possibly mixed) fleet."""

    a_cmd: np.ndarray
    """Acceleration commands after the limits, world frame, (n, 3) (m/s^2)."""
    accel_limited: np.ndarray
    """Whether an acceleration or tilt limit was active, (n,) bool."""
    saturated: np.ndarray
    """Whether the allocation had to change the demand to fit the controls, (n,) bool."""


@dataclass(frozen=True)
class VehicleGroup:
    """The vehicles of one model in the scene and the loops that fly them."""

    entry: vehicles.VehicleEntry
    """The vehicle (name, MJCF, explicit tuning)."""
    uavs: np.ndarray
    """Their indices in the fleet, (k,)."""
    vehicle: VehicleModel
    """The nominal model the loops assume."""
    tuning: Tuning
    """Gains derived from the model and the authority behind them."""
    controller: VelocityLoopController
    """The loops of these k vehicles."""
    loops: VelocityLoopController | compiled_loops.CompiledLoops
    """What runs them each step: the controller's cascade compiled, or the controller."""
    c_d: float
    """Still-air drag coefficient of each of them (N s/m)."""
    actuation: FleetActuation
    """Their actuators, applied as wrenches on the root bodies."""


@dataclass(frozen=True)
class _FleetViews:
    """Views of ``data``'s arrays over the fleet, bound once (each is None where the fleet's
    entries are not consecutive, one free body per vehicle with nothing between them: fancy
    indexing would copy, so the callers index instead)."""

    qpos: np.ndarray | None
    """``qpos`` as (n, 7): position, quaternion."""
    qvel: np.ndarray | None
    """``qvel`` as (n, 6): world linear velocity, body angular velocity."""
    qfrc: np.ndarray | None
    """``qfrc_applied`` as (n, 6)."""
    xmat: np.ndarray | None
    """``xmat`` of the root bodies as (n, 3, 3)."""
    xfrc: np.ndarray | None
    """``xfrc_applied`` of the root bodies as (n, 6)."""


def _consecutive(array: np.ndarray, index: np.ndarray) -> np.ndarray | None:
    """``array[index]`` as a view, shaped ``index.shape + array.shape[1:]``, where ``index``
    counts up one by one (the fleet's entries consecutive: one free body per vehicle, nothing
    between them), else None: a slice where fancy indexing would copy."""
    flat = index.ravel()
    if not np.array_equal(flat, np.arange(flat[0], flat[0] + flat.size)):
        return None
    return array[flat[0] : flat[0] + flat.size].reshape(index.shape + array.shape[1:])


def _fleet_views(
    data: mujoco.MjData, i_qpos: np.ndarray, i_twist: np.ndarray, roots: np.ndarray
) -> _FleetViews:
    """Views of ``data`` over the fleet, bound once (:class:`_FleetViews`)."""
    xmat = _consecutive(data.xmat, roots)
    return _FleetViews(
        qpos=_consecutive(data.qpos, i_qpos),
        qvel=_consecutive(data.qvel, i_twist),
        qfrc=_consecutive(data.qfrc_applied, i_twist),
        xmat=None if xmat is None else xmat.reshape(len(roots), 3, 3),
        xfrc=_consecutive(data.xfrc_applied, roots),
    )


class MujocoVehicles:
    """n multirotors in one MuJoCo scene, flown by velocity loops toward world-frame targets.

    The core shared by :class:`MujocoPlant` and the SITL endpoint (``mavlink.sitl``): it owns the
    scene, the nominal vehicle models, the velocity loops and the simulated air. One
    :meth:`step` is one inner-loop period ``rates.T_inner``: run the loops on the last
    measurement, hold their controls and the air forces, step the physics ``rates.n_physics``
    times (each step applying the actuators' wrench, :mod:`mjdmpc.sim.actuation`), measure,
    check for divergence and contacts. The scene is built for the physics alone (no visual
    geoms, no MuJoCo actuators: ``build_scene(physics_only=True)``). A mixed fleet has one group
    of loops per vehicle model.

    Args:
        starts: Start positions of the vehicle origins, world ENU, (n, 3) (m).
        yaws: Start yaws, (n,) (rad).
        rates: Physics step and inner-loop rate (its ``T_c`` is the caller's business).
        model_path: Vehicle: a built-in name or an MJCF path, or one per vehicle.
        gains: Velocity-loop gains for every vehicle; None: each vehicle's explicit tuning, or
            gains derived from its model (:func:`controllers.vehicle.tuning.derive_gains`).
        disturbances: Wind, gusts, drag, mass mismatch, motor lag.
        bounds: Divergence bounds.
        rng: Source of the gusts; a fixed seed when not given.
        colors: RGBA per vehicle, (n, 4).
        compiled: Run the loops compiled (:mod:`mjdmpc.sim.compiled_loops`) where a C compiler
            builds them; False: the numpy loops, their reference (the same bit for bit).

    Raises:
        ValueError: bad shapes, or a start below the ground.
        VehicleFileError: a model file that cannot be read or holds no single free body.
        UnflyableModelError: a model that cannot fly.
        UnsupportedActuatorError: actuators the plant cannot apply as MuJoCo would.
    """

    def __init__(
        self,
        starts: np.ndarray,
        yaws: np.ndarray,
        rates: LoopRates,
        *,
        model_path: Path | str | Sequence[Path | str] = MODEL_PATH,
        gains: VelocityLoopGains | None = None,
        disturbances: Disturbances | None = None,
        bounds: SafetyBounds | None = None,
        rng: np.random.Generator | None = None,
        colors: np.ndarray | None = None,
        compiled: bool = True,
    ) -> None:
        self.rates = rates
        self.disturbances = Disturbances() if disturbances is None else disturbances
        self.bounds = SafetyBounds() if bounds is None else bounds
        self._cos_tilt_bound = math.cos(self.bounds.tilt_max)
        self._rng = np.random.default_rng(0) if rng is None else rng
        below = np.flatnonzero(np.asarray(starts, dtype=float)[:, 2] < 0.0)
        if below.size:
            i = int(below[0])
            raise ValueError(
                f"UAV {i + 1}'s start z = {float(starts[i][2]):g} m is below the ground: the "
                "MuJoCo vehicles stand on the ground at z = 0 (start at z >= 0)"
            )
        self.n = len(starts)
        entries = vehicles.fleet(model_path, self.n)
        paths = [e.path for e in entries]
        spec = build_scene(paths, starts, yaws, colors, timestep=rates.dt, physics_only=True)
        g = -float(spec.option.gravity[2])
        self._apply_disturbances(spec)
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self.groups = self._make_groups(entries, g, gains, compiled)
        self.vehicle = self.groups[0].vehicle
        self.controller = self.groups[0].controller
        self.entries = tuple(entries)

        m = self.model
        roots = uav_root_bodies(m, self.n)
        joints = m.body_jntadr[roots]
        qadr, vadr = m.jnt_qposadr[joints], m.jnt_dofadr[joints]
        self._roots = roots
        self._i_pos = qadr[:, None] + np.arange(3)
        self._i_quat = qadr[:, None] + np.arange(3, 7)
        self._i_twist = vadr[:, None] + np.arange(6)
        self._c_d = np.zeros((self.n, 1))
        for group in self.groups:
            self._c_d[group.uavs] = group.c_d
        self._lagged = any(group.actuation.lagged for group in self.groups)
        self._views = _fleet_views(self.data, qadr[:, None] + np.arange(7), self._i_twist, roots)
        self._warnings = self.data.warning.number  # a view: MuJoCo's warning counters
        self._body = np.empty((self.n, 6))
        self._turned = np.empty((self.n, 3, 3))
        b = self.bounds
        self._sq_bounds = np.array([b.v_max**2, b.omega_max**2])
        self._checks = None  # the compiled force turn and bounds check, where they build
        views = self._views
        bound = all(getattr(views, f.name) is not None for f in dataclasses.fields(views))
        if compiled and bound and compiled_loops.available():
            self._checks = compiled_loops.CompiledFleetChecks(
                views.qpos,
                views.qvel,
                views.qfrc,
                views.xmat,
                self._body,
                np.array([*self._sq_bounds, b.p_max, self._cos_tilt_bound]),
            )
        uav_of_root = np.full(m.nbody, -1)
        uav_of_root[roots] = np.arange(self.n)
        self._geom_uav = uav_of_root[m.body_rootid[m.geom_bodyid]]
        self.reset()

    def _make_groups(
        self,
        entries: Sequence[vehicles.VehicleEntry],
        g: float,
        gains: VelocityLoopGains | None,
        compiled: bool,
    ) -> tuple[VehicleGroup, ...]:
        """One group per vehicle model; its nominal model is read from the model alone, with
        the scene's gravity (a mixed fleet flies in the first model's options)."""
        groups = []
        for path in dict.fromkeys(e.path for e in entries):
            uavs = np.array([i for i, e in enumerate(entries) if e.path == path])
            alone, body = compile_vehicle(path)
            try:
                vehicle = VehicleModel.from_mujoco(alone, alone.body(body).name)
                if vehicle.g != g:
                    vehicle = dataclasses.replace(vehicle, g=g)
            except UnflyableModelError as e:
                raise UnflyableModelError(f"{path.name}: {e}") from None
            entry = entries[uavs[0]]
            tuning = derive_gains(vehicle, self.rates)
            chosen = gains or entry.gains or tuning.gains
            c_d = self.disturbances.c_d * vehicle.m / M_REF
            actuation = FleetActuation(
                alone, vehicle, len(uavs), self.rates.dt, self.disturbances.motor_tau
            )
            controller = VelocityLoopController(vehicle, len(uavs), chosen, self.rates)
            loops = controller
            if compiled and compiled_loops.available():
                loops = compiled_loops.CompiledLoops(controller)
            elif compiled:
                logger.info("no C compiler: the velocity loops run in numpy")
            groups.append(
                VehicleGroup(
                    entry=entry,
                    uavs=uavs,
                    vehicle=vehicle,
                    tuning=tuning,
                    controller=controller,
                    loops=loops,
                    c_d=c_d,
                    actuation=actuation,
                )
            )
        return tuple(groups)

    def capabilities(self) -> list[vehicle_limits.Capability]:
        """What each vehicle model of the fleet can follow behind its loops."""
        return [
            vehicle_limits.capability(
                g.entry.name,
                dataclasses.replace(g.tuning, gains=g.controller.gains),
                g.vehicle.m,
                g.vehicle.g,
                g.c_d,
            )
            for g in self.groups
        ]

    def _apply_disturbances(self, spec: mujoco.MjSpec) -> None:
        """Edit the simulated spec (never the nominal model): inertial scale. (The motor lag
        acts in :class:`mjdmpc.sim.actuation.FleetActuation`.)"""
        dist = self.disturbances
        if dist.mass_scale != 1.0:
            for body in spec.bodies:
                if body.name.startswith(tuple(uav_prefix(i) for i in range(self.n))):
                    spec.adopt_inertial(body)
                    body.mass *= dist.mass_scale
                    body.inertia = body.inertia * dist.mass_scale

    def reset(self) -> None:
        """Vehicles at rest at their start poses, loops and counters cleared, t = 0."""
        mujoco.mj_resetData(self.model, self.data)
        mujoco.mj_forward(self.model, self.data)
        self._R, self._twist = self._measure()
        for g in self.groups:
            g.controller.reset(self._R[g.uavs])
            g.actuation.reset()
        self.t = 0.0
        dist = self.disturbances
        self._wind = np.asarray(dist.wind, dtype=float)
        self._gust = dist.gust_std * self._rng.standard_normal((self.n, 3))
        self._saturation_time = np.zeros(self.n)
        self._contact_samples = 0
        self._first_contact: tuple[float, int, int] | None = None

    @property
    def positions(self) -> np.ndarray:
        """Vehicle origins, world ENU, (n, 3) (m); a copy."""
        qpos = self._views.qpos
        return self.data.qpos[self._i_pos] if qpos is None else qpos[:, :3].copy()

    @property
    def quats(self) -> np.ndarray:
        """Attitudes as quaternions [w, x, y, z], body FLU to world ENU, (n, 4); a copy."""
        qpos = self._views.qpos
        return self.data.qpos[self._i_quat] if qpos is None else qpos[:, 3:].copy()

    def _positions_now(self) -> np.ndarray:
        """Vehicle origins, (n, 3) (m): a view of ``qpos`` where there is one; do not modify."""
        qpos = self._views.qpos
        return self.data.qpos[self._i_pos] if qpos is None else qpos[:, :3]

    @property
    def rotations(self) -> np.ndarray:
        """Body-to-world rotations at the last measurement, (n, 3, 3); do not modify."""
        return self._R

    @property
    def twist(self) -> np.ndarray:
        """[world ENU linear velocity (m/s), body FLU angular velocity (rad/s)] at the last
        measurement, (n, 6); do not modify."""
        return self._twist

    def step(self, v_cmd: np.ndarray, psi_dot_cmd: np.ndarray) -> FleetOutput:
        """Fly one inner-loop period toward a world velocity and a yaw rate.

        Args:
            v_cmd: Commanded velocities, world ENU, (n, 3) (m/s).
            psi_dot_cmd: Commanded yaw rates (Z-Y-X Euler rate, ENU), (n,) (rad/s).

        Returns:
            The loops' output for the period.

        Raises:
            SimulationUnstableError: the simulation diverged (the vehicle, what, when).
        """
        R, twist, d = self._R, self._twist, self.data
        T, v = self.rates.T_inner, twist[:, :3]
        if len(self.groups) == 1:
            one = self.groups[0].loops.update(R, v, twist[:, 3:], v_cmd, psi_dot_cmd)
            self.groups[0].actuation.set_ctrl(one.ctrl)
            out = FleetOutput(one.a_cmd, one.accel_limited, one.allocation.saturated)
        else:
            out = FleetOutput(np.empty((self.n, 3)), np.empty(self.n, bool), np.empty(self.n, bool))
            for g in self.groups:
                k = g.uavs
                part = g.loops.update(R[k], v[k], twist[k, 3:], v_cmd[k], psi_dot_cmd[k])
                g.actuation.set_ctrl(part.ctrl)
                out.a_cmd[k] = part.a_cmd
                out.accel_limited[k] = part.accel_limited
                out.saturated[k] = part.allocation.saturated
        if self.disturbances.c_d > 0.0:
            if self._views.xfrc is not None:
                np.multiply(self._c_d, self._air(T) - v, out=self._views.xfrc[:, :3])
            else:
                d.xfrc_applied[self._roots, :3] = self._c_d * (self._air(T) - v)
        self._fly(R)
        self.t += T
        self._saturation_time += T * out.saturated
        self._R, self._twist = self._measure()
        self._check_stable(self._positions_now(), self._R, self._twist)
        if d.ncon:
            self._record_contacts()
        return out

    def _fly(self, R: np.ndarray) -> None:
        """Step the physics over one loop period under the held controls.

        Each physics step is ``mj_step2`` after the actuators' wrench is set on the free joints
        with that step's attitude (:mod:`mjdmpc.sim.actuation`); ``mj_step1`` after it computes
        the positions, contacts and velocities of the new state (the next step's first half and
        this period's measurement), so ``data``'s kinematics are current between periods.
        Without actuator lags the body wrench is the same at every step of the period, so it is
        computed (and its torque set) once; only the force turns with the attitude.
        """
        m, d, qfrc, xmat = self.model, self.data, self._views.qfrc, self._views.xmat
        single = self.groups[0].actuation if len(self.groups) == 1 else None
        body = self._body
        if not self._lagged and qfrc is not None and xmat is not None:
            self._fly_held(single)
            return
        for j in range(self.rates.n_physics):
            if j > 0:
                R = xmat if xmat is not None else self._rotations()
            if j == 0 or self._lagged:
                if single is not None:
                    body = single.body_wrench()
                else:
                    for g in self.groups:
                        body[g.uavs] = g.actuation.body_wrench()
                if qfrc is not None:
                    qfrc[:, 3:] = body[:, 3:]
                else:
                    d.qfrc_applied[self._i_twist[:, 3:]] = body[:, 3:]
            if qfrc is not None:
                world_force(R, body[:, :3], out=qfrc[:, :3])
            else:
                d.qfrc_applied[self._i_twist[:, :3]] = world_force(R, body[:, :3])
            mujoco.mj_step2(m, d)
            mujoco.mj_step1(m, d)

    def _fly_held(self, single: FleetActuation | None) -> None:
        """:meth:`_fly` where the wrench is held over the period (no actuator lags) and the
        fleet's views are bound: each physics step only turns the force with ``xmat`` (its
        attitude, current after ``mj_step1``) into ``qfrc_applied``."""
        m, d, qfrc, xmat = self.model, self.data, self._views.qfrc, self._views.xmat
        body = self._body
        if single is not None:
            body[:] = single.body_wrench()
        else:
            for g in self.groups:
                body[g.uavs] = g.actuation.body_wrench()
        qfrc[:, 3:] = body[:, 3:]
        step1, step2 = mujoco.mj_step1, mujoco.mj_step2
        if self._checks is not None:
            turn = self._checks.turn_forces
            for _ in range(self.rates.n_physics):
                turn()
                step2(m, d)
                step1(m, d)
            return
        force, turned, world = body[:, None, :3], self._turned, qfrc[:, :3]
        for _ in range(self.rates.n_physics):
            np.multiply(xmat, force, out=turned)  # world_force's product, summed in place
            np.add.reduce(turned, axis=2, out=world)
            step2(m, d)
            step1(m, d)

    def _rotations(self) -> np.ndarray:
        """Body-to-world rotations of the vehicles from ``data``, (n, 3, 3); a copy."""
        xmat = self._views.xmat
        if xmat is not None:
            return xmat.copy()
        return self.data.xmat[self._roots].reshape(-1, 3, 3)

    def _measure(self) -> tuple[np.ndarray, np.ndarray]:
        """Body-to-world rotations (n, 3, 3) and [world linear velocity, body angular velocity]
        (n, 6) of the vehicles (m/s, rad/s); copies."""
        qvel = self._views.qvel
        twist = self.data.qvel[self._i_twist] if qvel is None else qvel.copy()
        return self._rotations(), twist

    def _air(self, T: float) -> np.ndarray:
        """Air velocity at each vehicle, world frame, (n, 3) (m/s); advances the gusts by T."""
        dist = self.disturbances
        if dist.gust_std > 0.0:
            rho = math.exp(-T / dist.gust_tau)
            noise = self._rng.standard_normal((self.n, 3))
            self._gust = rho * self._gust + dist.gust_std * math.sqrt(1.0 - rho * rho) * noise
        return self._wind + self._gust

    def _within_bounds(self, p: np.ndarray, R: np.ndarray, twist: np.ndarray) -> bool:
        """Whether every vehicle's speed, angular speed, position and tilt are within the
        bounds (NaN fails): in C on ``data``'s own arrays where the checks are compiled."""
        if self._checks is not None:
            return self._checks.within_bounds()
        sq = twist * twist
        # [speed^2, angular speed^2] of each vehicle against their bounds; NaN compares False.
        # (ufunc reductions: the array methods' Python wrappers cost more than these sums.)
        within = np.add.reduce(sq.reshape(-1, 2, 3), axis=2) <= self._sq_bounds
        return bool(
            np.logical_and.reduce(within, axis=None)
            and np.maximum.reduce(np.abs(p), axis=None) <= self.bounds.p_max
            and np.minimum.reduce(R[:, 2, 2]) >= self._cos_tilt_bound
        )

    def _check_stable(self, p: np.ndarray, R: np.ndarray, twist: np.ndarray) -> None:
        """Raise :class:`SimulationUnstableError` on a MuJoCo warning, NaN or a runaway."""
        b, warnings = self.bounds, self._warnings
        if self._within_bounds(p, R, twist) and not np.logical_or.reduce(warnings):
            return
        sq = twist * twist
        v_sq, w_sq = sq[:, :3].sum(axis=1), sq[:, 3:].sum(axis=1)
        at = f"at t = {self.t:.3f} s"
        for kind in np.flatnonzero(warnings):
            info = int(self.data.warning[kind].lastinfo)
            raise SimulationUnstableError(
                f"MuJoCo warning {mujoco.mjtWarning(kind).name} {at} "
                f"({self._warning_subject(kind, info)})"
            )
        speed, omega = np.sqrt(v_sq), np.sqrt(w_sq)
        for i in range(self.n):
            if not np.all(np.isfinite(p[i])) or not np.isfinite(speed[i] + omega[i]):
                raise SimulationUnstableError(f"uav{i} state is not finite {at}")
            if np.abs(p[i]).max() > b.p_max:
                raise SimulationUnstableError(
                    f"uav{i} ran away {at}: position {np.round(p[i], 2)} m beyond +-{b.p_max} m"
                )
            if speed[i] > b.v_max:
                raise SimulationUnstableError(
                    f"uav{i} ran away {at}: speed {speed[i]:.1f} m/s above {b.v_max} m/s"
                )
            if omega[i] > b.omega_max:
                raise SimulationUnstableError(
                    f"uav{i} ran away {at}: angular speed {omega[i]:.1f} rad/s above "
                    f"{b.omega_max} rad/s"
                )
            if R[i, 2, 2] < self._cos_tilt_bound:
                tilt = math.degrees(math.acos(max(-1.0, min(1.0, R[i, 2, 2]))))
                raise SimulationUnstableError(
                    f"uav{i} lost attitude control {at}: tilt {tilt:.0f} deg above "
                    f"{math.degrees(b.tilt_max):.0f} deg"
                )

    def _warning_subject(self, kind: int, info: int) -> str:
        """Which vehicle a MuJoCo warning's ``lastinfo`` points at: a qpos index for bad qpos,
        a dof index for bad qvel and qacc."""
        m = self.model
        if kind == int(mujoco.mjtWarning.mjWARN_BADQPOS) and 0 <= info < m.nq:
            joint = int(np.searchsorted(m.jnt_qposadr, info, side="right")) - 1
            uav = self._uav_of_body(m.jnt_bodyid[joint])
            return f"qpos {info}, uav{uav}" if uav >= 0 else f"qpos {info}"
        dof_warnings = (mujoco.mjtWarning.mjWARN_BADQVEL, mujoco.mjtWarning.mjWARN_BADQACC)
        if kind in {int(w) for w in dof_warnings} and 0 <= info < m.nv:
            uav = self._uav_of_body(m.dof_bodyid[info])
            return f"dof {info}, uav{uav}" if uav >= 0 else f"dof {info}"
        return f"info {info}"

    def _uav_of_body(self, body: int) -> int:
        matches = np.flatnonzero(self._roots == self.model.body_rootid[body])
        return int(matches[0]) if matches.size else -1

    def _record_contacts(self) -> None:
        pairs = self._geom_uav[self.data.contact.geom]
        between = (pairs[:, 0] >= 0) & (pairs[:, 1] >= 0) & (pairs[:, 0] != pairs[:, 1])
        if between.any():
            self._contact_samples += 1
            if self._first_contact is None:
                i, j = sorted(pairs[np.argmax(between)].tolist())
                self._first_contact = (self.t, i, j)
                logger.warning("uav%d and uav%d touched at t = %.3f s", i, j, self.t)

    def summary(self) -> dict:
        """Vehicles, saturation, UAV-UAV contacts and rates (JSON-ready)."""
        first = self._first_contact
        return {
            "vehicle": [e.name for e in self.entries],
            "vehicle_paths": [str(e.path) for e in self.entries],
            "vehicle_gains": {
                g.entry.name: {
                    "K_v_xy": g.controller.gains.K_v_xy,
                    "K_R": g.controller.gains.K_R,
                    "K_omega_xy": g.controller.gains.K_omega_xy,
                    "derived": g.entry.gains is None,
                    "c_d": g.c_d,
                }
                for g in self.groups
            },
            "saturation_time_s": float(self._saturation_time.sum()),
            "saturation_time_max_uav_s": float(self._saturation_time.max()),
            "saturation_fraction_max_uav": (
                float(self._saturation_time.max() / self.t) if self.t > 0.0 else 0.0
            ),
            "uav_collision": first is not None,
            "uav_contact_samples": self._contact_samples,
            "first_uav_contact_time_s": None if first is None else first[0],
            "first_uav_contact_pair": None if first is None else [first[1], first[2]],
            "physics_dt_s": self.rates.dt,
            "inner_loop_hz": self.rates.f_inner,
        }
