"""Markers added to the MuJoCo scene of each frame, and how large they are drawn.

Each UAV, in its agent's colour: its flown path up to the frame's time (unlit lines), its start
(a ring on the ground under its feet) and goal (a translucent cube with solid edges),
optionally a faint sphere of radius D/2 (two spheres overlap exactly when a pair is closer than
D) and a dotted path through the positions it last shared (its predictions). A pair closer than
D is joined by a red line and its spheres turn red and stronger. The box around starts, goals and
paths is a grey wireframe.

Sizes: in a wide shot a 0.5 m vehicle is a few pixels, so the vehicle model is drawn larger
(:attr:`MarkerSizes.vehicle_scale`, about its own origin) until it spans
:data:`VEHICLE_MIN_HEIGHT` of the frame at the camera's distance, and an opaque ball in its
colour marks its origin (:data:`BODY_MIN_HEIGHT` across), which reads at any distance where the
grey arms and rotors do not; rings, cubes and dots likewise keep a least size in pixels. The
overlay's legend says how much larger the vehicles are drawn.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from mjdmpc.metrics import closest_distance, pairs_around
from mjdmpc.render.replay import Playback
from mjdmpc.render.video import VideoRequest


def _closer_than(points: np.ndarray, distance: float) -> list[tuple[int, int]]:
    """The pairs (i, j), i < j, of the (n, 3) points closer than ``distance``, in order: from
    the neighbour grid, then the exact test."""
    i, j = pairs_around(points, distance)
    close = np.linalg.norm(points[j] - points[i], axis=-1) < distance
    return list(zip(i[close].tolist(), j[close].tolist(), strict=True))


SPHERE_ALPHA = 0.1
"""Opacity of the D/2 sphere around each UAV (faint: the vehicle shows through)."""
CLOSE_SPHERE_ALPHA = 0.3
"""Opacity of the D/2 spheres of a pair closer than D."""
GOAL_HALF_M = 0.4
"""Half the edge of a goal marker, a cube, and the radius of a start ring, at least (m)."""
GOAL_ALPHA = 0.3
"""Opacity of the goal cubes (a UAV inside a cube shows through)."""
RING_SEGMENTS = 12
"""Line segments of a start ring (lines: a translucent solid costs software GL ten times more)."""
PREDICTION_DOTS = 24
"""Most dots of one UAV's predicted path (more dots are spaced wider)."""
CLOSE_RGBA = (1.0, 0.0, 0.0, 1.0)
"""Colour of a pair closer than D."""
VOLUME_RGBA = (0.85, 0.85, 0.85, 1.0)
"""Colour of the edges of the scenario volume."""
VEHICLE_MIN_HEIGHT = 1.0 / 16.0
"""Least drawn span of a vehicle, in frame heights at the camera's distance."""
BODY_MIN_HEIGHT = 1.0 / 30.0
"""Diameter of the ball marking a vehicle drawn larger than life, in frame heights."""
BODY_MIN_PX = 5.0
"""Least diameter of that ball (pixels)."""
BODY_EMISSION = 0.4
"""Emission of the ball (0..1), so that its colour reads on the shaded side too."""
MARKER_MIN_HEIGHT = 1.0 / 40.0
"""Least drawn edge of a goal cube (diameter of a start ring), in frame heights."""
DOT_MIN_PX = 3.0
"""Least size of a prediction dot (pixels); at least a 120th of the frame height. A dot is a
line as long as it is wide (a sphere costs software GL fifty times more)."""
DOT_SPACING = 2.5
"""Spacing of prediction dots along the path, in dot diameters."""
OUTLINE_TOLERANCE_PX = 0.25
"""Most distance of a round shape's drawn outline (a polygon of slices) from its circle (pixels)."""
MIN_SLICES = 8
"""Fewest slices around a round shape."""


