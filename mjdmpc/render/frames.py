"""Frames of a recorded run, drawn off-screen in the MuJoCo scene, and the videos made of them.

A frame shows each UAV (the scene's MJCF vehicle, posed from the record, in its agent's colour,
drawn larger in wide shots) with the markers of :mod:`mjdmpc.render.markers` (path, start ring,
goal cube, faint D/2 sphere, optionally the predicted path; a red line joins a pair closer than
D) and the overlay of :mod:`mjdmpc.render.overlay` (run, time, minimum separation, followed UAV,
each UAV's number, a legend). UAVs are numbered 1..n everywhere, as in the plots.

Frame times and file formats: :mod:`mjdmpc.render.video`; poses, trails, predictions and the run
file: :mod:`mjdmpc.render.replay`; the camera: :mod:`mjdmpc.render.camera`; the GL backend
(``MUJOCO_GL``): :mod:`mjdmpc.render.gl`.
"""

from __future__ import annotations

import argparse
import functools
import logging
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from tqdm import tqdm

from mjdmpc import palette
from mjdmpc.render.camera import camera_path, metres_per_pixel, project, sees_sky
from mjdmpc.render.decimate import MESH_TOLERANCE_PX, decimate_meshes
from mjdmpc.render.fxaa import available as fxaa_available
from mjdmpc.render.gl import OffscreenRenderer, check_gl
from mjdmpc.render.markers import (
    GOAL_HALF_M,
    MarkerSizes,
    SceneMarkers,
    round_slices,
    sphere_mesh,
)
from mjdmpc.render.overlay import Overlay
from mjdmpc.render.replay import check_run, load_run_file, playback
from mjdmpc.render.video import (
    Antialias,
    Camera,
    VideoRequest,
    VideoRequestError,
    VideoWriter,
    check_video_request,
    frame_times,
)
from mjdmpc.sim import vehicles
from mjdmpc.sim.scene import (
    MODEL_PATH,
    build_scene,
    compile_vehicle,
    ground_height,
    uav_prefix,
    uav_root_bodies,
)

log = logging.getLogger(__name__)


@functools.cache
def vehicle_radius(model_path: Path = MODEL_PATH) -> float:
    """Radius of the vehicle model about its origin (m): the farthest bounding sphere of the
    geoms of its free body."""
    model, body = compile_vehicle(model_path)
    mine = np.flatnonzero(model.geom_bodyid == body)
    return float(np.max(np.linalg.norm(model.geom_pos[mine], axis=1) + model.geom_rbound[mine]))


def run_vehicles(summary: dict[str, Any], n: int, vehicle: str | None = None) -> list[Path]:
    """The MJCF of each of the run's n UAVs: ``vehicle`` when given, else those the run's MuJoCo
    plant flew (its summary's ``vehicle_paths``), else the default quadrotor."""
    if vehicle is not None:
        return [e.path for e in vehicles.fleet(vehicle, n)]
    flown = (summary.get("plant_summary") or {}).get("vehicle_paths")
    if flown and len(flown) == n and all(Path(p).is_file() for p in flown):
        return [Path(p) for p in flown]
    return [MODEL_PATH] * n


def _scaled(spec: mujoco.MjSpec, n: int, scale: float) -> None:
    """Scales each vehicle's geoms and meshes about its origin (a drawing aid: the render model
    is never simulated)."""
    prefixes = tuple(uav_prefix(i) for i in range(n))
    for geom in spec.geoms:
        if geom.name.startswith(prefixes) or geom.parent.name.startswith(prefixes):
            geom.pos = scale * np.asarray(geom.pos)
            geom.size = scale * np.asarray(geom.size)
            if not np.isnan(geom.fromto[0]):
                geom.fromto = scale * np.asarray(geom.fromto)
    for mesh in spec.meshes:
        if mesh.name.startswith(prefixes):
            mesh.scale = scale * np.asarray(mesh.scale)


_ROUND = (
    mujoco.mjtGeom.mjGEOM_SPHERE,
    mujoco.mjtGeom.mjGEOM_CAPSULE,
    mujoco.mjtGeom.mjGEOM_CYLINDER,
    mujoco.mjtGeom.mjGEOM_ELLIPSOID,
)


