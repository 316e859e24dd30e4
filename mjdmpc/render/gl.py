"""Headless OpenGL for MuJoCo's off-screen renderer: choose a backend, probe it, render a scene.

Where ``MUJOCO_GL`` is set: :func:`check_gl`, which every rendering entry point calls before its
first GL context (and which the CLI calls before a simulation that is to be filmed). If the user
has not set ``MUJOCO_GL``, it probes EGL, then OSMesa, and sets ``MUJOCO_GL`` to the first that
works, for this process and its children. Those probes run in a child process because a failed
EGL import cannot be undone inside one (PyOpenGL binds its platform once per process), and the
next backend must still be possible. If the user has set ``MUJOCO_GL``, only that backend is
tried, so nothing needs undoing: it is probed in this process, which saves the child's start
(about half a second of every video).

``mujoco.Renderer`` binds its backend when ``mujoco`` is first imported, which in mjdmpc happens
long before anything is rendered. :class:`OffscreenRenderer` therefore creates its GL context from
the chosen backend's module (``mujoco.egl``, ``mujoco.osmesa``, ``mujoco.glfw``) itself, so the
import order does not matter.
"""

from __future__ import annotations

import functools
import importlib
import logging
import os
import subprocess
import sys
from types import TracebackType

import mujoco
import numpy as np

from mjdmpc.render.fxaa import Fxaa

log = logging.getLogger(__name__)

DEFAULT_BACKENDS = ("egl", "osmesa")
"""Backends tried, in order, when ``MUJOCO_GL`` is not set."""

DEBIAN_PACKAGES = {
    "egl": ("libegl1", "libgl1-mesa-dri"),
    "osmesa": ("libosmesa6",),
    "glfw": ("libglfw3", "libgl1-mesa-dri"),
}
"""Debian/Ubuntu packages each backend needs (``glfw`` also needs a display)."""

_PROBE = (
    "import mujoco\n"
    "from mujoco.{backend} import GLContext\n"
    "context = GLContext(16, 16)\n"
    "context.make_current()\n"
    "mujoco.MjrContext(mujoco.MjModel.from_xml_string('<mujoco/>'), 100).free()\n"
    "context.free()\n"
)
_PROBE_TIMEOUT_S = 60.0


class RenderSetupError(RuntimeError):
    """No off-screen OpenGL context can be made; the message names the packages to install."""


def _probe(backend: str) -> str | None:
    """Makes a tiny context with ``backend`` in a child process: None, or why it failed."""
    try:
        done = subprocess.run(
            [sys.executable, "-c", _PROBE.format(backend=backend)],
            env=dict(os.environ, MUJOCO_GL=backend),
            capture_output=True,
            text=True,
            timeout=_PROBE_TIMEOUT_S,
        )
    except subprocess.TimeoutExpired:
        return f"no context within {_PROBE_TIMEOUT_S:.0f} s"
    if done.returncode == 0:
        return None
    lines = done.stderr.strip().splitlines()
    return lines[-1] if lines else f"exit status {done.returncode}"


def _probe_here(backend: str) -> str | None:
    """Makes a tiny context with ``backend`` in this process: None, or why it failed. For the
    backend the user chose only (``MUJOCO_GL``): a failed import stays failed in a process."""
    try:
        context = importlib.import_module(f"mujoco.{backend}").GLContext(16, 16)
        try:
            context.make_current()
            mujoco.MjrContext(mujoco.MjModel.from_xml_string("<mujoco/>"), 100).free()
        finally:
            context.free()
    except Exception as e:  # ImportError, RuntimeError, OpenGL's errors: each a reason
        return f"{type(e).__name__}: {e}"
    return None


def _setup_message(failures: dict[str, str]) -> str:
    tried = "; ".join(f"MUJOCO_GL={b}: {why}" for b, why in failures.items())
    packages = " ".join(p for b in failures for p in DEBIAN_PACKAGES[b])
    return (
        f"cannot render off-screen ({tried}). Install the OpenGL libraries "
        f"(Debian/Ubuntu: sudo apt-get install {packages}), or set MUJOCO_GL to a backend "
        f"that works here ({', '.join(DEBIAN_PACKAGES)})"
    )


