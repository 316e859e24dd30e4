"""Multi-UAV MuJoCo scene assembled in memory from vehicle MJCFs.

Each vehicle is its model file attached under a world frame at its start pose, with every name
prefixed ``uav{i}/`` and its agent's colour (:mod:`mjdmpc.palette`) on its livery: the material
named ``livery`` where the model has one, else the first material its geoms use, else the geoms
themselves. Any published multirotor MJCF is taken as published: the vehicle is the one body
with a free joint (however the world body's frames nest it); the model's own world dressing
(floor geoms, world lights and cameras, keyframes) is left out, since the scene brings its own;
cameras and lights on the vehicle's bodies are kept; the model's ``<option>`` becomes the
scene's (the plant may override the time step, and says so).

Start poses are exact: vehicle ``i``'s free joint starts at ``starts[i]`` with yaw ``yaws[i]``
whatever the model's own root ``pos``/``quat`` or enclosing frames (the attachment frame undoes
them).

Take-off from the ground: the MPC position of a vehicle is its body-frame origin, and the
scenarios start vehicles at z = 0. The ground plane is therefore placed at the lowest
:func:`ground_height` of the vehicles, minus the height of the body origin above the lowest
point of the landing gear (measured from the compiled vehicle model), so that a vehicle whose
origin is at z = 0 stands on its feet.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from pathlib import Path
from xml.etree import ElementTree

import mujoco
import numpy as np

from mjdmpc import palette

MODEL_DIR = Path(__file__).resolve().parents[2] / "models"
"""Where the built-in vehicle models live."""

MODEL_PATH = MODEL_DIR / "quadrotor.xml"
"""The default vehicle model."""

LIVERY_MATERIAL = "livery"
"""Material of a vehicle model that takes the agent's colour, where the model has one."""

OPTION_FIELDS = (
    "timestep",
    "integrator",
    "cone",
    "jacobian",
    "solver",
    "iterations",
    "tolerance",
    "ls_iterations",
    "ls_tolerance",
    "noslip_iterations",
    "noslip_tolerance",
    "ccd_iterations",
    "ccd_tolerance",
    "impratio",
    "gravity",
    "wind",
    "magnetic",
    "density",
    "viscosity",
    "o_margin",
    "o_solref",
    "o_solimp",
    "o_friction",
    "disableflags",
    "enableflags",
)
"""``<option>`` fields a vehicle model carries into the scene."""


class VehicleFileError(ValueError):
    """A vehicle MJCF that cannot be read or holds no single free-flying body; one line."""


def uav_prefix(i: int) -> str:
    """Name prefix of vehicle ``i`` in the scene."""
    return f"uav{i}/"


def _one_line(text: str) -> str:
    return "; ".join(part.strip() for part in str(text).splitlines() if part.strip())


def load_vehicle_spec(model_path: Path | str) -> mujoco.MjSpec:
    """The vehicle MJCF as a spec, its world dressing and keyframes left out.

    Raises:
        VehicleFileError: the file is missing or not valid MJCF (MuJoCo's reason, one line),
            or it has no body or more than one body with a free joint.
    """
    path = Path(model_path)
    if not path.is_file():
        raise VehicleFileError(f"vehicle model {str(path)!r}: no such file")
    try:
        spec = mujoco.MjSpec.from_file(str(path))
    except ValueError as e:
        raise VehicleFileError(f"vehicle model {str(path)!r}: {_one_line(e)}") from None
    root = free_body(spec, str(path))
    if not root.name:
        root.name = "vehicle"
    keep = _ancestors(root)
    for key in list(spec.keys):
        spec.delete(key)
    world = spec.worldbody
    for element in (*world.geoms, *world.sites, *world.lights, *world.cameras):
        if element.parent.name == "world":
            spec.delete(element)
    for body in list(world.bodies):
        if body.parent.name == "world" and body.name not in keep:
            spec.delete(body)
    return spec


def _ancestors(body: mujoco.MjsBody) -> set[str]:
    names = set()
    while body is not None and body.name != "world":
        names.add(body.name)
        body = body.parent
    return names


def free_body(spec: mujoco.MjSpec, where: str) -> mujoco.MjsBody:
    """The one body of ``spec`` with a free joint.

    Raises:
        VehicleFileError: none, or more than one.
    """
    free = [j.parent for j in spec.joints if j.type == mujoco.mjtJoint.mjJNT_FREE]
    if len(free) == 1:
        return free[0]
    bodies = [b.name or "(unnamed)" for b in spec.bodies if b.name != "world"]
    if not free:
        raise VehicleFileError(
            f"vehicle model {where!r}: no body has a free joint, so nothing can fly "
            f"(bodies: {', '.join(bodies) or 'none'}); give the vehicle's root body <freejoint/>"
        )
    raise VehicleFileError(
        f"vehicle model {where!r}: {len(free)} bodies have a free joint "
        f"({', '.join(b.name or '(unnamed)' for b in free)}); a vehicle model holds one"
    )


