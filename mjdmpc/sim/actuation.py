"""The vehicles' actuators applied as body wrenches, the way MuJoCo's site actuators apply them.

MuJoCo computes a site actuator's moment arm from the site's Jacobian, a (6, nv) product per
actuator and physics step, so a fleet of n vehicles with k actuators each costs O(n k nv) =
O(n^2) per step (at 100 quadrotors about 1 ms of a 1.2 ms step). Every actuator the loops fly
is a fixed gain on a site rigidly attached to its vehicle's free body
(:meth:`controllers.vehicle.model.VehicleModel.from_mujoco`), so its effect is the body-frame
wrench ``B @ force_ctrl``: the simulated scene has no actuators, and the plant sets the
generalized force of each vehicle's free joint from it once per physics step, between
``mj_step1`` and ``mj_step2``, with the attitude of that step: O(n). A free joint's
translational degrees of freedom move the body's origin in the world frame and its rotational
ones turn the body about that origin in the body frame, so the wrench enters ``qfrc_applied``
as the world-frame force ``R f`` and the body-frame torque about the origin ``tau + r_com x f``
(``r_com``: the centre of mass in the body frame): only the force needs the step's attitude.

Actuator dynamics are those MuJoCo would integrate: none (the force follows the control), a
first-order filter (``filter``: Euler, ``filterexact``: exact) with its ``dynprm[0]`` time
constant, ``actearly`` and ``actrange``. Controls are clamped to ``ctrlrange`` as MuJoCo clamps
them. ``Disturbances.motor_tau`` replaces every actuator's dynamics by an exact first-order lag.

Frames: B body FLU, the applied wrench world ENU. Units SI.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import mujoco
import numpy as np

from controllers.vehicle.model import VehicleModel

_FILTERS = {int(mujoco.mjtDyn.mjDYN_FILTER), int(mujoco.mjtDyn.mjDYN_FILTEREXACT)}


class UnsupportedActuatorError(ValueError):
    """An actuator whose effect is not a fixed wrench on the vehicle's free body; one line."""


def check_rigid(model: mujoco.MjModel, vehicle: VehicleModel) -> None:
    """Refuse actuators whose sites a joint moves against the vehicle's free body.

    Raises:
        UnsupportedActuatorError: naming the actuator and the joint's body.
    """
    root = model.body(vehicle.name).id
    for i, name in zip(vehicle.actuator_ids, vehicle.actuator_names, strict=True):
        body = int(model.site_bodyid[model.actuator_trnid[i, 0]])
        while body != root:
            if model.body_jntnum[body] > 0:
                raise UnsupportedActuatorError(
                    f"actuator {name!r} of {vehicle.name!r}: its site is on body "
                    f"{model.body(body).name!r}, which a joint moves against the free body; the "
                    "plant applies each actuator's wrench to the free body, so actuator sites must "
                    "be rigidly attached to it"
                )
            body = int(model.body_parentid[body])


def lag_time_constants(model: mujoco.MjModel, vehicle: VehicleModel) -> np.ndarray:
    """Time constant of each actuator's first-order dynamics, 0 for none, (n_act,) (s).

    Raises:
        UnsupportedActuatorError: dynamics other than none, filter or filterexact.
    """
    taus = np.zeros(vehicle.n_act)
    for k, (i, name) in enumerate(zip(vehicle.actuator_ids, vehicle.actuator_names, strict=True)):
        dyn = int(model.actuator_dyntype[i])
        if dyn in _FILTERS:
            taus[k] = float(model.actuator_dynprm[i, 0])
        elif dyn != int(mujoco.mjtDyn.mjDYN_NONE):
            raise UnsupportedActuatorError(
                f"actuator {name!r} of {vehicle.name!r} has dynamics "
                f"{mujoco.mjtDyn(dyn).name}; the plant integrates none, filter and filterexact"
            )
    return taus