@dataclass(frozen=True)
class MarkerSizes:
    """How large the vehicles and markers are drawn in one video."""

    vehicle_scale: float
    """The vehicle model is drawn this many times its size (>= 1)."""
    body_radius_m: float
    """Radius of the ball marking each vehicle's origin (m); 0 at life size (no ball)."""
    goal_half_m: float
    """Half the edge of a goal cube, the radius of a start ring (m)."""
    dot_px: float
    """Size of a prediction dot (pixels)."""
    dot_m: float
    """Size of a prediction dot at the camera's distance (m)."""
    line_width_px: float
    """Width of trails and close-pair lines (pixels)."""

    @staticmethod
    def for_view(metres_per_px: float, vehicle_radius_m: float, height: int) -> MarkerSizes:
        """Sizes for a camera at which one pixel spans ``metres_per_px`` (m).

        Args:
            metres_per_px: Pixel size at the camera's distance from what it looks at (m).
            vehicle_radius_m: Radius of the vehicle model about its origin (m).
            height: Frame height (pixels).
        """
        frame_m = metres_per_px * height
        dot_px = max(DOT_MIN_PX, height / 120.0)
        scale = max(1.0, VEHICLE_MIN_HEIGHT * frame_m / (2.0 * vehicle_radius_m))
        body_px = max(BODY_MIN_PX, BODY_MIN_HEIGHT * height)
        return MarkerSizes(
            vehicle_scale=scale,
            body_radius_m=0.5 * body_px * metres_per_px if scale > 1.0 else 0.0,
            goal_half_m=max(GOAL_HALF_M, 0.5 * MARKER_MIN_HEIGHT * frame_m),
            dot_px=dot_px,
            dot_m=dot_px * metres_per_px,
            line_width_px=max(2.0, height / 180.0),
        )


def round_slices(radius_px: float, most: int) -> int:
    """Slices around a sphere, capsule or cylinder ``radius_px`` across in the frame, so that its
    outline lies within :data:`OUTLINE_TOLERANCE_PX` of its circle: the polygon of n slices is
    ``r (1 - cos(pi / n))`` inside it at most. Between :data:`MIN_SLICES` and ``most``.

    Args:
        radius_px: Radius of the largest round shape as drawn (pixels).
        most: Most slices (the model's own, ``visual/quality/numslices``).
    """
    if radius_px <= OUTLINE_TOLERANCE_PX:
        return min(most, MIN_SLICES)
    need = math.ceil(math.pi / math.acos(1.0 - OUTLINE_TOLERANCE_PX / radius_px))
    return max(min(most, MIN_SLICES), min(most, need))


