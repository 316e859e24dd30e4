"""MuJoCo plant: n multirotors in one scene, flown by velocity loops under the MPC's commands.

How the MPC's body-velocity input becomes something a multirotor can track: the MPC's model is
kinematic, X' = f(X, u) with X = [x, y, z, phi, theta, psi] and u = [U, V, W, P, Q, R]. A
multirotor accelerates by tilting, so its real roll and pitch are set by the acceleration it
needs and cannot follow an independent roll/pitch command. The plant therefore keeps *virtual*
roll and pitch angles phi_c, theta_c, integrated from the commanded P, Q, R through T(phi, theta),
and the velocity loops track what the kinematic model asks of position and yaw at the state
X_c = [x, y, z, phi_c, theta_c, psi] (measured position and yaw, virtual roll and pitch):

    v_w     = R(phi_c, theta_c, psi) [U, V, W]            world velocity command
    psi_dot = (sin(phi_c) Q + cos(phi_c) R) / cos(theta_c)  yaw-rate command

The MPC is given X_c back, so its roll/pitch states evolve as it predicts while position and yaw
are measured. The command is re-evaluated at every inner-loop step as psi and phi_c, theta_c move.

The scene, loops and physics are :class:`MujocoVehicles`, which flies world-velocity and yaw-rate
targets; the SITL endpoint (``mjdmpc.mavlink.sitl``) flies it with targets received over MAVLink.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from controllers import kinematics
from controllers.parameters import VehicleLimits
from controllers.vehicle.velocity_loops import LoopRates, VelocityLoopGains
from mjdmpc.sim import compiled_loops, physics_step, vehicle_limits, vehicles
from mjdmpc.sim.actuation import fleet_lags
from mjdmpc.sim.mujoco_vehicles import (
    Disturbances,
    FleetOutput,
    MujocoVehicles,
    SafetyBounds,
    SimulationUnstableError,
)
from mjdmpc.sim.plant import PlantStep
from mjdmpc.sim.scene import MODEL_PATH, compile_vehicle

logger = logging.getLogger(__name__)

__all__ = [
    "Disturbances",
    "FleetOutput",
    "MujocoPlant",
    "MujocoVehicles",
    "SafetyBounds",
    "SimulationUnstableError",
    "quat_to_euler_zyx",
]


def quat_to_euler_zyx(quat: np.ndarray) -> np.ndarray:
    """Z-Y-X Euler angles of unit quaternions.

    Args:
        quat: (..., 4) quaternions [w, x, y, z] (MuJoCo's order), body to world.

    Returns:
        (..., 3) [phi, theta, psi] with R = Rz(psi) Ry(theta) Rx(phi); phi, psi in (-pi, pi],
        theta in [-pi/2, pi/2] (rad). At theta = +-pi/2 only phi -+ psi is defined; phi is
        then 0.
    """
    w, x, y, z = np.moveaxis(np.asarray(quat, dtype=float), -1, 0)
    sin_theta = np.clip(2.0 * (w * y - z * x), -1.0, 1.0)
    locked = np.abs(sin_theta) > 1.0 - 1e-10
    phi = np.where(locked, 0.0, np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y)))
    psi = np.where(
        locked,
        np.arctan2(2.0 * (w * z - x * y), 1.0 - 2.0 * (x * x + z * z)),
        np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)),
    )
    return np.stack([phi, np.arcsin(sin_theta), psi], axis=-1)


def _fastest_rate(
    entries: Sequence[vehicles.VehicleEntry],
    f_inner: float,
    gains: VelocityLoopGains | None,
    disturbances: Disturbances | None,
) -> float:
    """The fastest dynamics of the fleet's loops and actuators (1/s, see
    :func:`mjdmpc.sim.physics_step.fastest_rate`)."""
    T = 1.0 / f_inner
    rates = LoopRates(dt=T, f_inner=f_inner, T_c=T)
    chosen, models = [], []
    for entry in dict.fromkeys(entries):
        vehicle, tuning = vehicles.tuning_of(entry, rates)
        chosen.append(gains or tuning.gains)
        models.append((compile_vehicle(entry.path)[0], vehicle))
    motor_tau = 0.0 if disturbances is None else disturbances.motor_tau
    return physics_step.fastest_rate(chosen, fleet_lags(models, motor_tau))


class MujocoPlant:
    """n multirotors in MuJoCo behind the :class:`mjdmpc.sim.plant.Plant` interface.

    Per inner-loop period (``1 / f_inner``): evaluate the velocity command at the virtual state
    and fly one :meth:`MujocoVehicles.step`. ``T_c`` holds a whole number of inner-loop periods
    and ``fine_positions`` has one row per period.
    """

    def __init__(
        self,
        starts: np.ndarray,
        yaws: np.ndarray,
        T_c: float,
        *,
        model_path: Path | str | Sequence[Path | str] = MODEL_PATH,
        gains: VelocityLoopGains | None = None,
        dt: float | None = None,
        f_inner: float = 100.0,
        disturbances: Disturbances | None = None,
        bounds: SafetyBounds | None = None,
        rng: np.random.Generator | None = None,
        colors: np.ndarray | None = None,
        limits: VehicleLimits | None = None,
        compiled: bool = True,
    ) -> None:
        """Build the scene, the nominal vehicle models and the loops.

        Args:
            starts: Start positions of the vehicle origins, world ENU, (n, 3) (m).
            yaws: Start yaws, (n,) (rad).
            T_c: MPC sampling time (s).
            model_path: Vehicle: a built-in name (:mod:`mjdmpc.sim.vehicles`) or an MJCF path,
                or one per vehicle (a mixed fleet).
            gains: Velocity-loop gains for every vehicle; None: each vehicle's own (explicit or
                derived from its model).
            dt: Physics time step (s); None: the model's own where it divides the loop period,
                else the step chosen from the loops' gains and the actuators' lags
                (:mod:`mjdmpc.sim.physics_step`; an override is logged).
            f_inner: Velocity-loop rate (Hz).
            disturbances: Wind, gusts, drag, mass mismatch, motor lag.
            bounds: Divergence bounds.
            rng: Source of the gusts; a fixed seed when not given.
            colors: RGBA per vehicle, (n, 4).
            limits: The MPC's vehicle limits, checked against what each vehicle can follow;
                None checks nothing.
            compiled: Run the velocity loops compiled where a C compiler builds them; False:
                the numpy loops (see :class:`MujocoVehicles`).

        Raises:
            ValueError: rates that do not divide, bad shapes, or a start below the ground.
            VehicleFileError: a model file that cannot be read or holds no single free body.
            UnflyableModelError: the model cannot fly.
            UnsupportedActuatorError: actuators the plant cannot apply as MuJoCo would.
            VehicleLimitsError: ``limits`` ask more than a vehicle can follow.
        """
        entries = vehicles.fleet(model_path, len(starts))
        paths = [e.path for e in entries]
        omega_fast = _fastest_rate(entries, f_inner, gains, disturbances)
        dt = physics_step.resolve(paths, f_inner, dt, omega_fast)
        self.rates = LoopRates(dt=dt, f_inner=f_inner, T_c=T_c)
        self.T_c = self.rates.T_c
        self.vehicles = MujocoVehicles(
            starts,
            yaws,
            self.rates,
            model_path=model_path,
            gains=gains,
            disturbances=disturbances,
            bounds=bounds,
            rng=rng,
            colors=colors,
            compiled=compiled,
        )
        self.n = self.vehicles.n
        self.disturbances = self.vehicles.disturbances
        self.bounds = self.vehicles.bounds
        self.vehicle = self.vehicles.vehicle
        self.model = self.vehicles.model
        self.data = self.vehicles.data
        self.controller = self.vehicles.controller
        if limits is not None:
            vehicle_limits.check(limits, self.T_c, self.vehicles.capabilities())
        # [phi_c, theta_c, psi] per vehicle as rows, (3, n): the virtual roll and pitch, and
        # the measured yaw of the current loop period; the input's entries as rows, (6, n)
        self._angles = np.zeros((3, self.n))
        self._virtual = self._angles[:2].T
        self._u_rows = np.zeros((kinematics.NU, self.n))
        self._trig = np.empty((2, 3, self.n))
        self._R_c = np.empty((3, 3, self.n))
        self._compiled_command = None
        if compiled and compiled_loops.available():
            self._compiled_command = compiled_loops.CompiledCommand(
                self._angles, self._u_rows, self.rates.T_inner
            )
        self.reset()

    @property
    def t(self) -> float:
        """Simulated time since :meth:`reset` (s)."""
        return self.vehicles.t

    def reset(self) -> np.ndarray:
        """Vehicles at rest at their start poses; returns the (n, 6) MPC state."""
        self.vehicles.reset()
        self._angles[:] = 0.0
        self._psi = quat_to_euler_zyx(self.vehicles.quats)[:, 2]
        self._err_sq_sum = 0.0
        self._err_max = 0.0
        self._samples = 0
        self._tilt_max = 0.0
        self._wall_time = 0.0
        return self._state()

    def _state(self) -> np.ndarray:
        state = np.empty((self.n, kinematics.NX))
        state[:, : kinematics.PHI] = self.vehicles.positions
        state[:, kinematics.PHI : kinematics.PSI] = self._virtual
        state[:, kinematics.PSI] = self._psi
        return state

    def step(self, u: np.ndarray) -> PlantStep:
        """Hold the body-velocity command ``u`` (n, 6) for ``T_c``.

        Raises:
            ValueError: ``u`` of the wrong shape or not finite.
            SimulationUnstableError: the simulation diverged (the vehicle, what, when).
            kinematics.SingularPitchError: the virtual pitch reached +-90 deg.
        """
        u = np.asarray(u, dtype=float)
        if u.shape != (self.n, kinematics.NU) or not np.all(np.isfinite(u)):
            raise ValueError(f"u must be finite with shape ({self.n}, 6), got {u.shape}")
        wall_start = time.perf_counter()
        vehicles, n_inner, n = self.vehicles, self.rates.n_inner, self.n
        fine = np.empty((n_inner, n, 3))
        fine_quat = np.empty((n_inner, n, 4))
        v_cmd, v = np.empty((n_inner, n, 3)), np.empty((n_inner, n, 3))
        cos_tilt = np.empty((n_inner, n))
        saturated = np.empty((n_inner, n), dtype=bool)
        u_rows, command = self._u_rows, self._compiled_command
        u_rows[:] = u.T
        for k in range(n_inner):
            R = vehicles.rotations
            v[k] = vehicles.twist[:, :3]
            if command is not None:
                np.arctan2(R[:, 1, 0], R[:, 0, 0], out=self._angles[2])
                command()
                v_cmd[k], psi_dot = command.v_cmd, command.psi_dot
            else:
                psi_dot = self._command(R, u_rows, v_cmd[k].T)
            out = vehicles.step(v_cmd[k], psi_dot)
            cos_tilt[k] = R[:, 2, 2]
            saturated[k] = out.saturated
            fine[k] = vehicles.positions
            fine_quat[k] = vehicles.quats
        # the period's tracking, as it accumulates (sums in order over the periods)
        e = v_cmd - v
        e_sq = (e * e).sum(axis=2)
        err_sq, err_peak = np.add.reduce(e_sq, axis=0), e_sq.max(axis=0)
        cos_tilt_min = np.minimum(1.0, cos_tilt.min(axis=0))
        saturated = saturated.any(axis=0)
        v_cmd = v_cmd[-1].copy()
        kinematics.check_pitch(self._virtual[:, 1])
        euler = quat_to_euler_zyx(vehicles.quats)
        self._psi = self._psi + (euler[:, 2] - self._psi + np.pi) % (2.0 * np.pi) - np.pi
        self._err_sq_sum += float(err_sq.sum())
        self._err_max = max(self._err_max, math.sqrt(float(err_peak.max())))
        self._samples += n_inner * self.n
        tilt_max = np.arccos(np.clip(cos_tilt_min, -1.0, 1.0))
        self._tilt_max = max(self._tilt_max, float(tilt_max.max()))
        self._wall_time += time.perf_counter() - wall_start
        info = {
            "v_cmd_w": v_cmd,
            "v_w": vehicles.twist[:, :3],
            "v_err_rms": np.sqrt(err_sq / n_inner),
            "tilt_max": tilt_max,
            "euler_measured": euler,
            "saturated": saturated,
            "fine_quat": fine_quat,
        }
        return PlantStep(state=self._state(), fine_positions=fine, info=info)

    def _command(self, R: np.ndarray, u_rows: np.ndarray, v_cmd_rows: np.ndarray) -> np.ndarray:
        """The loops' command at the virtual state, and the virtual roll and pitch advanced by
        one loop period: :func:`controllers.kinematics.derivative_entries` at
        ``[x, y, z, phi_c, theta_c, psi]`` with each sine and cosine taken once (the same
        products, in the same order).

        Args:
            R: Body-to-world rotations, (n, 3, 3) (the measured yaw).
            u_rows: The MPC's input, one row per entry [U, V, W, P, Q, R], (6, n).
            v_cmd_rows: Where the world velocity command goes, (3, n) (m/s).

        Returns:
            The yaw-rate command, (n,) (rad/s).
        """
        angles, trig, R_c = self._angles, self._trig, self._R_c
        np.arctan2(R[:, 1, 0], R[:, 0, 0], out=angles[2])
        np.sin(angles, out=trig[0])
        np.cos(angles, out=trig[1])
        f, st, ct, p = trig[:, 0], trig[0, 1], trig[1, 1], trig[:, 2]  # f = [sin, cos] of phi_c
        # R_c[i, j]: entry (i, j) of R(phi_c, theta_c, psi), as kinematics.rotation_entries
        np.multiply(ct, trig[::-1, 2], out=R_c[0:2, 0])
        np.negative(st, out=R_c[2, 0])
        np.multiply(f, ct, out=R_c[2, 1:3])
        sf_st_p = (f * st)[:, None] * p  # [sf st, cf st] x [sp, cp]
        sf_p = f[:, None] * p  # [sf, cf] x [sp, cp]
        np.subtract(sf_st_p[0, 1], sf_p[1, 0], out=R_c[0, 1])
        np.add(sf_st_p[1, 1], sf_p[0, 0], out=R_c[0, 2])
        np.add(sf_st_p[0, 0], sf_p[1, 1], out=R_c[1, 1])
        np.subtract(sf_st_p[1, 0], sf_p[0, 1], out=R_c[1, 2])
        np.add.reduce(R_c * u_rows[None, :3], axis=1, out=v_cmd_rows)
        # Euler rates of the virtual state: T(phi_c, theta_c) [P, Q, R]
        pp, qr = u_rows[3], u_rows[4:6]
        tt = st / ct
        f_tt_qr = f * tt * qr  # [sf tt Q, cf tt R]
        f_qr = f[:, None] * qr  # [sf, cf] x [Q, R]
        phi_dot = pp + f_tt_qr[0] + f_tt_qr[1]
        theta_dot = f_qr[1, 0] - f_qr[0, 1]
        T = self.rates.T_inner
        angles[0] += T * phi_dot
        angles[1] += T * theta_dot
        return (f_qr[0, 0] + f_qr[1, 1]) / ct

    def summary(self) -> dict:
        """Run metrics: tracking, tilt, saturation, UAV-UAV contacts, speed (JSON-ready)."""
        samples = max(self._samples, 1)
        return {
            "sim_time_s": self.t,
            "wall_time_s": self._wall_time,
            "real_time_factor": self.t / self._wall_time if self._wall_time > 0.0 else None,
            "v_err_rms_mps": math.sqrt(self._err_sq_sum / samples),
            "v_err_max_mps": self._err_max,
            "tilt_max_deg": math.degrees(self._tilt_max),
            **self.vehicles.summary(),
        }
