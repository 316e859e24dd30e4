"""Frames of a recorded run, drawn off-screen in the MuJoCo scene, and the videos made of them.

A frame shows each UAV (the scene's MJCF vehicle, posed from the record, in its agent's colour)
inside a translucent sphere of radius D/2 in the same colour, so that two spheres overlap exactly
when a pair is closer than D; such a pair is joined by a red line and its spheres turn red. Each
UAV's flown path up to the frame's time is a trail of unlit lines in its colour, its goal a
translucent cube, the box around starts, goals and paths a grey wireframe. Two text lines give
the run and the simulated time with the current minimum separation.

What a video shows when (frame times, poses) and its file formats: :mod:`mjdmpc.render.video`;
the GL backend (``MUJOCO_GL``): :mod:`mjdmpc.render.gl`.
"""

from __future__ import annotations

import argparse
import logging
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from PIL import Image, ImageDraw, ImageFont
from tqdm import tqdm

from mjdmpc.metrics import pairwise_distances
from mjdmpc.render.gl import OffscreenRenderer, check_gl
from mjdmpc.render.video import (
    Camera,
    Playback,
    VideoRequest,
    VideoWriter,
    check_run,
    check_video_request,
    frame_times,
    load_run_file,
    playback,
)
from mjdmpc.sim.scene import MODEL_PATH, PALETTE, build_scene, uav_root_bodies

log = logging.getLogger(__name__)

HALO_ALPHA = 0.3
"""Opacity of the D/2 sphere around each UAV."""
GOAL_HALF_M = 0.4
"""Half the edge of a goal marker, a cube (m)."""
GOAL_ALPHA = 0.55
"""Opacity of a goal marker."""
CLOSE_RGBA = (1.0, 0.0, 0.0, 1.0)
"""Colour of a pair closer than D."""
VOLUME_RGBA = (0.85, 0.85, 0.85, 1.0)
"""Colour of the edges of the scenario volume."""
OVERVIEW_AZIMUTH_DEG = 120.0
"""Viewing direction of the overview, about world z from +x: matplotlib's default 3-D view."""
OVERVIEW_ELEVATION_DEG = -28.0
"""Elevation of the overview's viewing direction (negative: looking down)."""
FRAMING_MARGIN = 1.02
"""Overview distance over the least distance at which the volume fills the frame."""
ORBIT_PERIOD_S = 30.0
"""Seconds of video per revolution of the orbit camera."""
FOLLOW_DISTANCE_M = 6.0
"""Distance of the follow camera from its UAV (m)."""
FOLLOW_ELEVATION_DEG = -20.0
"""Elevation of the follow camera's viewing direction."""
STATUS_HEIGHT = 1.0 / 30.0
"""Text size of the status lines, in frame heights; smaller where a line would not fit."""
STATUS_MIN_PX = 6
"""Smallest text size of the status lines (pixels)."""
STATUS_RGB = (255, 255, 255)
"""Colour of the status text, drawn on a band of the frame darkened to half."""


@dataclass(frozen=True)
class CameraPath:
    """A free camera per frame (J frames); angles as MuJoCo's ``MjvCamera`` takes them."""

    lookat: np.ndarray
    """Point looked at, (J, 3), world ENU (m)."""
    distance: np.ndarray
    """Distance from the camera to ``lookat``, (J,) (m)."""
    azimuth: np.ndarray
    """Viewing direction about world z from +x, (J,) (deg)."""
    elevation: np.ndarray
    """Viewing direction above the horizontal, (J,) (deg; negative looks down)."""

    def apply(self, j: int, camera: mujoco.MjvCamera) -> None:
        """Sets ``camera`` to frame j's view."""
        camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        camera.lookat[:] = self.lookat[j]
        camera.distance = self.distance[j]
        camera.azimuth = self.azimuth[j]
        camera.elevation = self.elevation[j]


