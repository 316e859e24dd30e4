"""A video of a run: what is asked (checked before any work), when its frames are, its file.

Frame times: the video shows the run at ``t_j = t_0 + j * speed / fps`` (simulated s),
j = 0 .. J-1, with ``J = floor(T * fps / speed) + 1`` for a run of duration T (a tolerance of
1e-9 frames absorbs rounding): the first frame is the start, the last the latest frame time not
after the end, so the video lasts ``J / fps`` s, about ``T / speed``. Speed 1 plays in real time,
speed 2 twice as fast. What the run looks like at those times: :mod:`mjdmpc.render.replay`.

UAVs are numbered 1..n here as in the plots (``VideoRequest.follow``, the labels in the frames);
arrays index them from 0.
"""

from __future__ import annotations

import enum
import math
import queue
import threading
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

import imageio_ffmpeg
import numpy as np
from PIL import Image

SUFFIXES = (".mp4", ".gif")
"""Video formats, by file extension: H.264 MP4 (libx264, yuv420p) or animated GIF."""

MAX_SIZE = 4096
"""Largest frame width or height (pixels)."""

GIF_MAX_FPS = 50.0
"""GIF frame delays are whole centiseconds, and players stretch delays under 2 cs."""

MP4_CRF = 20
"""H.264 constant rate factor (0 lossless .. 51 worst)."""

MP4_PRESET = "veryfast"
"""libx264 speed preset: the flat-shaded frames compress well without the slower searches.
Against it, at CRF 20 for 150 frames of 640x480 (paper-5; swap-50), ``superfast`` and
``ultrafast`` take 0.4 and 1.0 to 1.3 ms less of the encoder's 3.7 to 4.0 ms per frame and make
the files 2.6 to 2.9 and 3.5 to 3.7 times larger; ffmpeg encodes in its own process, beside
the drawing."""

MP4_QUEUE = 2
"""Frames waiting for the encoder at most (each held until ffmpeg has read it)."""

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


class Antialias(enum.Enum):
    """How a frame's edges are smoothed."""

    MULTISAMPLE = "msaa"
    """MuJoCo's multisampled buffer (the model's ``offsamples``, 4 by default): the finest
    lines and outlines; software GL draws a frame in about twice the time of a plain one."""
    FXAA = "fxaa"
    """Fast approximate antialiasing of the finished image (:mod:`mjdmpc.render.fxaa`, needs a
    C compiler): a few milliseconds a frame; stair steps smoothed, lines under a pixel wide
    left broken. Without a compiler the frames are multisampled."""
    NONE = "none"
    """Neither: the fastest frames, with stepped edges."""

    @classmethod
    def of(cls, value: Antialias | str | bool) -> Antialias:
        """``value`` as an :class:`Antialias`: a member, its name in ``--antialias`` (``msaa``,
        ``fxaa``, ``none``), or True (multisampling) / False (none).

        Raises:
            VideoRequestError: anything else (the message names the field and the value).
        """
        if isinstance(value, cls):
            return value
        if isinstance(value, bool):
            return cls.MULTISAMPLE if value else cls.NONE
        try:
            return cls(value)
        except ValueError:
            raise VideoRequestError(
                f"antialias: unknown antialiasing {value!r} "
                f"(expected one of {[a.value for a in cls]}, True or False)"
            ) from None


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
    antialias: Antialias = Antialias.MULTISAMPLE
    """How edges are smoothed (:class:`Antialias`; its ``--antialias`` name, True for
    multisampling or False for none are converted on construction)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "path", Path(self.path))
        object.__setattr__(self, "antialias", Antialias.of(self.antialias))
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


class VideoWriter:
    """Writes RGB frames to the request's file, as H.264 MP4 or animated GIF.

    MP4 frames stream to ffmpeg (imageio-ffmpeg's binary) from a thread, through a queue of at
    most :data:`MP4_QUEUE` frames, so that ffmpeg reads and encodes a frame while the next one is
    drawn; the arrays are passed as they are, without copies. GIF frames are quantised to 256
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
        self._queue: queue.Queue[np.ndarray | None] = queue.Queue(MP4_QUEUE)
        self._sender: threading.Thread | None = None
        self._error: BaseException | None = None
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
            self._sender = threading.Thread(target=self._send, name="mp4-writer", daemon=True)
            self._sender.start()

    def _send(self) -> None:
        """Hands queued frames to ffmpeg until None; after an error, drops the rest."""
        while (frame := self._queue.get()) is not None:
            if self._error is None:
                try:
                    self._mp4.send(frame)
                except Exception as e:  # handed to the caller by write or close
                    self._error = e

    def _raise(self) -> None:
        if self._error is not None:
            error, self._error = self._error, None
            raise OSError(f"writing {self.request.path}: {error}") from error

    def write(self, frame: np.ndarray) -> None:
        """Appends one frame, (height, width, 3) uint8 RGB; the writer may read it later, so the
        caller must not change it.

        Raises:
            ValueError: a frame of another size or type.
            OSError: the encoder failed on an earlier frame.
        """
        shape = (self.request.height, self.request.width, 3)
        if frame.shape != shape or frame.dtype != np.uint8:
            raise ValueError(f"frame: expected {shape} uint8, got {frame.shape} {frame.dtype}")
        if self._mp4 is not None:
            self._raise()
            self._queue.put(np.ascontiguousarray(frame))
        else:
            self._gif.append(Image.fromarray(frame).quantize(256, dither=Image.Dither.NONE))
        self.frames += 1

    def close(self) -> None:
        """Finishes the file (a GIF is written now).

        Raises:
            OSError: the encoder failed.
        """
        if self._mp4 is not None:
            self._queue.put(None)
            self._sender.join()
            mp4, self._mp4 = self._mp4, None
            try:
                self._raise()
            finally:
                mp4.close()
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
        try:
            self.close()
        except OSError:
            pass  # the exception in flight says what went wrong
        self.request.path.unlink(missing_ok=True)


def _gif_delays_ms(count: int, fps: float) -> list[int]:
    """Per-frame delays in whole centiseconds (as ms) whose running sum tracks j / fps."""
    ends = np.round(100.0 * np.arange(count + 1) / fps).astype(int)
    return (10 * np.diff(ends)).tolist()
