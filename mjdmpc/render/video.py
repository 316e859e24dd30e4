"""A video of a run: what is asked (checked before any work), what it shows when, its file.

Frame times: the video shows the run at ``t_j = t_0 + j * speed / fps`` (simulated s),
j = 0 .. J-1, with ``J = floor(T * fps / speed) + 1`` for a run of duration T (a tolerance of
1e-9 frames absorbs rounding): the first frame is the start, the last the latest frame time not
after the end, so the video lasts ``J / fps`` s, about ``T / speed``. Speed 1 plays in real time,
speed 2 twice as fast.

Poses at the frame times: positions are interpolated linearly between the plant's fine samples;
attitudes by normalised linear interpolation (nlerp) of quaternions between the recorded ones:
the MuJoCo plant's true quaternions at each fine sample (``info_fine_quat``), or for the
kinematic plant the Z-Y-X Euler angles of ``states`` at each control sample.

Predictions at the frame times: a frame between control samples k and k + 1 shows the positions
the agents shared at step k (``predictions[k]``, (n, H, 3), the h-th at ``t_k + (h + 1) T_c``)
that still lie ahead of the frame's time.

UAVs are numbered 1..n here as in the plots (``VideoRequest.follow``, the labels in the frames);
arrays index them from 0.
"""

from __future__ import annotations

import enum
import json
import math
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import imageio_ffmpeg
import numpy as np
from PIL import Image

from controllers.kinematics import PHI, PSI
from mjdmpc import recorder

SUFFIXES = (".mp4", ".gif")
"""Video formats, by file extension: H.264 MP4 (libx264, yuv420p) or animated GIF."""

MAX_SIZE = 4096
"""Largest frame width or height (pixels)."""

TRAIL_KNOTS = 2000
"""Most trail knots, all UAVs together (each knot is one line geom in every later frame)."""

TRAIL_KNOT_PX = 3.0
"""Least spacing of trail knots, in frame heights' worth of the volume's diagonal (pixels)."""

GIF_MAX_FPS = 50.0
"""GIF frame delays are whole centiseconds, and players stretch delays under 2 cs."""

MP4_CRF = 20
"""H.264 constant rate factor (0 lossless .. 51 worst)."""

MP4_PRESET = "veryfast"
"""libx264 speed preset: the flat-shaded frames compress well without the slower searches."""

SUMMARY_KEY = "summary_json"
"""The member of a saved run's ``.npz`` that holds its summary (``recorder.save``)."""

_PROBE_NAME = ".mjdmpc-video-write-test"


class VideoRequestError(ValueError):
    """A video request that cannot be met; the message names the field and its value."""


class Camera(enum.Enum):
    """Where the video looks from."""

    OVERVIEW = "overview"
    """Fixed, framing the scenario volume (starts, goals, flown paths)."""
    FOLLOW = "follow"
    """Following one UAV (``VideoRequest.follow``)."""
    ORBIT = "orbit"
    """Circling the volume's centre, one revolution per 30 s of video."""


