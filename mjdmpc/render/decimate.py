"""Vehicle meshes simplified for the view: no finer than the frame shows.

Software GL pays for every triangle: in a 640x480 overview of 50 quadrotors half a pixel is
2.9 cm at the nearest vehicle, yet each quadrotor's meshes carry 3600 triangles (the shell alone
1280). :func:`cluster` merges the vertices that share a cell of a grid (vertex clustering,
Rossignac and Borrel 1993): each vertex moves by at most the cell's diagonal, so a cell of
:data:`MESH_TOLERANCE_PX` of a pixel at the nearest distance the camera sees the vehicles from
keeps every outline within 0.87 px of the model's own; the faces whose corners fall into fewer
than three cells are left out.

Only the render model is changed (it is never simulated), only the vehicles' meshes without
texture coordinates, and only where clustering leaves out at least a fifth of the faces.
"""

from __future__ import annotations

import logging

import mujoco
import numpy as np

log = logging.getLogger(__name__)

MESH_TOLERANCE_PX = 0.5
"""Grid cell of the clustering, in pixels at the nearest distance the camera sees the vehicles
from: a vertex moves to its cell's mean, so by at most the cell's diagonal, 0.87 px. (A quarter
pixel, the round shapes' outline tolerance, left the quadrotor's 1280-triangle shell as it was
in swap-50's overview.)"""
MIN_SAVING = 0.2
"""A mesh is replaced only where clustering leaves out at least this share of its faces."""


def cluster(vertices: np.ndarray, faces: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """The mesh with its vertices merged per cell of a grid of side ``cell``.

    Args:
        vertices: (V, 3) positions.
        faces: (F, 3) vertex indices, wound outwards.
        cell: Grid cell side (same unit as the vertices), > 0.

    Returns:
        (V', 3) vertices (each cell's mean) and (F', 3) faces: those whose corners lie in three
        different cells, each kept once, with its winding; unreferenced vertices left out.
    """
    if not cell > 0.0:
        raise ValueError(f"cell must be > 0, got {cell!r}")
    vertices = np.asarray(vertices, dtype=float)
    faces = np.asarray(faces, dtype=np.int64)
    keys = np.floor((vertices - vertices.min(axis=0)) / cell).astype(np.int64)
    _, label = np.unique(keys, axis=0, return_inverse=True)
    label = label.ravel()
    f = label[faces]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    first = np.argmin(f, axis=1)  # each face from its smallest index, its winding kept
    f = np.take_along_axis(f, (first[:, None] + np.arange(3)) % 3, axis=1)
    f = np.unique(f, axis=0)
    used, f = np.unique(f, return_inverse=True)
    f = f.reshape(-1, 3)
    counts = np.bincount(label, minlength=used.max(initial=-1) + 1)[used]
    means = (
        np.stack([np.bincount(label, weights=vertices[:, c])[used] for c in range(3)], axis=1)
        / counts[:, None]
    )
    return means, f


def decimate_meshes(
    spec: mujoco.MjSpec, model: mujoco.MjModel, prefixes: tuple[str, ...], cell: float
) -> int:
    """Replaces the spec's meshes named with one of ``prefixes`` by their clustering at
    ``cell`` (model units), from ``model``, a copy of the spec compiled (a compiled spec keeps
    its meshes' loaded data, which user vertices then contradict); returns how many were
    replaced.

    The compiled mesh is in its inertial frame (``mesh_pos``, ``mesh_quat``); the clustered one
    is written back in the asset's frame, so the geoms that use it stay where they were. Meshes
    with texture coordinates or a reference frame of their own (refpos, refquat) are left as
    they are.
    """
    done: dict[bytes, tuple[list[float], list[int]] | None] = {}
    replaced = 0
    for i in range(model.nmesh):
        mesh = spec.meshes[i]
        if (
            not mesh.name.startswith(prefixes)
            or model.mesh_texcoordnum[i]
            or np.any(np.asarray(mesh.refpos) != 0.0)
            or np.any(np.asarray(mesh.refquat) != [1.0, 0.0, 0.0, 0.0])
        ):
            continue
        a, n = model.mesh_vertadr[i], model.mesh_vertnum[i]
        fa, fn = model.mesh_faceadr[i], model.mesh_facenum[i]
        vertices, faces = model.mesh_vert[a : a + n], model.mesh_face[fa : fa + fn]
        key = vertices.tobytes() + faces.tobytes() + model.mesh_quat[i].tobytes()
        if key not in done:
            v, f = cluster(vertices, faces, cell)
            if len(v) < 4 or len(f) < 4 or len(f) > (1.0 - MIN_SAVING) * fn:
                done[key] = None
            else:
                rotation = np.zeros(9)
                mujoco.mju_quat2Mat(rotation, model.mesh_quat[i])
                asset = v @ rotation.reshape(3, 3).T + model.mesh_pos[i]
                done[key] = (asset.ravel().tolist(), f.ravel().tolist())
        if done[key] is None:
            continue
        mesh.file = ""
        mesh.scale = [1.0, 1.0, 1.0]  # the compiled vertices are scaled already
        mesh.uservert, mesh.userface = done[key]
        # a thin part (a rotor disc) may close up into too little volume for a solid's
        # inertia; the render model is never simulated, and a shell's is defined
        mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL
        replaced += 1
    return replaced