@functools.cache
def check_gl() -> str:
    """Chooses and probes the off-screen OpenGL backend (cached once it succeeds).

    Returns:
        The backend's name (``"egl"``, ``"osmesa"`` or ``"glfw"``), also left in ``MUJOCO_GL``.

    Raises:
        RenderSetupError: ``MUJOCO_GL`` names an unsupported backend, or no backend makes a
            context; the message names the Debian packages to install.
    """
    requested = os.environ.get("MUJOCO_GL", "").strip().lower()
    if requested and requested not in DEBIAN_PACKAGES:
        raise RenderSetupError(
            f"MUJOCO_GL={requested!r} cannot render off-screen: expected one of "
            f"{list(DEBIAN_PACKAGES)}, or leave it unset to try {' then '.join(DEFAULT_BACKENDS)}"
        )
    failures = {}
    for backend in (requested,) if requested else DEFAULT_BACKENDS:
        why = _probe_here(backend) if requested else _probe(backend)
        if why is None:
            os.environ["MUJOCO_GL"] = backend
            log.debug("off-screen rendering with MUJOCO_GL=%s", backend)
            return backend
        failures[backend] = why
    raise RenderSetupError(_setup_message(failures))


class OffscreenRenderer:
    """A GL context and MuJoCo's render context for one model, drawing scenes into RGB arrays.

    Use as a context manager; it frees both contexts on exit.
    """

    def __init__(self, model: mujoco.MjModel, width: int, height: int, fxaa: bool = False) -> None:
        """Makes the contexts.

        Args:
            model: The model whose scenes are drawn; its off-screen buffer
                (``model.vis.global_.offwidth/offheight``) must be at least the frame size.
            width: Frame width (pixels).
            height: Frame height (pixels).
            fxaa: Antialias each frame after it is drawn (:mod:`mjdmpc.render.fxaa`; the
                model's multisampling, ``offsamples``, is best set to 0 then).

        Raises:
            ValueError: the frame is larger than the model's off-screen buffer.
            RenderSetupError: no GL context can be made.
            controllers.solvers.native.CompilerError: ``fxaa`` and the filter does not build.
        """
        buffer = (model.vis.global_.offwidth, model.vis.global_.offheight)
        if width > buffer[0] or height > buffer[1]:
            raise ValueError(
                f"frame {width}x{height} is larger than the model's off-screen buffer "
                f"{buffer[0]}x{buffer[1]} (set spec.visual.global_.offwidth/offheight)"
            )
        self._fxaa = Fxaa(width, height) if fxaa else None
        backend = check_gl()
        try:
            self._gl = importlib.import_module(f"mujoco.{backend}").GLContext(width, height)
            self._gl.make_current()
        except (ImportError, RuntimeError) as e:
            raise RenderSetupError(
                f"MUJOCO_GL={backend}: cannot make a GL context in this process: {e}"
            ) from e
        self._context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._context)
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._rgb = np.empty((height, width, 3), dtype=np.uint8)

    def render(self, scene: mujoco.MjvScene) -> np.ndarray:
        """Draws ``scene``: a new RGB image, (height, width, 3) uint8, top row first."""
        self._gl.make_current()
        mujoco.mjr_render(self._rect, scene, self._context)
        mujoco.mjr_readPixels(self._rgb, None, self._rect, self._context)
        if self._fxaa is not None:
            return self._fxaa(self._rgb, flip=True)
        return self._rgb[::-1].copy()

    def close(self) -> None:
        """Frees MuJoCo's render context, then the GL context."""
        if self._context is not None:
            with self._gl.as_current():
                self._context.free()
            self._context = None
            self._gl.free()

    def __enter__(self) -> OffscreenRenderer:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()