@dataclass(frozen=True)
class VideoRequest:
    """One video of a run.

    A ``str`` path or camera is converted on construction; values are checked there, the output
    folder and the follow index (which needs the number of UAVs) by :func:`check_video_request`.
    """

    path: Path
    """Output file; its extension (.mp4 or .gif) picks the format."""
    width: int = 640
    """Frame width (pixels); even for .mp4 (yuv420p)."""
    height: int = 480
    """Frame height (pixels); even for .mp4 (yuv420p)."""
    fps: float = 30.0
    """Frames per second of video (1/s); at most 50 for .gif."""
    speed: float = 1.0
    """Simulated seconds per second of video (1: real time)."""
    camera: Camera = Camera.OVERVIEW
    """Where the video looks from."""
    follow: int = 1
    """The UAV the ``follow`` camera follows: its number, 1..n, as the plots and frames label it."""
    spheres: bool = True
    """Draw each UAV's D/2 sphere (faint; red when a pair is closer than D)."""
    predictions: bool = False
    """Draw each agent's shared predicted positions as a dotted path ahead of it."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "path", Path(self.path))
        if not isinstance(self.camera, Camera):
            try:
                object.__setattr__(self, "camera", Camera(self.camera))
            except ValueError:
                raise VideoRequestError(
                    f"camera: unknown camera {self.camera!r} "
                    f"(expected one of {[c.value for c in Camera]})"
                ) from None
        suffix = self.path.suffix.lower()
        if suffix not in SUFFIXES:
            raise VideoRequestError(
                f"path: {str(self.path)!r} has the unknown extension {self.path.suffix!r} "
                f"(expected one of {list(SUFFIXES)})"
            )
        for name in ("width", "height"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer):
                raise VideoRequestError(f"{name}: expected a whole number of pixels, got {value!r}")
            if not 0 < value <= MAX_SIZE:
                raise VideoRequestError(f"{name}: expected 1 to {MAX_SIZE} pixels, got {value}")
            if suffix == ".mp4" and value % 2:
                raise VideoRequestError(
                    f"{name}: H.264 (.mp4, yuv420p) needs an even number of pixels, got {value}"
                )
        for name in ("fps", "speed"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise VideoRequestError(f"{name}: expected a number, got {value!r}")
            if not (math.isfinite(value) and value > 0.0):
                raise VideoRequestError(f"{name}: expected a positive finite number, got {value}")
        if suffix == ".gif" and self.fps > GIF_MAX_FPS:
            raise VideoRequestError(
                f"fps: a .gif plays at most {GIF_MAX_FPS:g} frames per second, got {self.fps}"
            )
        if isinstance(self.follow, bool) or not isinstance(self.follow, int | np.integer):
            raise VideoRequestError(f"follow: expected a UAV number (1..n), got {self.follow!r}")
        if self.follow < 1:
            raise VideoRequestError(f"follow: expected a UAV number from 1, got {self.follow}")
        for name in ("spheres", "predictions"):
            value = getattr(self, name)
            if not isinstance(value, bool):
                raise VideoRequestError(f"{name}: expected True or False, got {value!r}")

    @property
    def suffix(self) -> str:
        """The format's extension, lower case (``.mp4`` or ``.gif``)."""
        return self.path.suffix.lower()


def check_video_request(request: VideoRequest, n_uavs: int | None = None) -> None:
    """Checks what construction cannot: the output folder is writable, the followed UAV exists.

    Creates the output folder if needed and writes and removes a probe file in it.

    Args:
        request: The video.
        n_uavs: Number of UAVs of the run, if known.

    Raises:
        VideoRequestError: naming the field and the value.
    """
    if n_uavs is not None and request.follow > n_uavs:
        raise VideoRequestError(
            f"follow: there is no UAV {request.follow} in a run of {n_uavs} UAVs "
            f"(expected 1 to {n_uavs})"
        )
    path = request.path
    if path.is_dir():
        raise VideoRequestError(f"path: {str(path)!r} is a folder, expected a file name")
    folder = path.parent
    probe = folder / _PROBE_NAME
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise VideoRequestError(
            f"path: cannot write into the folder {str(folder)!r} of {str(path)!r}: {e.strerror}"
        ) from e


def frame_times(duration: float, fps: float, speed: float) -> np.ndarray:
    """Simulated times of the frames, (J,) (s), by the rule in the module docstring.

    Args:
        duration: The run's duration T (s), >= 0.
        fps: Frames per second of video (1/s).
        speed: Simulated seconds per second of video.
    """
    step = speed / fps
    count = math.floor(duration / step + 1e-9) + 1
    return np.arange(count) * step


class RunFileError(ValueError):
    """A saved run that is missing or malformed; the message names the file."""


def euler_zyx_to_quat(euler: np.ndarray) -> np.ndarray:
    """Unit quaternions of Z-Y-X Euler angles, R = Rz(psi) Ry(theta) Rx(phi).

    Args:
        euler: (..., 3) [phi, theta, psi] (rad).

    Returns:
        (..., 4) [w, x, y, z] (MuJoCo's order), body FLU to world ENU.
    """
    phi, theta, psi = np.moveaxis(0.5 * np.asarray(euler, dtype=float), -1, 0)
    cf, sf = np.cos(phi), np.sin(phi)
    ct, st = np.cos(theta), np.sin(theta)
    cp, sp = np.cos(psi), np.sin(psi)
    return np.stack(
        [
            cp * ct * cf + sp * st * sf,
            cp * ct * sf - sp * st * cf,
            cp * st * cf + sp * ct * sf,
            sp * ct * cf - cp * st * sf,
        ],
        axis=-1,
    )


