"""Where a video looks from: the camera of each frame, and where world points land in the frame.

The overview frames the box around starts, goals and flown paths from matplotlib's default 3-D
viewing direction; the orbit circles the box's centre at the distance that frames it from every
side; the follow camera keeps a fixed distance from its UAV. :func:`project` maps world points to
pixels with the camera MuJoCo's renderer draws with, so an overlay lands where the scene is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from mjdmpc.render.replay import Playback
from mjdmpc.render.video import Camera, VideoRequest

OVERVIEW_AZIMUTH_DEG = 120.0
"""Viewing direction of the overview, about world z from +x: matplotlib's default 3-D view."""
OVERVIEW_ELEVATION_DEG = -28.0
"""Elevation of the overview's viewing direction (negative: looking down)."""
FRAMING_MARGIN = 1.02
"""Overview distance over the least distance at which the volume fills the frame."""
ORBIT_PERIOD_S = 30.0
"""Seconds of video per revolution of the orbit camera."""
FOLLOW_DISTANCE_M = 4.0
"""Distance of the follow camera from its UAV (m)."""
FOLLOW_ELEVATION_DEG = -20.0
"""Elevation of the follow camera's viewing direction."""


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


def camera_path(play: Playback, request: VideoRequest, fovy_deg: float, pad: float) -> CameraPath:
    """The request's camera over the playback's frames.

    Args:
        play: The run at the frame times.
        request: Frame size, rate and camera (``follow``: the UAV's number, 1..n).
        fovy_deg: The model's vertical field of view (deg).
        pad: Margin added around the volume so markers at its edge stay in the frame (m).
    """
    count = len(play.t)
    aspect = request.width / request.height
    framed = play.volume + np.array([[-pad], [pad]])
    centre = np.tile(play.volume.mean(axis=0), (count, 1))
    if request.camera is Camera.FOLLOW:
        return CameraPath(
            play.positions[:, request.follow - 1].copy(),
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


HORIZON_MARGIN_DEG = 1.0
"""The top of the frame must look this far below the horizon for the sky to be left out."""


def sees_sky(path: CameraPath, fovy_deg: float, ground_z: float | None, far_m: float) -> bool:
    """Whether any frame shows sky: above the horizon, or past the ground's far end.

    The top edge of the frame looks ``fovy / 2`` above the viewing direction (its middle
    highest); when that stays :data:`HORIZON_MARGIN_DEG` below the horizon in every frame and
    the ground it meets lies within the far clipping distance, the ground fills the frame's
    background and the skybox drawn behind it would be hidden (software GL still pays for it).

    Args:
        path: The camera of each frame.
        fovy_deg: Vertical field of view (deg).
        ground_z: Height of the ground plane (m); None: there is none.
        far_m: Far clipping distance (m): the ground is drawn to there.
    """
    if ground_z is None:
        return True
    top = np.radians(path.elevation + fovy_deg / 2.0)
    if np.any(top >= -np.radians(HORIZON_MARGIN_DEG)):
        return True
    el = np.radians(path.elevation)
    height = path.lookat[:, 2] - path.distance * np.sin(el) - ground_z  # camera above ground
    return bool(np.any(height <= 0.0) or np.any(height / np.sin(-top) >= far_m))


def metres_per_pixel(distance: float, fovy_deg: float, height: int) -> float:
    """Size of one pixel at ``distance`` from the camera (m), for a frame ``height`` px high."""
    return 2.0 * distance * math.tan(math.radians(fovy_deg) / 2.0) / height


def project(
    scene: mujoco.MjvScene, points: np.ndarray, width: int, height: int
) -> tuple[np.ndarray, np.ndarray]:
    """Where world points appear in a frame drawn from ``scene``.

    The camera is ``mjr_render``'s in mono: the average of the scene's two eyes (they sit an
    inter-pupillary distance apart, half a pixel at 20 m in a 320-pixel frame); the frustum its
    near plane, bottom and top, and a half width matching the frame's aspect ratio about
    ``frustum_center``.

    Args:
        scene: The scene after ``mjv_updateScene``.
        points: (m, 3), world ENU (m).
        width: Frame width (pixels).
        height: Frame height (pixels).

    Returns:
        Pixel coordinates (m, 2) [column, row] from the top-left corner, and the depth in front
        of the camera (m,) (m; not positive: behind it).
    """
    camera = mujoco.mjv_averageCamera(scene.camera[0], scene.camera[1])
    forward, up = np.asarray(camera.forward), np.asarray(camera.up)
    right = np.cross(forward, up)
    rel = np.asarray(points, dtype=float) - np.asarray(camera.pos)
    depth = rel @ forward
    safe = np.where(depth > 1e-9, depth, 1e-9)
    x = camera.frustum_near * (rel @ right) / safe
    y = camera.frustum_near * (rel @ up) / safe
    bottom, top = camera.frustum_bottom, camera.frustum_top
    half = 0.5 * width / height * (top - bottom)
    left = camera.frustum_center - half
    column = (x - left) / (2.0 * half) * width
    row = (top - y) / (top - bottom) * height
    return np.stack([column, row], axis=-1), depth