def _fit_distance(
    volume: np.ndarray, azimuth_deg: float, elevation_deg: float, fovy_deg: float, aspect: float
) -> float:
    """Least distance from the box's centre at which all its corners are in the view (m)."""
    az, el = np.radians(azimuth_deg), np.radians(elevation_deg)
    forward = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    up = np.array([-np.sin(el) * np.cos(az), -np.sin(el) * np.sin(az), np.cos(el)])
    right = np.cross(forward, up)
    corners = np.array(np.meshgrid(*volume.T, indexing="ij")).reshape(3, -1).T
    rel = corners - volume.mean(axis=0)
    tan_y = math.tan(math.radians(fovy_deg) / 2.0)
    need = np.maximum(np.abs(rel @ right) / (aspect * tan_y), np.abs(rel @ up) / tan_y)
    return float(np.max(need - rel @ forward))


def camera_path(play: Playback, request: VideoRequest, fovy_deg: float) -> CameraPath:
    """The request's camera over the playback's frames."""
    count = len(play.t)
    aspect = request.width / request.height
    pad = max(play.D / 2.0, math.sqrt(3.0) * GOAL_HALF_M)
    framed = play.volume + np.array([[-pad], [pad]])
    centre = np.tile(play.volume.mean(axis=0), (count, 1))
    if request.camera is Camera.FOLLOW:
        return CameraPath(
            play.positions[:, request.follow].copy(),
            np.full(count, FOLLOW_DISTANCE_M),
            np.full(count, OVERVIEW_AZIMUTH_DEG),
            np.full(count, FOLLOW_ELEVATION_DEG),
        )
    elevation = np.full(count, OVERVIEW_ELEVATION_DEG)
    if request.camera is Camera.OVERVIEW:
        d = _fit_distance(framed, OVERVIEW_AZIMUTH_DEG, OVERVIEW_ELEVATION_DEG, fovy_deg, aspect)
        return CameraPath(
            centre,
            np.full(count, FRAMING_MARGIN * d),
            np.full(count, OVERVIEW_AZIMUTH_DEG),
            elevation,
        )
    azimuth = OVERVIEW_AZIMUTH_DEG + 360.0 * np.arange(count) / request.fps / ORBIT_PERIOD_S
    d = max(
        _fit_distance(framed, a, OVERVIEW_ELEVATION_DEG, fovy_deg, aspect)
        for a in range(0, 360, 10)
    )
    return CameraPath(centre, np.full(count, FRAMING_MARGIN * d), azimuth % 360.0, elevation)


def agent_colors(n: int) -> np.ndarray:
    """RGBA of each agent, (n, 4): the scene palette, repeated beyond its length."""
    return np.array([PALETTE[i % len(PALETTE)] for i in range(n)])