def _bracket(times: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Indices i0, i1 of the samples around each t and the weight of i1, clamped to the ends."""
    if len(times) == 1:
        zero = np.zeros(len(t), dtype=int)
        return zero, zero, np.zeros(len(t))
    i0 = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
    span = times[i0 + 1] - times[i0]
    w = np.clip((t - times[i0]) / np.where(span > 0.0, span, 1.0), 0.0, 1.0)
    return i0, i0 + 1, w


def interpolate_positions(times: np.ndarray, positions: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Linear interpolation of (M, n, 3) samples at times (M,) to (len(t), n, 3)."""
    i0, i1, w = _bracket(times, t)
    w = w[:, None, None]
    return (1.0 - w) * positions[i0] + w * positions[i1]


def interpolate_quats(times: np.ndarray, quats: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Nlerp of (M, n, 4) unit quaternions at times (M,) to (len(t), n, 4), shortest way."""
    i0, i1, w = _bracket(times, t)
    q0, q1 = quats[i0], quats[i1]
    q1 = np.where((q0 * q1).sum(axis=-1, keepdims=True) < 0.0, -q1, q1)
    w = w[:, None, None]
    q = (1.0 - w) * q0 + w * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def attitude_track(arrays: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The recorded attitudes: sample times (Q,) (s) and quaternions (Q, n, 4) [w, x, y, z].

    A MuJoCo run's fine quaternions (the first fine sample takes the initial state's Euler
    angles), or a kinematic run's Euler angles at the control samples.
    """
    start = euler_zyx_to_quat(arrays["states"][:, :, PHI : PSI + 1])
    if "info_fine_quat" not in arrays:
        return arrays["t"], start
    q = arrays["info_fine_quat"]
    fine = q.reshape(-1, *q.shape[2:])
    return arrays["fine_t"], np.concatenate(
        [start[:1], fine / np.linalg.norm(fine, axis=-1)[..., None]]
    )


def check_run(arrays: dict[str, np.ndarray], summary: dict[str, Any], where: str) -> int:
    """Checks that a run has what a video needs; returns its number of UAVs.

    Raises:
        RunFileError: naming ``where`` (the file) and what is missing or inconsistent.
    """

    def fail(msg: str) -> RunFileError:
        return RunFileError(f"{where}: {msg}")

    for key in ("t", "states", "fine_t", "fine_positions", "goals"):
        if key not in arrays:
            raise fail(f"no array {key!r}")
    for key in ("D_m", "scenario", "controller", "preset", "plant"):
        if key not in summary:
            raise fail(f"the summary has no {key!r}")
    goals = arrays["goals"]
    if goals.ndim != 2 or goals.shape[1] != 3 or len(goals) < 1:
        raise fail(f"array 'goals' has shape {goals.shape}, expected (n, 3) with n >= 1")
    n = len(goals)
    expected = {
        "states": (len(arrays["t"]), n, 6),
        "fine_positions": (len(arrays["fine_t"]), n, 3),
    }
    if "info_fine_quat" in arrays:
        expected["info_fine_quat"] = (len(arrays["t"]) - 1, -1, n, 4)
    for key, shape in expected.items():
        got = arrays[key].shape
        if len(got) != len(shape) or any(s not in (-1, g) for s, g in zip(shape, got, strict=True)):
            raise fail(f"array {key!r} has shape {got}, expected {shape} (-1: any)")
    if len(arrays["fine_t"]) < 1 or len(arrays["t"]) < 1:
        raise fail("the run has no samples")
    if "info_fine_quat" in arrays:
        q = arrays["info_fine_quat"]
        if 1 + q.shape[0] * q.shape[1] != len(arrays["fine_t"]):
            raise fail(f"info_fine_quat {q.shape} does not match fine_t {arrays['fine_t'].shape}")
    if np.any(np.diff(arrays["fine_t"]) < 0.0) or np.any(np.diff(arrays["t"]) < 0.0):
        raise fail("sample times decrease")
    D = summary["D_m"]
    if isinstance(D, bool) or not isinstance(D, int | float) or not D > 0.0:
        raise fail(f"the summary's D_m must be a positive number, got {D!r}")
    return n


def load_run_file(path: str | Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """A saved run (``recorder.save``'s ``.npz``), checked by :func:`check_run`.

    Raises:
        RunFileError: the file is missing, or ``<path> is not a saved mjdmpc run: <why>`` (not a
            zip archive, truncated or damaged, no run summary, arrays of Python objects, or not a
            complete run).
    """
    path = Path(path)
    if not path.is_file():
        raise RunFileError(f"{path}: no such run file")
    where = f"{path} is not a saved mjdmpc run"
    if not zipfile.is_zipfile(path):
        raise RunFileError(f"{where}: not a .npz archive (or a truncated one)")
    try:
        with zipfile.ZipFile(path) as archive:
            members = archive.namelist()
    except (OSError, zipfile.BadZipFile) as e:
        raise RunFileError(f"{where}: the archive is damaged ({e})") from e
    if f"{SUMMARY_KEY}.npy" not in members:
        raise RunFileError(f"{where}: it has no run summary ({SUMMARY_KEY!r})")
    try:
        arrays, summary = recorder.load_run(path)
    except json.JSONDecodeError as e:
        raise RunFileError(f"{where}: its summary is not JSON ({e})") from e
    except ValueError as e:
        # numpy refuses object arrays with advice to unpickle them, which a run never needs
        why = "it holds Python objects" if "pickle" in str(e) else f"an array is unreadable ({e})"
        raise RunFileError(f"{where}: {why}") from e
    except (OSError, EOFError, zipfile.BadZipFile, zlib.error) as e:
        raise RunFileError(f"{where}: the archive is damaged ({e})") from e
    if not isinstance(summary, dict):
        raise RunFileError(
            f"{where}: its summary is a JSON {type(summary).__name__}, expected an object"
        )
    check_run(arrays, summary, where)
    return arrays, summary


@dataclass(frozen=True)
class Trail:
    """A UAV's flown path decimated to knots about ``spacing`` apart along the path."""

    t: np.ndarray
    """Time of each knot, (K,) (s)."""
    positions: np.ndarray
    """Position at each knot, (K, 3), world ENU (m)."""


def decimate_path(t: np.ndarray, positions: np.ndarray, spacing: float) -> Trail:
    """The samples where the path length crosses a multiple of ``spacing``, and the first.

    Args:
        t: Sample times, (M,) (s).
        positions: One UAV's positions, (M, 3), world ENU (m).
        spacing: Path length between knots (m), > 0.

    Returns:
        At most ``floor(L / spacing) + 1`` knots for a path of length L.
    """
    steps = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    length = np.concatenate([[0.0], np.cumsum(steps)])
    keep = np.concatenate([[0], np.flatnonzero(np.diff(np.floor(length / spacing)) > 0) + 1])
    return Trail(t[keep], positions[keep])


@dataclass(frozen=True)
class Predictions:
    """The positions the agents shared at each control step (K steps, n UAVs, H ahead)."""

    t: np.ndarray
    """Time of each control step, (K,) (s)."""
    T_c: float
    """Control period (s): prediction h of step k is for ``t[k] + (h + 1) T_c``."""
    positions: np.ndarray
    """Predicted positions, (K, n, H, 3), world ENU (m)."""

    def ahead(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """At time ``t``: the latest step's predictions, (n, H, 3), and which lie ahead, (H,)."""
        k = int(np.clip(np.searchsorted(self.t, t, side="right") - 1, 0, len(self.t) - 1))
        times = self.t[k] + self.T_c * np.arange(1, self.positions.shape[2] + 1)
        return self.positions[k], times > t + 1e-9


def predictions_of(arrays: dict[str, np.ndarray], where: str) -> Predictions | None:
    """The run's shared predictions (``predictions``, (K, n, H, 3), and the times ``t``); None
    for a run without control steps.

    Raises:
        RunFileError: the run has no predictions, or they do not match its steps and UAVs.
    """
    if "predictions" not in arrays:
        raise RunFileError(f"{where}: no array 'predictions' (the agents' shared predictions)")
    p, t = arrays["predictions"], arrays["t"]
    n = len(arrays["goals"])
    if p.ndim != 4 or p.shape[1:2] != (n,) or p.shape[3] != 3 or len(p) != len(t) - 1:
        raise RunFileError(
            f"{where}: array 'predictions' has shape {p.shape}, expected ({len(t) - 1}, {n}, H, 3)"
        )
    if len(p) == 0 or p.shape[2] == 0:
        return None
    T_c = float(t[1] - t[0])
    return Predictions(t[:-1], T_c, np.asarray(p, dtype=float))


@dataclass(frozen=True)
class Playback:
    """A run sampled at a video's frame times (J frames, n UAVs)."""

    t: np.ndarray
    """Simulated time of each frame, (J,) (s)."""
    positions: np.ndarray
    """UAV positions, (J, n, 3), world ENU (m)."""
    quats: np.ndarray
    """UAV attitudes, (J, n, 4) unit [w, x, y, z], body FLU to world ENU."""
    trails: tuple[Trail, ...]
    """Each UAV's whole flown path, decimated; a frame draws the knots up to its time."""
    starts: np.ndarray
    """Start positions, (n, 3), world ENU (m)."""
    goals: np.ndarray
    """Goals, (n, 3), world ENU (m)."""
    predictions: Predictions | None
    """The agents' shared predictions where the request draws them, else None."""
    volume: np.ndarray
    """Corners [min, max] of the box around starts, goals and flown paths, (2, 3) (m)."""
    D: float
    """Minimum distance D (m)."""
    title: str
    """What was run: scenario, controller, preset, plant."""

    @property
    def n(self) -> int:
        return self.positions.shape[1]


def playback(
    arrays: dict[str, np.ndarray],
    summary: dict[str, Any],
    request: VideoRequest,
    trail_knots: int = TRAIL_KNOTS,
) -> Playback:
    """Samples the run at the request's frame times.

    Trails are decimated to knots at least :data:`TRAIL_KNOT_PX` frame heights' worth of the
    volume's diagonal apart (shorter segments break up when rasterised), and further where
    needed so that all trails together have at most ``trail_knots`` knots.

    Raises:
        RunFileError: the run lacks what a video needs (predictions too, if requested).
    """
    n = check_run(arrays, summary, "the run")
    predicted = predictions_of(arrays, "the run") if request.predictions else None
    fine_t, fine_p = arrays["fine_t"], arrays["fine_positions"]
    t = frame_times(float(fine_t[-1] - fine_t[0]), request.fps, request.speed) + fine_t[0]
    q_t, q = attitude_track(arrays)
    points = np.concatenate([fine_p.reshape(-1, 3), arrays["goals"]])
    volume = np.stack([points.min(axis=0), points.max(axis=0)])
    length = np.linalg.norm(np.diff(fine_p, axis=0), axis=2).sum()
    spacing = max(
        TRAIL_KNOT_PX * float(np.linalg.norm(volume[1] - volume[0])) / request.height,
        float(length) / max(1, trail_knots - n),
        1e-6,
    )
    title = (
        f"{summary['scenario']}, {summary['controller']} MPC "
        f"({summary['preset']}, {summary['plant']})"
    )
    return Playback(
        t,
        interpolate_positions(fine_t, fine_p, t),
        interpolate_quats(q_t, q, t),
        tuple(decimate_path(fine_t, fine_p[:, i], spacing) for i in range(n)),
        np.asarray(fine_p[0], dtype=float),
        np.asarray(arrays["goals"], dtype=float),
        predicted,
        volume,
        float(summary["D_m"]),
        title,
    )


class VideoWriter:
    """Writes RGB frames to the request's file, as H.264 MP4 or animated GIF.

    MP4 frames stream to ffmpeg (imageio-ffmpeg's binary). GIF frames are quantised to 256
    colours each (median cut: about 20 ms a 640x480 frame; faster quantisers made files four
    times larger) and written when the writer closes (Pillow writes a GIF at once), holding
    width x height bytes per frame. On an exception inside the ``with`` block the partial file is
    removed.
    """

    def __init__(self, request: VideoRequest) -> None:
        self.request = request
        self.frames = 0
        self._gif: list[Image.Image] = []
        self._mp4 = None
        if request.suffix == ".mp4":
            self._mp4 = imageio_ffmpeg.write_frames(
                str(request.path),
                (request.width, request.height),
                fps=request.fps,
                codec="libx264",
                pix_fmt_out="yuv420p",
                quality=None,
                macro_block_size=2,
                ffmpeg_log_level="error",
                output_params=["-crf", str(MP4_CRF), "-preset", MP4_PRESET],
            )
            self._mp4.send(None)

    def write(self, frame: np.ndarray) -> None:
        """Appends one frame, (height, width, 3) uint8 RGB."""
        shape = (self.request.height, self.request.width, 3)
        if frame.shape != shape or frame.dtype != np.uint8:
            raise ValueError(f"frame: expected {shape} uint8, got {frame.shape} {frame.dtype}")
        if self._mp4 is not None:
            self._mp4.send(np.ascontiguousarray(frame))
        else:
            self._gif.append(Image.fromarray(frame).quantize(256, dither=Image.Dither.NONE))
        self.frames += 1

    def close(self) -> None:
        """Finishes the file (a GIF is written now)."""
        if self._mp4 is not None:
            self._mp4.close()
            self._mp4 = None
        elif self._gif:
            first, *rest = self._gif
            first.save(
                self.request.path,
                save_all=True,
                append_images=rest,
                duration=_gif_delays_ms(len(self._gif), self.request.fps),
                loop=0,
            )
            self._gif = []

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.close()
            return
        self._gif = []
        self.close()
        self.request.path.unlink(missing_ok=True)


def _gif_delays_ms(count: int, fps: float) -> list[int]:
    """Per-frame delays in whole centiseconds (as ms) whose running sum tracks j / fps."""
    ends = np.round(100.0 * np.arange(count + 1) / fps).astype(int)
    return (10 * np.diff(ends)).tolist()