def sphere_mesh(radius: float, slices: int) -> tuple[np.ndarray, np.ndarray]:
    """A UV sphere about the origin, faces wound outwards.

    Args:
        radius: Radius (m), > 0.
        slices: Segments around (>= 3); half as many (at least 2) from pole to pole.

    Returns:
        Vertices (V, 3) (m) and faces (F, 3) (vertex indices).
    """
    stacks = max(2, slices // 2)
    polar = np.pi * np.arange(1, stacks) / stacks
    around = 2.0 * np.pi * np.arange(slices) / slices
    rings = np.stack(
        [
            np.outer(np.sin(polar), np.cos(around)),
            np.outer(np.sin(polar), np.sin(around)),
            np.outer(np.cos(polar), np.ones(slices)),
        ],
        axis=-1,
    ).reshape(-1, 3)
    vertices = radius * np.concatenate([[[0.0, 0.0, 1.0]], rings, [[0.0, 0.0, -1.0]]])
    b = np.arange(slices)
    nxt = (b + 1) % slices
    south = len(vertices) - 1
    faces = [np.stack([np.zeros(slices, int), 1 + b, 1 + nxt], axis=1)]
    for r in range(stacks - 2):
        a0, a1 = 1 + r * slices + b, 1 + r * slices + nxt
        faces += [np.stack([a0, a0 + slices, a1 + slices], axis=1)]
        faces += [np.stack([a0, a1 + slices, a1], axis=1)]
    last = 1 + (stacks - 2) * slices
    faces.append(np.stack([np.full(slices, south), last + nxt, last + b], axis=1))
    return vertices, np.concatenate(faces)


def dotted(path: np.ndarray, spacing: float, most: int, size: float) -> np.ndarray:
    """Dots along a polyline every ``spacing`` of length (wider if that gives more than
    ``most``), starting one spacing from its first point: each the piece of the path ``size``
    long about its place.

    Args:
        path: (m, 3) vertices (m).
        spacing: Length between dots (m), > 0.
        most: Most dots.
        size: Length of a dot along the path (m).

    Returns:
        (k, 2, 3) the ends of each dot, k <= most.
    """
    if len(path) < 2:
        return np.zeros((0, 2, 3))
    length = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    spacing = max(spacing, length[-1] / most)
    s = np.arange(1, int(length[-1] / spacing) + 1) * spacing
    ends = np.stack([s - 0.5 * size, s + 0.5 * size], axis=-1)
    return np.stack([np.interp(ends, length, path[:, c]) for c in range(3)], axis=-1)


class SceneMarkers:
    """Appends a frame's markers to a scene after ``mjv_updateScene``.

    What does not change from frame to frame (the volume's box, goal cubes, start rings, the
    whole segments of the trails) is written into the scene once: ``mjv_updateScene`` rewrites
    only the model's geoms, so the markers' geoms after them stay in place between frames, and a
    frame writes what moves (balls, spheres, each trail's latest segment), the trail segments
    that appeared since the frame before, and the close-pair lines and predictions. Layout after
    the model's geoms: the fixed markers, then per UAV its ball, its sphere and its latest trail
    segment, then every whole trail segment in the order they appear (those of a frame are a
    prefix), then the close-pair lines and predictions, which overwrite segments of later frames
    (rewritten when their turn comes). Everything is written again when the scene or its number
    of model geoms changes.
    """

    def __init__(
        self,
        play: Playback,
        request: VideoRequest,
        colors: np.ndarray,
        sizes: MarkerSizes,
        feet_m: float = 0.0,
        sphere_meshes: dict[float, int] | None = None,
    ) -> None:
        """Prepares the markers of a video.

        Args:
            play: The run at the frame times.
            request: What is drawn (``spheres``, ``predictions``).
            colors: RGBA of each UAV, (n, 4), 0..1.
            sizes: How large markers are drawn.
            feet_m: Height of a vehicle's origin above its feet (m), where its start ring lies.
            sphere_meshes: The model's mesh of a sphere of each radius (m) that the balls and
                the D/2 spheres are drawn with (:func:`sphere_mesh`, tessellated for the view);
                a radius missing: MuJoCo's built-in sphere.
        """
        self.play = play
        self.request = request
        self.sizes = sizes
        self._meshes = dict(sphere_meshes or {})
        angle = 2.0 * np.pi * np.arange(RING_SEGMENTS + 1) / RING_SEGMENTS
        circle = np.stack([np.cos(angle), np.sin(angle), np.zeros_like(angle)], axis=1)
        ground = play.starts - [0.0, 0.0, feet_m]
        self._rings = ground[:, None] + sizes.goal_half_m * circle  # (n, segments + 1, 3)
        self.colors = np.asarray(colors, dtype=np.float32)
        self.closest = closest_distance(play.positions)
        """(J,) the smallest pairwise distance at each frame [m]."""
        self.close_pairs = [_closer_than(p, play.D) for p in play.positions]
        """Per frame, the pairs (i, j), i < j, closer than D, in order."""
        self._identity = np.eye(3).ravel()
        self._zero = np.zeros(3)
        self._translucent = self.colors.copy()
        self._translucent[:, 3] = GOAL_ALPHA
        self._halo = self.colors.copy()
        self._halo[:, 3] = SPHERE_ALPHA
        self._red = np.array(CLOSE_RGBA, dtype=np.float32)
        self._red_halo = self._red.copy()
        self._red_halo[3] = CLOSE_SPHERE_ALPHA
        self._opaque = self.colors.copy()
        self._opaque[:, 3] = 1.0
        # whole trail segments, knot k to k + 1 of each UAV, in the order their ends appear
        trails = play.trails
        appear = np.concatenate([np.zeros(0), *(trail.t[1:] for trail in trails)])
        owner = np.concatenate([np.full(len(tr.t) - 1, i) for i, tr in enumerate(trails)] or [[]])
        segments = [np.stack([tr.positions[:-1], tr.positions[1:]], axis=1) for tr in trails]
        order = np.argsort(appear, kind="stable")
        self._segment_t = appear[order]
        self._segment_uav = owner[order].astype(int)
        self._segments = np.concatenate([np.zeros((0, 2, 3)), *segments])[order]
        self._fixed = 1 + (2 + RING_SEGMENTS) * play.n
        self._per_uav = 1 + (sizes.body_radius_m > 0.0) + request.spheres
        self._scene: mujoco.MjvScene | None = None
        self._base = -1
        self._valid = 0

    @property
    def budget(self) -> int:
        """Most geoms added to one frame."""
        n = self.play.n
        dots = n * PREDICTION_DOTS if self.play.predictions is not None else 0
        close = max((len(c) for c in self.close_pairs), default=0)
        return self._fixed + self._per_uav * n + len(self._segments) + close + dots

    def _add(self, scene: mujoco.MjvScene, kind: int, rgba: np.ndarray) -> mujoco.MjvGeom:
        if scene.ngeom >= scene.maxgeom:
            raise RuntimeError(f"scene full: {scene.maxgeom} geoms (budget {self.budget})")
        geom = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(geom, kind, self._zero, self._zero, self._identity, rgba)
        geom.category = mujoco.mjtCatBit.mjCAT_DECOR
        geom.objtype, geom.objid, geom.segid = mujoco.mjtObj.mjOBJ_UNKNOWN, -1, -1
        scene.ngeom += 1
        return geom

    def _line(
        self,
        scene: mujoco.MjvScene,
        a: np.ndarray,
        b: np.ndarray,
        rgba: np.ndarray,
        width_px: float | None = None,
    ) -> None:
        geom = self._add(scene, mujoco.mjtGeom.mjGEOM_LINE, rgba)
        width = self.sizes.line_width_px if width_px is None else width_px
        mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_LINE, width, a, b)

    def _solid(
        self,
        scene: mujoco.MjvScene,
        kind: int,
        centre: np.ndarray,
        size: float | tuple[float, float, float],
        rgba: np.ndarray,
    ) -> mujoco.MjvGeom:
        geom = self._add(scene, kind, rgba)
        geom.size[:] = size
        geom.pos[:] = centre
        return geom

    def _sphere(self, scene: mujoco.MjvScene, radius: float, rgba: np.ndarray) -> mujoco.MjvGeom:
        """A sphere at the origin: the model's mesh of that radius where it has one."""
        mesh = self._meshes.get(radius)
        if mesh is None:
            return self._solid(scene, mujoco.mjtGeom.mjGEOM_SPHERE, self._zero, radius, rgba)
        geom = self._solid(scene, mujoco.mjtGeom.mjGEOM_MESH, self._zero, radius, rgba)
        geom.dataid = 2 * mesh  # the mesh itself; 2 * id + 1 is its convex hull
        geom.modelrbound = radius
        return geom

    def _write_fixed(self, scene: mujoco.MjvScene) -> None:
        """The markers that no frame changes, and the per-UAV geoms that frames move."""
        play, sizes = self.play, self.sizes
        box = self._add(scene, mujoco.mjtGeom.mjGEOM_LINEBOX, np.array(VOLUME_RGBA, np.float32))
        box.pos[:] = play.volume.mean(axis=0)
        box.size[:] = 0.5 * (play.volume[1] - play.volume[0])
        half = sizes.goal_half_m
        for i in range(play.n):
            self._solid(scene, mujoco.mjtGeom.mjGEOM_BOX, play.goals[i], half, self._translucent[i])
            self._solid(scene, mujoco.mjtGeom.mjGEOM_LINEBOX, play.goals[i], half, self._opaque[i])
            ring = self._rings[i]
            for a, b in zip(ring[:-1], ring[1:], strict=True):
                self._line(scene, a, b, self.colors[i])
        for i in range(play.n):
            if sizes.body_radius_m > 0.0:
                ball = self._sphere(scene, sizes.body_radius_m, self._opaque[i])
                ball.emission = BODY_EMISSION
            if self.request.spheres:
                self._sphere(scene, play.D / 2, self._halo[i])
            self._add(scene, mujoco.mjtGeom.mjGEOM_LINE, self.colors[i])  # latest segment

    def add(self, scene: mujoco.MjvScene, j: int) -> None:
        """Adds frame j's markers (call right after ``mjv_updateScene``)."""
        play, sizes = self.play, self.sizes
        base = scene.ngeom
        if scene is not self._scene or base != self._base:
            self._write_fixed(scene)
            self._scene, self._base, self._valid = scene, base, 0
        geoms = scene.geoms
        close = self.close_pairs[j]
        near = {i for p in close for i in p}
        g = base + self._fixed
        line = mujoco.mjtGeom.mjGEOM_LINE
        width = sizes.line_width_px
        t = play.t[j]
        for i, trail in enumerate(play.trails):
            centre = play.positions[j, i]
            if sizes.body_radius_m > 0.0:
                geoms[g].pos[:] = centre
                g += 1
            if self.request.spheres:
                geoms[g].pos[:] = centre
                geoms[g].rgba[:] = self._red_halo if i in near else self._halo[i]
                g += 1
            knots = int(np.searchsorted(trail.t, t, side="right"))
            mujoco.mjv_connector(geoms[g], line, width, trail.positions[knots - 1], centre)
            g += 1
        shown = int(np.searchsorted(self._segment_t, t, side="right"))
        scene.ngeom = g + self._valid
        for k in range(self._valid, shown):
            self._line(scene, *self._segments[k], self.colors[self._segment_uav[k]])
        scene.ngeom = g + shown
        if play.predictions is not None:
            self._add_predictions(scene, j)
        for a, b in close:
            self._line(scene, play.positions[j, a], play.positions[j, b], self._red)
        self._valid = shown if scene.ngeom > g + shown else max(self._valid, shown)

    def _add_predictions(self, scene: mujoco.MjvScene, j: int) -> None:
        play, size = self.play, self.sizes.dot_m
        predicted, ahead = play.predictions.ahead(play.t[j])
        for i in range(play.n):
            path = np.concatenate([play.positions[j, i][None], predicted[i, ahead]])
            for a, b in dotted(path, size * DOT_SPACING, PREDICTION_DOTS, size):
                self._line(scene, a, b, self.colors[i], self.sizes.dot_px)