class _Decorations:
    """Appends trails, halos, goals and close pairs to a scene after ``mjv_updateScene``."""

    def __init__(self, play: Playback, line_width_px: float) -> None:
        self.play = play
        self.colors = agent_colors(play.n).astype(np.float32)
        self.line_width = line_width_px
        self.pairs, self.distances = pairwise_distances(play.positions)
        self._identity = np.eye(3).ravel()
        self._zero = np.zeros(3)

    @property
    def budget(self) -> int:
        """Most geoms added to one frame."""
        n = self.play.n
        return sum(len(trail.t) for trail in self.play.trails) + 3 * n + len(self.pairs) + 1

    def _add(self, scene: mujoco.MjvScene, kind: int, rgba: np.ndarray) -> mujoco.MjvGeom:
        geom = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(geom, kind, self._zero, self._zero, self._identity, rgba)
        geom.category = mujoco.mjtCatBit.mjCAT_DECOR
        geom.objtype, geom.objid, geom.segid = mujoco.mjtObj.mjOBJ_UNKNOWN, -1, -1
        scene.ngeom += 1
        return geom

    def _line(self, scene: mujoco.MjvScene, a: np.ndarray, b: np.ndarray, rgba: np.ndarray) -> None:
        geom = self._add(scene, mujoco.mjtGeom.mjGEOM_LINE, rgba)
        mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_LINE, self.line_width, a, b)

    def _solid(
        self, scene: mujoco.MjvScene, kind: int, centre: np.ndarray, size: float, rgba: np.ndarray
    ) -> None:
        geom = self._add(scene, kind, rgba)
        geom.size[:] = size
        geom.pos[:] = centre

    def add(self, scene: mujoco.MjvScene, j: int) -> None:
        """Adds frame j's decorations."""
        play = self.play
        close = {p for p, d in zip(self.pairs, self.distances[j], strict=True) if d < play.D}
        red = np.array(CLOSE_RGBA, dtype=np.float32)
        box = self._add(scene, mujoco.mjtGeom.mjGEOM_LINEBOX, np.array(VOLUME_RGBA, np.float32))
        box.pos[:] = play.volume.mean(axis=0)
        box.size[:] = 0.5 * (play.volume[1] - play.volume[0])
        for i, trail in enumerate(play.trails):
            knots = int(np.searchsorted(trail.t, play.t[j], side="right"))
            path = np.concatenate([trail.positions[:knots], play.positions[j, i][None]])
            for a, b in zip(path[:-1], path[1:], strict=True):
                self._line(scene, a, b, self.colors[i])
            goal_rgba = self.colors[i].copy()
            goal_rgba[3] = GOAL_ALPHA
            self._solid(scene, mujoco.mjtGeom.mjGEOM_BOX, play.goals[i], GOAL_HALF_M, goal_rgba)
        for i in range(play.n):
            halo = red.copy() if any(i in p for p in close) else self.colors[i].copy()
            halo[3] = HALO_ALPHA
            self._solid(scene, mujoco.mjtGeom.mjGEOM_SPHERE, play.positions[j, i], play.D / 2, halo)
        for a, b in close:
            self._line(scene, play.positions[j, a], play.positions[j, b], red)