@functools.lru_cache(maxsize=32)
def _compiled_vehicle(model_path: str) -> tuple[mujoco.MjModel, int]:
    spec = load_vehicle_spec(model_path)
    name = free_body(spec, model_path).name
    try:
        model = spec.compile()
    except ValueError as e:
        raise VehicleFileError(f"vehicle model {model_path!r}: {_one_line(e)}") from None
    return model, model.body(name).id


def compile_vehicle(model_path: Path | str) -> tuple[mujoco.MjModel, int]:
    """The vehicle model alone, compiled (cached; do not modify), and its free body's id."""
    return _compiled_vehicle(str(Path(model_path).resolve()))


def model_pose(model_path: Path | str) -> tuple[np.ndarray, np.ndarray]:
    """World position (3,) and quaternion [w, x, y, z] (4,) the model gives its free body."""
    model, body = compile_vehicle(model_path)
    adr = model.jnt_qposadr[model.body_jntadr[body]]
    return model.qpos0[adr : adr + 3].copy(), model.qpos0[adr + 3 : adr + 7].copy()


def ground_height(model_path: Path | str = MODEL_PATH) -> float:
    """Height of the ground on which the vehicle stands when its origin is at z = 0 (m).

    The lowest point of the vehicle's collision geoms (those with a nonzero contype or
    conaffinity), from their bounding boxes, with the free body level at the origin. It is exact
    for the sphere feet of ``models/quadrotor.xml``.

    Raises:
        VehicleFileError: as :func:`load_vehicle_spec`, or no collision geoms.
    """
    model, body = compile_vehicle(model_path)
    data = mujoco.MjData(model)
    adr = model.jnt_qposadr[model.body_jntadr[body]]
    data.qpos[adr : adr + 7] = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]
    mujoco.mj_kinematics(model, data)
    mine = model.body_rootid[model.geom_bodyid] == model.body_rootid[body]
    colliding = np.flatnonzero(mine & ((model.geom_contype != 0) | (model.geom_conaffinity != 0)))
    if colliding.size == 0:
        raise VehicleFileError(f"vehicle model {str(model_path)!r} has no collision geoms")
    R_z = data.geom_xmat[colliding, 6:9]
    centre, half = model.geom_aabb[colliding, :3], model.geom_aabb[colliding, 3:]
    bottom = data.geom_xpos[colliding, 2] + (R_z * centre).sum(1) - (np.abs(R_z) * half).sum(1)
    return float(bottom.min())


def stated_timestep(model_path: Path | str) -> float | None:
    """The time step the model's ``<option>`` states (s), or None when it states none."""
    try:
        root = ElementTree.parse(model_path).getroot()
    except (OSError, ElementTree.ParseError) as e:
        raise VehicleFileError(f"vehicle model {str(model_path)!r}: {_one_line(e)}") from None
    stated = [o.get("timestep") for o in root.iter("option") if o.get("timestep") is not None]
    if stated:
        return float(stated[-1])
    value = float(load_vehicle_spec(model_path).option.timestep)  # from an <include>
    return value if value != mujoco.MjSpec().option.timestep else None


def _tint(spec: mujoco.MjSpec, prefix: str, rgba: np.ndarray) -> None:
    """Give the vehicle attached under ``prefix`` its colour (see the module docstring)."""
    livery = spec.material(prefix + LIVERY_MATERIAL)
    if livery is not None:
        livery.rgba = rgba
        return
    geoms = [g for g in spec.geoms if g.name.startswith(prefix) or _owner(g).startswith(prefix)]
    for geom in geoms:
        if geom.material:
            material = spec.material(geom.material)
            if material is not None:
                material.rgba = [*rgba[:3], material.rgba[3] * rgba[3]]
                return
    for geom in geoms:
        geom.rgba = rgba


def _owner(geom: mujoco.MjsGeom) -> str:
    return geom.parent.name if geom.parent is not None else ""