def _tessellate(
    model: mujoco.MjModel, option: mujoco.MjvOption, metres_per_px: float | None
) -> None:
    """Sets how finely the render context tessellates the model's round shapes (the vehicles'
    cylinders, capsules and spheres in the groups ``option`` draws): no finer than the frame
    shows (:func:`mjdmpc.render.markers.round_slices`) at the nearest distance the camera sees
    them from, ``metres_per_px`` there (None: as the model says).
    """
    if metres_per_px is None:
        return
    quality = model.vis.quality
    drawn = np.asarray(option.geomgroup, dtype=bool)[np.clip(model.geom_group, 0, 5)]
    drawn &= (model.geom_group < 6) & np.isin(model.geom_type, _ROUND)
    radius = float(model.geom_size[drawn, 0].max(initial=0.0))
    slices = round_slices(radius / metres_per_px, int(quality.numslices))
    stacks = 2 * math.ceil(slices * quality.numstacks / quality.numslices / 2.0)
    quality.numslices, quality.numstacks = slices, max(4, min(int(quality.numstacks), stacks))


def _add_spheres(
    spec: mujoco.MjSpec, radii: set[float], metres_per_px: float | None
) -> dict[float, str]:
    """Adds a sphere mesh of each radius (m) for the markers, tessellated for the view as
    :func:`_tessellate` (None: as finely as the model's round shapes); returns their names."""
    most = int(spec.visual.quality.numslices)
    names = {}
    for k, radius in enumerate(sorted(radii)):
        slices = most if metres_per_px is None else round_slices(radius / metres_per_px, most)
        vertices, faces = sphere_mesh(radius, slices)
        names[radius] = f"render/sphere{k}"
        spec.add_mesh(
            name=names[radius], uservert=vertices.ravel().tolist(), userface=faces.ravel().tolist()
        )
    return names


@functools.cache
def _fxaa_builds() -> bool:
    """Whether the FXAA filter builds here; warns (once a process) where it does not."""
    if fxaa_available():
        return True
    log.warning("--antialias fxaa needs a C compiler; the frames are multisampled instead")
    return False


def frames(
    arrays: dict[str, np.ndarray],
    summary: dict[str, Any],
    request: VideoRequest,
    vehicle: str | None = None,
) -> Iterator[np.ndarray]:
    """The video's frames, each (height, width, 3) uint8 RGB, in order.

    Args:
        arrays: The run's arrays (``Recorder.arrays()`` or ``recorder.load_run``).
        summary: The run's summary (``Run.summary()``).
        request: Frame size, rate, speed, camera and what is drawn.
        vehicle: The vehicle drawn (a built-in name or an MJCF); None: the run's own.

    Raises:
        RunFileError: the run lacks what a video needs.
        RenderSetupError: no off-screen GL context.
    """
    play = playback(arrays, summary, request)
    colors = palette.colors(play.n)
    paths = run_vehicles(summary, play.n, vehicle)
    spec = build_scene(paths, play.positions[0], np.zeros(play.n), colors)
    fovy = float(spec.visual.global_.fovy)
    radius = max(vehicle_radius(p) for p in set(paths))
    pad = max(play.D / 2.0, math.sqrt(3.0) * GOAL_HALF_M)
    cameras = camera_path(play, request, fovy, pad)
    mpp = metres_per_pixel(float(np.median(cameras.distance)), fovy, request.height)
    sizes = MarkerSizes.for_view(mpp, radius, request.height)
    if sizes.vehicle_scale > 1.0:
        _scaled(spec, play.n, sizes.vehicle_scale)
    spec.visual.global_.offwidth = request.width
    spec.visual.global_.offheight = request.height
    fxaa = request.antialias is Antialias.FXAA and _fxaa_builds()
    if request.antialias is Antialias.NONE or fxaa:
        spec.visual.quality.offsamples = 0
    # the overview and the orbit see everything from beyond the padded volume's half diagonal
    reach = 0.5 * float(np.linalg.norm(play.volume[1] - play.volume[0] + 2.0 * pad))
    near_m = float(np.min(cameras.distance)) - reach
    near_mpp = (
        metres_per_pixel(near_m, fovy, request.height)
        if request.camera is not Camera.FOLLOW and near_m > 0.0
        else None
    )
    radii = {sizes.body_radius_m} - {0.0} | ({play.D / 2.0} if request.spheres else set())
    meshes = _add_spheres(spec, radii, near_mpp)
    model = spec.copy().compile()  # a compiled spec keeps its meshes' loaded data: a copy
    if near_mpp is not None:
        prefixes = tuple(uav_prefix(i) for i in range(play.n))
        if decimate_meshes(spec, model, prefixes, MESH_TOLERANCE_PX * near_mpp):
            try:
                model = spec.compile()
            except ValueError as e:  # a vehicle's meshes MuJoCo will not take simplified
                log.info("vehicle meshes drawn as the model has them: %s", e)
    option, camera = mujoco.MjvOption(), mujoco.MjvCamera()
    # the rotor sites are 5 mm spheres inside the motor hubs: unseen, but each costs a draw
    option.sitegroup[:] = 0
    _tessellate(model, option, near_mpp)
    data = mujoco.MjData(model)
    roots = uav_root_bodies(model, play.n)
    i_pos = model.jnt_qposadr[model.body_jntadr[roots]][:, None] + np.arange(3)
    i_quat = i_pos[:, :1] + np.arange(3, 7)
    feet_m = -min(ground_height(p) for p in set(paths))
    markers = SceneMarkers(
        play,
        request,
        colors,
        sizes,
        feet_m=feet_m,
        sphere_meshes={r: model.mesh(name).id for r, name in meshes.items()},
    )
    overlay = Overlay(play, markers.closest, request, colors, sizes.vehicle_scale)
    drawn_radius = sizes.vehicle_scale * radius
    focal_px = request.height / (2.0 * math.tan(math.radians(fovy) / 2.0))
    with OffscreenRenderer(model, request.width, request.height, fxaa) as renderer:
        scene = mujoco.MjvScene(model, maxgeom=model.ngeom + markers.budget)
        # a shadow pass draws unlit lines twice (doubling their colour); software GL pays for it
        scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        planes = np.flatnonzero(model.geom_type == mujoco.mjtGeom.mjGEOM_PLANE)
        ground_z = float(model.geom_pos[planes, 2].max()) if len(planes) else None
        far_m = float(model.vis.map.zfar * model.stat.extent)
        scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = sees_sky(cameras, fovy, ground_z, far_m)
        for j in range(len(play.t)):
            data.qpos[i_pos] = play.positions[j]
            data.qpos[i_quat] = play.quats[j]
            mujoco.mj_kinematics(model, data)
            mujoco.mj_camlight(model, data)
            cameras.apply(j, camera)
            mujoco.mjv_updateScene(
                model, data, option, None, camera, mujoco.mjtCatBit.mjCAT_ALL, scene
            )
            markers.add(scene, j)
            frame = renderer.render(scene)
            pixels, depth = project(scene, play.positions[j], *frame.shape[1::-1])
            offset = 0.7 * drawn_radius * focal_px / np.maximum(depth, 1e-9)
            anchors = pixels + offset[:, None] * np.array([1.0, -1.0])
            overlay.draw(frame, j, anchors, depth > drawn_radius)
            yield frame


