"""Vehicle meshes simplified for the view (mjdmpc/render/decimate.py)."""

import mujoco
import numpy as np
import pytest

from mjdmpc.render import decimate, frames
from mjdmpc.render.markers import sphere_mesh
from mjdmpc.sim.scene import MODEL_PATH, build_scene, uav_prefix
from tests.test_render import all_frames, straight_run


def test_clustering_keeps_every_vertex_within_a_cell_diagonal_of_the_surface():
    """A fine unit sphere clustered at 0.1: each new vertex is the mean of vertices on the
    sphere within one cell, so within a cell's diagonal of it; the faces left keep their
    outward winding and are far fewer."""
    vertices, faces = sphere_mesh(1.0, 96)
    cell = 0.1
    v, f = decimate.cluster(vertices, faces, cell)
    assert np.all(np.abs(np.linalg.norm(v, axis=1) - 1.0) <= np.sqrt(3.0) * cell)
    assert len(f) < 0.4 * len(faces)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    outward = np.einsum("ij,ij->i", np.cross(b - a, c - a), a + b + c) > 0.0
    assert outward.mean() > 0.99
    assert len(np.unique(f)) == len(v)  # no vertex left unreferenced


def test_a_cell_finer_than_the_mesh_changes_nothing_but_the_order():
    vertices, faces = sphere_mesh(1.0, 24)
    v, f = decimate.cluster(vertices, faces, 1e-6)
    assert len(f) == len(faces) and len(v) == len(np.unique(faces))
    original = {tuple(np.round(vertices[t].ravel(), 9)) for t in faces}
    assert {tuple(np.round(v[t].ravel(), 9)) for t in f} <= {
        tuple(np.round(np.roll(vertices[t], -k, axis=0).ravel(), 9))
        for t in faces
        for k in range(3)
    }
    assert len(original) == len(faces)


@pytest.mark.parametrize("cell", [0.0, -1.0, float("nan")])
def test_a_cell_must_be_positive(cell):
    with pytest.raises(ValueError, match="cell"):
        decimate.cluster(np.zeros((4, 3)), np.array([[0, 1, 2]]), cell)


def test_simplified_vehicle_meshes_stay_where_the_geoms_put_them():
    """Two quadrotors at a 2 cm cell: the shells and rotors lose most of their faces, and their
    vertices lie within a cell's diagonal of the model's own (in the world, through each geom's
    pose); the arms, 1.8 cm thick, would vanish and are kept as they are."""
    spec = build_scene([MODEL_PATH] * 2, np.array([[0.0, 0.0, 1.0], [2.0, 0.0, 1.0]]), np.zeros(2))
    before = spec.copy().compile()
    cell = 0.02
    replaced = decimate.decimate_meshes(spec, before, (uav_prefix(0), uav_prefix(1)), cell)
    after = spec.compile()
    assert replaced == 4
    for i in range(before.nmesh):
        kept = before.mesh(i).name.endswith("/arm")
        assert (after.mesh_facenum[i] == before.mesh_facenum[i]) == kept
        assert kept or after.mesh_facenum[i] < 0.3 * before.mesh_facenum[i]
    d0, d1 = mujoco.MjData(before), mujoco.MjData(after)
    mujoco.mj_kinematics(before, d0), mujoco.mj_kinematics(after, d1)

    def world(model, data, g):
        m = model.geom_dataid[g]
        a, n = model.mesh_vertadr[m], model.mesh_vertnum[m]
        return model.mesh_vert[a : a + n] @ data.geom_xmat[g].reshape(3, 3).T + data.geom_xpos[g]

    for g in np.flatnonzero(before.geom_type == mujoco.mjtGeom.mjGEOM_MESH):
        old, new = world(before, d0, g), world(after, d1, g)
        gap = np.linalg.norm(new[:, None] - old[None], axis=-1).min(axis=1)
        assert gap.max() <= np.sqrt(3.0) * cell, before.geom(g).name


def test_a_simplified_frame_differs_from_the_full_one_in_few_pixels(monkeypatch):
    arrays, summary = straight_run(n=2)
    replaced = []

    def spy(*args):
        replaced.append(decimate.decimate_meshes(*args))
        return replaced[-1]

    monkeypatch.setattr(frames, "decimate_meshes", spy)
    simplified = all_frames(arrays, summary, fps=1.0)[-1].astype(int)
    assert replaced and replaced[0] > 0
    monkeypatch.setattr(frames, "decimate_meshes", lambda *args: 0)
    full = all_frames(arrays, summary, fps=1.0)[-1].astype(int)
    assert (np.abs(simplified - full).max(axis=2) > 16).mean() < 0.005


def test_a_textured_mesh_is_left_as_the_model_has_it():
    """Texture coordinates belong to the vertices that clustering would merge (a published
    vehicle's textured OBJ): such a mesh is drawn as it is; the same mesh untextured is not."""
    vertices, faces = sphere_mesh(0.2, 48)
    textured = mujoco.MjSpec()
    for name, uv in (("plain", None), ("textured", vertices[:, :2] + 0.5)):
        mesh = textured.add_mesh(
            name=name, uservert=vertices.ravel().tolist(), userface=faces.ravel().tolist()
        )
        if uv is not None:
            mesh.usertexcoord = uv.ravel().tolist()
        body = textured.worldbody.add_body(name=name)
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname=name)
    model = textured.copy().compile()
    assert model.mesh_texcoordnum[1] and not model.mesh_texcoordnum[0]
    assert decimate.decimate_meshes(textured, model, ("plain", "textured"), 0.05) == 1
    assert textured.meshes[1].file == "" and len(textured.meshes[1].uservert) == vertices.size