def _frame_pose(
    start: np.ndarray, yaw: float, p0: np.ndarray, q0: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Attachment frame that puts a body the model poses at (p0, q0) at (start, yaw)."""
    q_start = np.array([math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)])
    q0_inv, q_frame = np.zeros(4), np.zeros(4)
    mujoco.mju_negQuat(q0_inv, q0)
    mujoco.mju_mulQuat(q_frame, q_start, q0_inv)
    moved = np.zeros(3)
    mujoco.mju_rotVecQuat(moved, p0, q_frame)
    return np.asarray(start, dtype=float) - moved, q_frame


def build_scene(
    model_path: Path | str | Sequence[Path | str],
    starts: np.ndarray,
    yaws: np.ndarray,
    colors: np.ndarray | None = None,
    *,
    timestep: float | None = 0.0025,
    physics_only: bool = False,
) -> mujoco.MjSpec:
    """Scene spec with one vehicle per start pose.

    Args:
        model_path: Vehicle MJCF, or one per vehicle (a mixed fleet); each holds one body with
            a free joint (the vehicle).
        starts: Start positions of the vehicle origins, world ENU, (n, 3) (m).
        yaws: Start yaw angles about world z, (n,) (rad).
        colors: RGBA per vehicle, (n, 4); defaults to :func:`mjdmpc.palette.colors`.
        timestep: Physics time step (s); None keeps the first model's.
        physics_only: Leave out what the simulation does not use (:func:`physics_template`):
            each vehicle keeps its bodies, joints, inertia and colliding geoms, and none of
            its visual geoms, materials or actuators. For a plant, never for drawing.

    Returns:
        The uncompiled scene; vehicle ``i``'s names carry the prefix ``uav{i}/``. Its options
        are the first model's (a mixed fleet shares them).

    Raises:
        VehicleFileError: a model that cannot be read or has no single free body.
        ValueError: inconsistent shapes.
    """
    starts = np.asarray(starts, dtype=float)
    yaws = np.asarray(yaws, dtype=float)
    if starts.ndim != 2 or starts.shape[1] != 3 or starts.shape[0] < 1:
        raise ValueError(f"starts must have shape (n, 3) with n >= 1, got {starts.shape}")
    n = starts.shape[0]
    if yaws.shape != (n,):
        raise ValueError(f"yaws must have shape ({n},), got {yaws.shape}")
    paths = vehicle_paths(model_path, n)
    colors = palette.colors(n) if colors is None else np.asarray(colors, dtype=float)
    if colors.shape != (n, 4):
        raise ValueError(f"colors must have shape ({n}, 4), got {colors.shape}")
    if timestep is not None and not (math.isfinite(timestep) and timestep > 0.0):
        raise ValueError(f"timestep must be positive, got {timestep}")

    load = physics_template if physics_only else load_vehicle_spec
    templates = {p: load(p) for p in dict.fromkeys(paths)}
    spec = mujoco.MjSpec()
    spec.modelname = "mjdmpc_scene"
    first = templates[paths[0]]
    for name in OPTION_FIELDS:
        setattr(spec.option, name, getattr(first.option, name))
    if timestep is not None:
        spec.option.timestep = timestep
    _add_environment(spec, min(ground_height(p) for p in templates))
    for i in range(n):
        p0, q0 = model_pose(paths[i])
        pos, quat = _frame_pose(starts[i], float(yaws[i]), p0, q0)
        frame = spec.worldbody.add_frame(pos=pos, quat=quat)
        template = templates[paths[i]].copy()
        for name in OPTION_FIELDS:  # the scene's options win without a conflict warning
            setattr(template.option, name, getattr(spec.option, name))
        spec.attach(template, prefix=uav_prefix(i), frame=frame)
        if not physics_only:
            _tint(spec, uav_prefix(i), colors[i])
    return spec


def physics_template(model_path: Path | str) -> mujoco.MjSpec:
    """The vehicle as the physics sees it: :func:`load_vehicle_spec` less its visual elements
    and its actuators.

    Geoms that collide with nothing and are referenced by nothing go, with the materials,
    textures and unused meshes (MuJoCo's ``discard_visual``; a body whose inertia came from
    such geoms keeps it as an explicit inertial, so mass and inertia are unchanged). The
    actuators go too: :mod:`mjdmpc.sim.actuation` applies their wrench (a site actuator costs
    each physics step a Jacobian over all of the scene's degrees of freedom). Each of those
    geoms costs the physics a pose per step: at 100 quadrotors the visual and mass geoms
    alone took seven times the time of the rest of the step.

    Raises:
        VehicleFileError: as :func:`load_vehicle_spec`.
    """
    spec = load_vehicle_spec(model_path)
    try:
        spec.discard_visual()
    except ValueError as e:
        raise VehicleFileError(f"vehicle model {str(model_path)!r}: {_one_line(e)}") from None
    for actuator in list(spec.actuators):
        spec.delete(actuator)
    return spec


def vehicle_paths(model_path: Path | str | Sequence[Path | str], n: int) -> list[Path]:
    """One resolved model path per vehicle, (n,).

    Raises:
        ValueError: a sequence whose length is not ``n``.
    """
    if isinstance(model_path, str | Path):
        return [Path(model_path).resolve()] * n
    paths = [Path(p).resolve() for p in model_path]
    if len(paths) != n:
        raise ValueError(f"need one vehicle model per start ({n}), got {len(paths)}")
    return paths


def compile_scene(
    model_path: Path | str | Sequence[Path | str],
    starts: np.ndarray,
    yaws: np.ndarray,
    colors: np.ndarray | None = None,
    *,
    timestep: float | None = 0.0025,
    physics_only: bool = False,
) -> mujoco.MjModel:
    """Compiled :func:`build_scene`."""
    spec = build_scene(
        model_path, starts, yaws, colors, timestep=timestep, physics_only=physics_only
    )
    return spec.compile()


def uav_root_bodies(model: mujoco.MjModel, n: int) -> np.ndarray:
    """Body ids of the vehicles' free bodies, (n,), in agent order.

    Raises:
        ValueError: vehicle ``i`` does not have exactly one body with a free joint.
    """
    free = model.jnt_bodyid[model.jnt_type == mujoco.mjtJoint.mjJNT_FREE]
    roots = []
    for i in range(n):
        mine = [int(b) for b in free if model.body(int(b)).name.startswith(uav_prefix(i))]
        if len(mine) != 1:
            raise ValueError(f"expected one free body named {uav_prefix(i)}*, got {len(mine)}")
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