def render_run(
    arrays: dict[str, np.ndarray],
    summary: dict[str, Any],
    request: VideoRequest,
    progress: bool = True,
    vehicle: str | None = None,
) -> Path:
    """Renders and encodes the run's video (``vehicle``: as :func:`frames`); everything is
    checked before the first frame.

    Returns:
        The video's path.

    Raises:
        VideoRequestError: a bad request (unwritable folder, no such UAV to follow).
        RunFileError: the run lacks what a video needs.
        RenderSetupError: no off-screen GL context; the message names the packages to install.
    """
    n = check_run(arrays, summary, "the run")
    check_video_request(request, n)
    check_gl()
    fine_t = arrays["fine_t"]
    count = len(frame_times(float(fine_t[-1] - fine_t[0]), request.fps, request.speed))
    with (
        VideoWriter(request) as writer,
        tqdm(
            total=count,
            desc=f"render {request.path.name}",
            unit="frame",
            leave=False,
            disable=not progress,
        ) as bar,
    ):
        for frame in frames(arrays, summary, request, vehicle):
            writer.write(frame)
            bar.update()
    log.info("wrote %d frames to %s", writer.frames, request.path)
    return request.path


def render_run_file(npz_path: str | Path, request: VideoRequest, progress: bool = True) -> Path:
    """Renders a saved run (``<stem>.npz``); as :func:`render_run`, the same frames.

    Raises:
        RunFileError: the file is missing or not a saved run (the message names it).
        VideoRequestError, RenderSetupError: as :func:`render_run`.
    """
    arrays, summary = load_run_file(npz_path)
    return render_run(arrays, summary, request, progress)


def _size(text: str) -> tuple[int, int]:
    width, sep, height = text.lower().partition("x")
    if not (sep and width.isdigit() and height.isdigit()):
        raise argparse.ArgumentTypeError(
            f"expected WIDTHxHEIGHT in pixels, e.g. 640x480, got {text!r}"
        )
    return int(width), int(height)


_FLAGS = {
    "path": "--video",
    "width": "--size",
    "height": "--size",
    "fps": "--fps",
    "speed": "--speed",
    "camera": "--camera",
    "follow": "--follow",
    "antialias": "--antialias",
}
"""The option of :func:`add_video_arguments` that sets each field of :class:`VideoRequest`."""