class _StatusText:
    """Draws the title and the time and minimum-separation line into the top of a frame."""

    def __init__(self, play: Playback, decorations: _Decorations, request: VideoRequest) -> None:
        self.play = play
        self.distances = decorations.distances
        # enough decimals that successive frame times print differently (step >= 2 units)
        self.decimals = max(1, math.ceil(math.log10(2.0 * request.fps / request.speed)))
        widest = (play.title, f"{self.text(len(play.t) - 1)}  < D")
        size = max(STATUS_MIN_PX, round(request.height * STATUS_HEIGHT))
        self.font = ImageFont.load_default(size=size)
        while size > STATUS_MIN_PX and max(map(self.font.getlength, widest)) > request.width - 4:
            size -= 1
            self.font = ImageFont.load_default(size=size)
        self.line = round(1.25 * size)
        self.margin = max(2, size // 3)
        self.band_width = round(max(map(self.font.getlength, widest))) + 2 * self.margin

    def text(self, j: int) -> str:
        play = self.play
        d = self.distances[j].min() if self.distances.shape[1] else math.inf
        closest = f"{d:.2f} m" if math.isfinite(d) else "-"
        flag = "  < D" if d < play.D else ""
        return f"t = {play.t[j]:.{self.decimals}f} s   d_min = {closest} (D = {play.D:g} m){flag}"

    def draw(self, frame: np.ndarray, j: int) -> None:
        """Writes into ``frame`` (H, W, 3) uint8 in place, on a band darkened to half."""
        rows = min(frame.shape[0], 2 * self.line + 2 * self.margin)
        band = frame[:rows, : self.band_width]
        np.right_shift(band, 1, out=band)
        strip = Image.fromarray(frame[:rows])
        pen = ImageDraw.Draw(strip)
        for k, text in enumerate((self.play.title, self.text(j))):
            pen.text((self.margin, self.margin + k * self.line), text, STATUS_RGB, self.font)
        frame[:rows] = np.asarray(strip)


def _scene_model(play: Playback, request: VideoRequest) -> mujoco.MjModel:
    spec = build_scene(MODEL_PATH, play.positions[0], np.zeros(play.n), agent_colors(play.n))
    spec.visual.global_.offwidth = request.width
    spec.visual.global_.offheight = request.height
    return spec.compile()


def frames(
    arrays: dict[str, np.ndarray], summary: dict[str, Any], request: VideoRequest
) -> Iterator[np.ndarray]:
    """The video's frames, each (height, width, 3) uint8 RGB, in order.

    Args:
        arrays: The run's arrays (``Recorder.arrays()`` or ``recorder.load_run``).
        summary: The run's summary (``Run.summary()``).
        request: Frame size, rate, speed and camera.

    Raises:
        RunFileError: the run lacks what a video needs.
        RenderSetupError: no off-screen GL context.
    """
    play = playback(arrays, summary, request)
    model = _scene_model(play, request)
    data = mujoco.MjData(model)
    roots = uav_root_bodies(model, play.n)
    i_pos = model.jnt_qposadr[model.body_jntadr[roots]][:, None] + np.arange(3)
    i_quat = i_pos[:, :1] + np.arange(3, 7)
    cameras = camera_path(play, request, float(model.vis.global_.fovy))
    decorations = _Decorations(play, line_width_px=max(2.0, request.height / 180.0))
    status = _StatusText(play, decorations, request)
    option, camera = mujoco.MjvOption(), mujoco.MjvCamera()
    with OffscreenRenderer(model, request.width, request.height) as renderer:
        scene = mujoco.MjvScene(model, maxgeom=model.ngeom + decorations.budget)
        # a shadow pass draws unlit lines twice (doubling their colour); software GL pays for it
        scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        for j in range(len(play.t)):
            data.qpos[i_pos] = play.positions[j]
            data.qpos[i_quat] = play.quats[j]
            mujoco.mj_kinematics(model, data)
            mujoco.mj_camlight(model, data)
            cameras.apply(j, camera)
            mujoco.mjv_updateScene(
                model, data, option, None, camera, mujoco.mjtCatBit.mjCAT_ALL, scene
            )
            decorations.add(scene, j)
            frame = renderer.render(scene)
            status.draw(frame, j)
            yield frame


def render_run(
    arrays: dict[str, np.ndarray],
    summary: dict[str, Any],
    request: VideoRequest,
    progress: bool = True,
) -> Path:
    """Renders and encodes the run's video; everything is checked before the first frame.

    Returns:
        The video's path.

    Raises:
        VideoRequestError: a bad request (unwritable folder, follow index out of range).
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
        for frame in frames(arrays, summary, request):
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


def add_video_arguments(parser: argparse.ArgumentParser, *, required: bool = False) -> None:
    """Adds ``--video OUT --size WxH --fps --speed --camera --follow`` to ``parser``."""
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
        default=0,
        metavar="UAV_INDEX",
        help="the UAV the follow camera follows, from 0 (default: 0)",
    )


def video_request_from_args(
    args: argparse.Namespace, n_uavs: int | None = None
) -> VideoRequest | None:
    """The checked request of :func:`add_video_arguments`' options, None without ``--video``.

    Call it before a simulation that is to be filmed: it also checks off-screen GL.

    Raises:
        VideoRequestError: a bad value, an unwritable folder, a follow index out of range.
        RenderSetupError: no off-screen GL context (the message names the packages).
    """
    if args.video is None:
        return None
    width, height = args.size
    request = VideoRequest(
        args.video, width, height, args.fps, args.speed, args.camera, args.follow
    )
    check_video_request(request, n_uavs)
    check_gl()
    return request


def cmd_render(args: argparse.Namespace) -> int:
    """``mjdmpc render RUN_FILE --video OUT ...``: exit status 0 when the video is written."""
    request = video_request_from_args(args)
    path = render_run_file(args.run_file, request, progress=not args.quiet)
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
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(func=cmd_render)
    return parser