class FleetActuation:
    """The actuators of one vehicle model's k vehicles, applied as wrenches on their roots.

    Args:
        model: The vehicle alone, compiled (its actuators and their dynamics).
        vehicle: Its nominal model (``B`` about the subtree's centre of mass, body frame).
        k: How many vehicles of this model fly.
        dt: Physics step (s).
        motor_tau: A first-order lag that replaces every actuator's dynamics (s); 0: the
            model's own.

    Raises:
        UnsupportedActuatorError: see :func:`check_rigid` and :func:`lag_time_constants`.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        vehicle: VehicleModel,
        k: int,
        dt: float,
        motor_tau: float = 0.0,
    ) -> None:
        check_rigid(model, vehicle)
        ids = list(vehicle.actuator_ids)
        if motor_tau > 0.0:
            taus = np.full(vehicle.n_act, motor_tau)
            decay = np.full(vehicle.n_act, math.exp(-dt / motor_tau))
            early = np.zeros(vehicle.n_act, dtype=bool)
            self._act_lo = self._act_hi = None
        else:
            taus = lag_time_constants(model, vehicle)
            exact = model.actuator_dyntype[ids] == mujoco.mjtDyn.mjDYN_FILTEREXACT
            lagged = taus > 0.0
            safe = np.where(lagged, taus, 1.0)
            decay = np.where(exact, np.exp(-dt / safe), 1.0 - dt / safe) * lagged
            # without dynamics the force follows the control at once, as with actearly
            early = model.actuator_actearly[ids].astype(bool) | ~lagged
            limited = model.actuator_actlimited[ids].astype(bool) & lagged
            self._act_lo = np.where(limited, model.actuator_actrange[ids, 0], -np.inf)
            self._act_hi = np.where(limited, model.actuator_actrange[ids, 1], np.inf)
        self.taus = taus
        """Time constant of each actuator's lag, 0 for none, (n_act,) (s)."""
        self.k = k
        self._decay = decay
        self._early = early
        self._lagged = bool(np.any(decay > 0.0))
        self._ctrl_lo, self._ctrl_hi = vehicle.ctrl_min, vehicle.ctrl_max
        B = np.array(vehicle.B)
        B[3:] += np.cross(vehicle.r_com, B[:3].T).T  # torques about the body origin
        self._B_T = B.T.copy()
        self.act = np.zeros((k, vehicle.n_act))
        self.ctrl = np.zeros((k, vehicle.n_act))

    @property
    def lagged(self) -> bool:
        """Whether any actuator's force lags its control (then each physics step differs)."""
        return self._lagged

    def reset(self) -> None:
        """Controls and actuator states at zero."""
        self.act[:] = 0.0
        self.ctrl[:] = 0.0

    def set_ctrl(self, ctrl: np.ndarray) -> None:
        """Hold the controls ``ctrl`` (k, n_act), clamped to the control ranges."""
        np.minimum(np.maximum(ctrl, self._ctrl_lo), self._ctrl_hi, out=self.ctrl)
        if not self._lagged:
            self.act[:] = self.ctrl

    def body_wrench(self) -> np.ndarray:
        """Advance the actuator states by one physics step; the body-frame wrench about the
        body origin during that step, [force, torque], (k, 6) (N, N m)."""
        if not self._lagged:
            return self.act @ self._B_T
        after = self.ctrl + (self.act - self.ctrl) * self._decay
        if self._act_lo is not None:
            np.minimum(np.maximum(after, self._act_lo), self._act_hi, out=after)
        force = np.where(self._early, after, self.act)
        self.act = after
        return force @ self._B_T


def world_force(R: np.ndarray, force: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Body-frame forces rotated to the world, ``R f``, (n, 3).

    Args:
        R: Body-to-world rotations, (n, 3, 3).
        force: Body-frame forces, (n, 3).
        out: Where to write the result, (n, 3) (a view of ``qfrc_applied``); None: a new array.
    """
    return np.add.reduce(R * force[:, None, :], axis=2, out=out)


def fleet_lags(
    models: Sequence[tuple[mujoco.MjModel, VehicleModel]], motor_tau: float
) -> list[float]:
    """Every actuator lag of the fleet's vehicle models (s): ``motor_tau`` where it is set,
    else the models' own."""
    if motor_tau > 0.0:
        return [motor_tau]
    taus = [lag_time_constants(m, v) for m, v in models]
    return [float(t) for ts in taus for t in ts if t > 0.0]
