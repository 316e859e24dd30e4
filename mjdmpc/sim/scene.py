"""Multi-UAV MuJoCo scene assembled in memory from the one vehicle MJCF.

Each vehicle is the model file attached under a world frame at its start pose, with every name
prefixed ``uav{i}/`` and its livery material given its agent's colour (:mod:`mjdmpc.palette`).
The scene adds the physics options, a ground plane, lights and a skybox.

Take-off from the ground: the MPC position of a vehicle is its body-frame origin, and the
scenarios start vehicles at z = 0. The ground plane is therefore placed at
``z_ground = ground_height(model_path)``, minus the height of the body origin above the lowest
point of the landing gear (measured from the compiled vehicle model), so that a vehicle whose
origin is at z = 0 stands on its feet.
"""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np

from mjdmpc import palette

MODEL_PATH = Path(__file__).resolve().parents[2] / "models" / "quadrotor.xml"
"""The default vehicle model."""

LIVERY_MATERIAL = "livery"
"""Material of the vehicle model that takes the agent's colour."""


def uav_prefix(i: int) -> str:
    """Name prefix of vehicle ``i`` in the scene."""
    return f"uav{i}/"


def _root_body(spec: mujoco.MjSpec, where: str) -> mujoco.MjsBody:
    bodies = spec.worldbody.bodies
    if len(bodies) != 1:
        raise ValueError(f"{where} must have exactly one top-level body, found {len(bodies)}")
    return bodies[0]


def ground_height(model_path: Path | str = MODEL_PATH) -> float:
    """Height of the ground on which the vehicle stands when its origin is at z = 0 (m).

    The lowest point of the vehicle's collision geoms (those with a nonzero contype or
    conaffinity), from their bounding boxes, with the root body level at the origin. It is exact
    for the sphere feet of ``models/quadrotor.xml``.
    """
    spec = mujoco.MjSpec.from_file(str(model_path))
    root = _root_body(spec, str(model_path))
    root.pos, root.quat = [0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    colliding = np.flatnonzero((model.geom_contype != 0) | (model.geom_conaffinity != 0))
    if colliding.size == 0:
        raise ValueError(f"{model_path} has no collision geoms to stand on")
    R_z = data.geom_xmat[colliding, 6:9]
    centre, half = model.geom_aabb[colliding, :3], model.geom_aabb[colliding, 3:]
    bottom = data.geom_xpos[colliding, 2] + (R_z * centre).sum(1) - (np.abs(R_z) * half).sum(1)
    return float(bottom.min())


def build_scene(
    model_path: Path | str,
    starts: np.ndarray,
    yaws: np.ndarray,
    colors: np.ndarray | None = None,
    *,
    timestep: float = 0.0025,
) -> mujoco.MjSpec:
    """Scene spec with one vehicle per start pose.

    Args:
        model_path: Vehicle MJCF with exactly one top-level body (the free-flying root).
        starts: Start positions of the vehicle origins, world ENU, (n, 3) (m).
        yaws: Start yaw angles about world z, (n,) (rad).
        colors: RGBA per vehicle, (n, 4); defaults to :func:`mjdmpc.palette.colors`.
        timestep: Physics time step (s).

    Returns:
        The uncompiled scene; vehicle ``i``'s names carry the prefix ``uav{i}/``.

    Raises:
        ValueError: inconsistent shapes, or a model without one top-level body or without the
            livery material.
    """
    starts = np.asarray(starts, dtype=float)
    yaws = np.asarray(yaws, dtype=float)
    if starts.ndim != 2 or starts.shape[1] != 3 or starts.shape[0] < 1:
        raise ValueError(f"starts must have shape (n, 3) with n >= 1, got {starts.shape}")
    n = starts.shape[0]
    if yaws.shape != (n,):
        raise ValueError(f"yaws must have shape ({n},), got {yaws.shape}")
    colors = palette.colors(n) if colors is None else np.asarray(colors, dtype=float)
    if colors.shape != (n, 4):
        raise ValueError(f"colors must have shape ({n}, 4), got {colors.shape}")
    if not (math.isfinite(timestep) and timestep > 0.0):
        raise ValueError(f"timestep must be positive, got {timestep}")

    template = mujoco.MjSpec.from_file(str(model_path))
    _root_body(template, str(model_path))
    if template.material(LIVERY_MATERIAL) is None:
        raise ValueError(f"{model_path} has no material named {LIVERY_MATERIAL!r}")

    spec = mujoco.MjSpec()
    spec.modelname = "mjdmpc_scene"
    spec.option.timestep = timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_EULER
    _add_environment(spec, ground_height(model_path))
    for i in range(n):
        half_yaw = 0.5 * yaws[i]
        frame = spec.worldbody.add_frame(
            pos=starts[i], quat=[math.cos(half_yaw), 0.0, 0.0, math.sin(half_yaw)]
        )
        spec.attach(template.copy(), prefix=uav_prefix(i), frame=frame)
        spec.material(uav_prefix(i) + LIVERY_MATERIAL).rgba = colors[i]
    return spec


def compile_scene(
    model_path: Path | str,
    starts: np.ndarray,
    yaws: np.ndarray,
    colors: np.ndarray | None = None,
    *,
    timestep: float = 0.0025,
) -> mujoco.MjModel:
    """Compiled :func:`build_scene`."""
    return build_scene(model_path, starts, yaws, colors, timestep=timestep).compile()


def uav_root_bodies(model: mujoco.MjModel, n: int) -> np.ndarray:
    """Body ids of the vehicles' root bodies, (n,), in agent order.

    Raises:
        ValueError: vehicle ``i`` does not have exactly one top-level body.
    """
    top = [b for b in range(1, model.nbody) if model.body_parentid[b] == 0]
    roots = []
    for i in range(n):
        mine = [b for b in top if model.body(b).name.startswith(uav_prefix(i))]
        if len(mine) != 1:
            raise ValueError(f"expected one top-level body named {uav_prefix(i)}*, got {len(mine)}")
        roots.append(mine[0])
    return np.array(roots, dtype=int)


def _add_environment(spec: mujoco.MjSpec, z_ground: float) -> None:
    """Ground plane at ``z_ground``, sun and fill lights, a gradient skybox."""
    spec.add_texture(
        name="sky",
        type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
        rgb1=[0.45, 0.65, 0.9],
        rgb2=[0.05, 0.1, 0.2],
        width=512,
        height=3072,
    )
    spec.add_texture(
        name="grid",
        type=mujoco.mjtTexture.mjTEXTURE_2D,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
        mark=mujoco.mjtMark.mjMARK_EDGE,
        rgb1=[0.3, 0.34, 0.3],
        rgb2=[0.24, 0.28, 0.24],
        markrgb=[0.6, 0.6, 0.6],
        width=300,
        height=300,
    )
    ground = spec.add_material(name="ground", texrepeat=[1.0, 1.0], texuniform=True)
    ground.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "grid"
    spec.worldbody.add_geom(
        name="ground",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[0.0, 0.0, 1.0],
        pos=[0.0, 0.0, z_ground],
        material="ground",
    )
    spec.worldbody.add_light(
        name="sun",
        type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
        pos=[0.0, 0.0, 50.0],
        dir=[0.3, 0.2, -1.0],
        diffuse=[0.8, 0.8, 0.8],
        specular=[0.2, 0.2, 0.2],
        castshadow=True,
    )
    spec.worldbody.add_light(
        name="fill",
        type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
        pos=[0.0, 0.0, 50.0],
        dir=[-0.4, -0.3, -1.0],
        diffuse=[0.3, 0.3, 0.3],
        castshadow=False,
    )
