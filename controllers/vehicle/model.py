"""Rigid multirotor model read from a compiled MuJoCo model: mass, inertia, actuator wrenches.

Frames: the body frame is the root body's frame (FLU for the models in ``models/``); forces are
in the body frame (N per unit control), torques are about the centre of mass in the body frame
(N m per unit control). The MJCF is the one source of these values; nothing here is typed in.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

FX, FY, FZ, TX, TY, TZ = range(6)
"""Rows of a wrench ``[Fx, Fy, Fz, tau_x, tau_y, tau_z]`` (body frame)."""

ALLOCATED_ROWS = (FZ, TX, TY, TZ)
"""Wrench rows that control allocation sets: collective thrust along body z and the torques."""

_AXIS_NAMES = ("collective thrust", "roll torque", "pitch torque", "yaw torque")
_RTOL = 1e-9


class UnflyableModelError(ValueError):
    """The model cannot fly as a multirotor; the message says why."""


def _readonly(array: np.ndarray) -> np.ndarray:
    out = np.array(array, dtype=float)
    out.flags.writeable = False
    return out


@dataclass(frozen=True)
class VehicleModel:
    """What the flight loops assume about one vehicle, as compiled from the MJCF.

    Build it with :meth:`from_mujoco`; construction checks that the vehicle can fly and raises
    :class:`UnflyableModelError` otherwise.
    """

    name: str
    """Root body name in the MuJoCo model."""
    m: float
    """Total mass of the root body's subtree (kg)."""
    J: np.ndarray
    """Inertia about the centre of mass, body frame, (3, 3) (kg m^2)."""
    r_com: np.ndarray
    """Centre of mass in the body frame, (3,) (m)."""
    g: float
    """Gravitational acceleration, acting along world -z (m/s^2)."""
    B: np.ndarray
    """Wrench matrix (6, n_act): body-frame [force (N); torque about the COM (N m)] per unit
    control of each actuator."""
    ctrl_min: np.ndarray
    """Lower control limits, (n_act,)."""
    ctrl_max: np.ndarray
    """Upper control limits, (n_act,)."""
    actuator_ids: tuple[int, ...]
    """Indices of this vehicle's actuators in the MuJoCo model (columns of ``B``)."""
    actuator_names: tuple[str, ...] = ()
    """Names of those actuators (``#i`` for an unnamed one), for messages."""
    T_max: float = field(init=False)
    """Largest collective thrust along body z with zero torque (N), from the control ranges."""

    def __post_init__(self) -> None:
        for name in ("J", "r_com", "B", "ctrl_min", "ctrl_max"):
            object.__setattr__(self, name, _readonly(getattr(self, name)))
        n_act = len(self.actuator_ids)
        if not self.m > 0.0:
            raise ValueError(f"m must be positive, got {self.m}")
        if not self.g > 0.0:
            raise ValueError(f"g must be positive, got {self.g}")
        if self.J.shape != (3, 3) or not np.allclose(self.J, self.J.T):
            raise ValueError(f"J must be a symmetric (3, 3) matrix, got {self.J}")
        if np.any(np.linalg.eigvalsh(self.J) <= 0.0):
            raise ValueError(f"J must be positive definite, got {self.J}")
        if self.r_com.shape != (3,):
            raise ValueError(f"r_com must have shape (3,), got {self.r_com.shape}")
        if self.B.shape != (6, n_act):
            raise ValueError(f"B must have shape (6, {n_act}), got {self.B.shape}")
        for name in ("ctrl_min", "ctrl_max"):
            if getattr(self, name).shape != (n_act,):
                raise ValueError(f"{name} must have shape ({n_act},), got {getattr(self, name)}")
        if np.any(self.ctrl_min >= self.ctrl_max) or not np.all(np.isfinite(self.B)):
            raise ValueError(
                f"need finite B and ctrl_min < ctrl_max, got {self.ctrl_min}, {self.ctrl_max}"
            )
        object.__setattr__(self, "T_max", self._check_flyable())

    @property
    def T_hover(self) -> float:
        """Collective thrust that balances gravity, m g (N)."""
        return self.m * self.g

    @property
    def n_act(self) -> int:
        """Number of actuators."""
        return len(self.actuator_ids)

    def _check_flyable(self) -> float:
        """Return the largest pure collective thrust (N); raise if the vehicle cannot fly."""
        where = f"vehicle {self.name!r}"
        if self.n_act == 0:
            raise UnflyableModelError(f"{where} has no actuators acting on it")
        M = self.B[list(ALLOCATED_ROWS)]
        scale = max(float(np.abs(M).max()), 1.0)
        missing = [
            axis
            for axis, e in zip(_AXIS_NAMES, np.eye(4), strict=True)
            if np.linalg.norm(M @ np.linalg.lstsq(M, e, rcond=None)[0] - e) > 1e-6 * scale
        ]
        if missing:
            names = ", ".join(self.actuator_names) or f"{self.n_act} unnamed"
            raise UnflyableModelError(
                f"{where}: its actuators ({names}) cannot produce {', '.join(missing)} on their "
                f"own (rows Fz, tau_x, tau_y, tau_z of B have rank {np.linalg.matrix_rank(M)} "
                "of 4: check the sites' positions and the gears' signs)"
            )
        # Controls per newton of collective thrust with zero torque (minimum-norm solution).
        a = np.linalg.lstsq(M, np.array([1.0, 0.0, 0.0, 0.0]), rcond=None)[0]
        lateral = self.B[[FX, FY]] @ a
        if np.linalg.norm(lateral) > 1e-6:
            raise UnflyableModelError(
                f"{where}: the collective thrust is not along body z; each newton of it comes "
                f"with a lateral force {lateral} N"
            )
        T_lo, T_hi = _thrust_interval(self.ctrl_min, self.ctrl_max, a)
        if T_hi < max(T_lo, 0.0):
            raise UnflyableModelError(
                f"{where}: no control within the ranges gives a positive collective thrust"
            )
        if T_hi <= self.m * self.g * (1.0 + _RTOL):
            raise UnflyableModelError(
                f"{where}: the maximum collective thrust {T_hi:.4g} N does not exceed the weight "
                f"m g = {self.m:.4g} kg * {self.g:.4g} m/s^2 = {self.m * self.g:.4g} N"
            )
        return float(T_hi)

    @classmethod
    def from_mujoco(cls, model: mujoco.MjModel, root_body_name: str) -> VehicleModel:
        """Read the vehicle rooted at ``root_body_name`` from a compiled model.

        Mass and inertia cover the root body's whole subtree, taken at ``qpos0`` with the root at
        the world origin. The actuators are the site-transmission actuators on sites of that
        subtree whose force is ``gain * ctrl`` (fixed gain, no bias); their wrench is the site's
        gear, rotated out of the site frame and moved to the centre of mass.

        Raises:
            UnflyableModelError: no free joint on the root body, an actuator that is not a pure
                gain or has no control range, or any reason of :class:`VehicleModel`.
            ValueError: no body of that name.
        """
        body_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, root_body_name)
        if body_id < 0:
            raise ValueError(f"model has no body named {root_body_name!r}")
        where = f"body {root_body_name!r}"
        joints = range(
            model.body_jntadr[body_id], model.body_jntadr[body_id] + model.body_jntnum[body_id]
        )
        free = [j for j in joints if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
        if not free:
            found = [mujoco.mjtJoint(model.jnt_type[j]).name for j in joints] or ["no joint"]
            raise UnflyableModelError(f"{where} has no free joint (found {', '.join(found)})")
        if model.opt.gravity[:2].any() or model.opt.gravity[2] >= 0.0:
            raise UnflyableModelError(f"gravity must point along world -z, got {model.opt.gravity}")

        data = mujoco.MjData(model)
        qadr = model.jnt_qposadr[free[0]]
        data.qpos[qadr : qadr + 7] = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]
        mujoco.mj_kinematics(model, data)
        subtree = np.flatnonzero(model.body_rootid == body_id)
        masses = model.body_mass[subtree]
        m = float(model.body_subtreemass[body_id])
        r_com = masses @ data.xipos[subtree] / m
        J = np.zeros((3, 3))
        for b, mass in zip(subtree, masses, strict=True):
            R = data.ximat[b].reshape(3, 3)
            d = data.xipos[b] - r_com
            J += R @ np.diag(model.body_inertia[b]) @ R.T + mass * (
                d @ d * np.eye(3) - np.outer(d, d)
            )

        sites_in_subtree = set(np.flatnonzero(np.isin(model.site_bodyid, subtree)).tolist())
        actuator_ids, names, columns = [], [], []
        for i in range(model.nu):
            if model.actuator_trntype[i] != mujoco.mjtTrn.mjTRN_SITE:
                continue
            site = int(model.actuator_trnid[i, 0])
            if site not in sites_in_subtree:
                continue
            name = model.actuator(i).name or f"#{i}"
            if (
                model.actuator_gaintype[i] != mujoco.mjtGain.mjGAIN_FIXED
                or model.actuator_biastype[i] != mujoco.mjtBias.mjBIAS_NONE
                or model.actuator_trnid[i, 1] >= 0
            ):
                raise UnflyableModelError(
                    f"actuator {name!r} of {where} must have a fixed gain, no bias and no refsite"
                )
            if not model.actuator_ctrllimited[i]:
                raise UnflyableModelError(f"actuator {name!r} of {where} has no ctrlrange")
            R = data.site_xmat[site].reshape(3, 3)
            gear = model.actuator_gear[i] * model.actuator_gainprm[i, 0]
            force = R @ gear[:3]
            torque = R @ gear[3:] + np.cross(data.site_xpos[site] - r_com, force)
            actuator_ids.append(i)
            names.append(name)
            columns.append(np.concatenate([force, torque]))
        ids = np.array(actuator_ids, dtype=int)
        return cls(
            name=root_body_name,
            m=m,
            J=J,
            r_com=r_com,
            g=float(-model.opt.gravity[2]),
            B=np.array(columns).T.reshape(6, len(ids)),
            ctrl_min=model.actuator_ctrlrange[ids, 0],
            ctrl_max=model.actuator_ctrlrange[ids, 1],
            actuator_ids=tuple(actuator_ids),
            actuator_names=tuple(names),
        )


def _thrust_interval(lo: np.ndarray, hi: np.ndarray, a: np.ndarray) -> tuple[float, float]:
    """Range of T with ``lo <= T a <= hi`` for every actuator; empty when ``T_lo > T_hi``."""
    carries = np.abs(a) > 1e-12 * np.abs(a).max()
    a_c, lo_c, hi_c = a[carries], lo[carries], hi[carries]
    T_lo = float(np.max(np.where(a_c > 0.0, lo_c, hi_c) / a_c))
    T_hi = float(np.min(np.where(a_c > 0.0, hi_c, lo_c) / a_c))
    if np.any(lo[~carries] > 0.0) or np.any(hi[~carries] < 0.0):
        return T_lo, -np.inf
    return T_lo, T_hi