def add_video_arguments(parser: argparse.ArgumentParser, *, required: bool = False) -> None:
    """Adds ``--video OUT --size WxH --fps --speed --camera --follow --spheres/--no-spheres
    --predictions --antialias [msaa|fxaa|none]/--no-antialias`` to ``parser``."""
    parser.add_argument(
        "--video",
        type=Path,
        required=required,
        metavar="OUT",
        help="write a video of the run here (.mp4: H.264, .gif)",
    )
    parser.add_argument(
        "--size",
        type=_size,
        default=(640, 480),
        metavar="WxH",
        help="frame size in pixels (default: 640x480)",
    )
    parser.add_argument(
        "--fps", type=float, default=30.0, help="video frames per second (default: 30)"
    )
    parser.add_argument(
        "--speed",
        type=float,
        default=1.0,
        help="simulated seconds per video second (default: 1, real time)",
    )
    parser.add_argument(
        "--camera",
        choices=[c.value for c in Camera],
        default=Camera.OVERVIEW.value,
        help="overview: fixed on the whole scenario; follow: one UAV; orbit: circling "
        "(default: overview)",
    )
    parser.add_argument(
        "--follow",
        type=int,
        default=1,
        metavar="K",
        help="the UAV the follow camera follows, 1..n as in the plots (default: 1)",
    )
    parser.add_argument(
        "--spheres",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="draw each UAV's faint D/2 sphere, red when a pair is closer than D (default: on)",
    )
    parser.add_argument(
        "--predictions",
        action="store_true",
        help="draw each agent's shared predicted positions as a dotted path ahead of it",
    )
    smoothing = parser.add_mutually_exclusive_group()
    smoothing.add_argument(
        "--antialias",
        nargs="?",
        choices=[a.value for a in Antialias],
        const=Antialias.MULTISAMPLE.value,
        default=Antialias.MULTISAMPLE.value,
        metavar="{msaa,fxaa,none}",
        help="smooth edges: msaa multisamples (the finest lines; software GL draws a frame in "
        "about twice the time); fxaa filters the finished frame (a few ms a frame, lines "
        "under a pixel left broken); none leaves stepped edges (default: msaa)",
    )
    smoothing.add_argument(
        "--no-antialias",
        dest="antialias",
        action="store_const",
        const=Antialias.NONE.value,
        help="the same as --antialias none",
    )


def video_request_from_args(
    args: argparse.Namespace, n_uavs: int | None = None
) -> VideoRequest | None:
    """The checked request of :func:`add_video_arguments`' options, None without ``--video``.

    Call it before a simulation that is to be filmed: it also checks off-screen GL.

    Raises:
        VideoRequestError: a bad value, an unwritable folder, no such UAV to follow; the
            message starts with the option (``--follow: ...``).
        RenderSetupError: no off-screen GL context (the message names the packages).
    """
    if args.video is None:
        return None
    width, height = args.size
    try:
        request = VideoRequest(
            args.video,
            width,
            height,
            args.fps,
            args.speed,
            args.camera,
            args.follow,
            args.spheres,
            args.predictions,
            args.antialias,
        )
        check_video_request(request, n_uavs)
    except VideoRequestError as e:
        field, _, why = str(e).partition(": ")
        raise VideoRequestError(f"{_FLAGS.get(field, field)}: {why}") from e
    check_gl()
    return request


def cmd_render(args: argparse.Namespace) -> int:
    """``mjdmpc render RUN_FILE --video OUT ...``: exit status 0 when the video is written.

    A follow camera's UAV is checked against the run before anything is drawn.
    """
    arrays, summary = load_run_file(args.run_file)
    request = video_request_from_args(args, n_uavs=len(arrays["goals"]))
    path = render_run(arrays, summary, request, progress=not args.quiet, vehicle=args.vehicle)
    print(f"saved {path}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Adds the ``render`` subcommand (``func=cmd_render``) to the CLI's subparsers."""
    parser = subparsers.add_parser(
        "render",
        help="make a video of a saved run",
        description="Render a saved run (.npz from `mjdmpc run`) off-screen to an MP4 or GIF.",
    )
    parser.add_argument("run_file", type=Path, metavar="RUN_FILE", help="a saved run (.npz)")
    add_video_arguments(parser, required=True)
    parser.add_argument(
        "--vehicle",
        metavar="PATH_OR_NAME",
        help="draw this vehicle (a built-in name or an MJCF; default: the one the run flew)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(func=cmd_render)
    return parser
