"""A recorded run replayed at a video's frame times: poses, trails, predictions; the run file.

Poses at the frame times: positions are interpolated linearly between the plant's fine samples;
attitudes by normalised linear interpolation (nlerp) of quaternions between the recorded ones:
the MuJoCo plant's true quaternions at each fine sample (``info_fine_quat``), or for the
kinematic plant the Z-Y-X Euler angles of ``states`` at each control sample.

Predictions at the frame times: a frame between control samples k and k + 1 shows the positions
the agents shared at step k (``predictions[k]``, (n, H, 3), the h-th at ``t_k + (h + 1) T_c``)
that still lie ahead of the frame's time.

A saved run (``recorder.save``'s ``.npz``) is read by :func:`load_run_file`, which names a file
that is not one in a single line.
"""

from __future__ import annotations

import json
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from controllers.kinematics import PHI, PSI
from mjdmpc import recorder
from mjdmpc.render.video import VideoRequest, frame_times

TRAIL_KNOTS = 2000
"""Most trail knots, all UAVs together (each knot is one line geom in every later frame)."""

TRAIL_KNOT_PX = 3.0
"""Least spacing of trail knots, in frame heights' worth of the volume's diagonal (pixels)."""

TRAIL_TOLERANCE_PX = 0.5
"""Most distance of a flown path from its drawn trail, in the same pixels (a straight stretch is
one segment, however long)."""

TRAIL_WINDOW = 128
"""Most spaced knots that one drawn segment spans (bounds the work of simplifying a trail)."""

SUMMARY_KEY = "summary_json"
"""The member of a saved run's ``.npz`` that holds its summary (``recorder.save``)."""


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


def _trail(t: np.ndarray, positions: np.ndarray, spacing: float, tolerance: float) -> Trail:
    spaced = decimate_path(t, positions, spacing)
    return simplify_path(spaced.t, spaced.positions, tolerance)


def _segment_distances(points: np.ndarray, a: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Distance of each point from each segment a -> ends[k], (len(points), len(ends)) (m)."""
    chord = ends - a  # (E, 3)
    rel = points - a  # (P, 3)
    length2 = np.maximum((chord * chord).sum(axis=1), 1e-300)
    s = np.clip(rel @ chord.T / length2, 0.0, 1.0)  # (P, E)
    closest = s[:, :, None] * chord[None]
    return np.linalg.norm(rel[:, None] - closest, axis=2)


def simplify_path(t: np.ndarray, positions: np.ndarray, tolerance: float) -> Trail:
    """The fewest knots, chosen front to back, such that the path drawn up to any of its samples
    (the knots so far, then that sample) stays within ``tolerance`` of the path.

    Greedy: from each knot the next is the last sample whose segment from the knot passes within
    ``tolerance`` of every sample between them (at most :data:`TRAIL_WINDOW` samples on). So at any
    sample, the segment from the latest knot to it is as close to the path as the tolerance,
    which is what a frame between knots draws.

    Args:
        t: Sample times, (M,) (s).
        positions: One UAV's positions, (M, 3), world ENU (m).
        tolerance: Most distance of a sample from the drawn segments (m), >= 0.

    Returns:
        A subset of the samples, the first and the last among them.
    """
    keep, a, last = [0], 0, len(t) - 1
    while a < last:
        top = min(last, a + TRAIL_WINDOW)
        between = positions[a + 1 : top]  # candidates' inner samples, (W - 1, 3)
        ends = positions[a + 1 : top + 1]  # candidate next knots, (W, 3)
        off = _segment_distances(between, positions[a], ends)  # (W - 1, W)
        # the segment to ends[k] passes when the samples strictly between, i < k, lie near it
        inner = np.arange(len(between))[:, None] < np.arange(len(ends))
        bad = ((off > tolerance) & inner).any(axis=0)
        k = int(np.argmax(bad)) - 1 if bad.any() else len(ends) - 1
        a += 1 + k
        keep.append(a)
    keep = np.asarray(keep)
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
    needed so that all trails together have at most ``trail_knots`` knots; then straight
    stretches are drawn as single segments (:func:`simplify_path`, within
    :data:`TRAIL_TOLERANCE_PX` of the same pixels).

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
    pixel = float(np.linalg.norm(volume[1] - volume[0])) / request.height
    spacing = max(TRAIL_KNOT_PX * pixel, float(length) / max(1, trail_knots - n), 1e-6)
    title = (
        f"{summary['scenario']}, {summary['controller']} MPC "
        f"({summary['preset']}, {summary['plant']})"
    )
    return Playback(
        t,
        interpolate_positions(fine_t, fine_p, t),
        interpolate_quats(q_t, q, t),
        tuple(_trail(fine_t, fine_p[:, i], spacing, TRAIL_TOLERANCE_PX * pixel) for i in range(n)),
        np.asarray(fine_p[0], dtype=float),
        np.asarray(arrays["goals"], dtype=float),
        predicted,
        volume,
        float(summary["D_m"]),
        title,
    )
