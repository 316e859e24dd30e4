"""The multi-UAV scene: prefixed names, colours, start poses, vehicles standing on the ground."""

import mujoco
import numpy as np
import pytest

from mjdmpc import palette
from mjdmpc.sim.meshes import MESH_DIR, write_meshes
from mjdmpc.sim.scene import (
    MODEL_PATH,
    VehicleFileError,
    build_scene,
    compile_scene,
    ground_height,
    uav_prefix,
    uav_root_bodies,
)

PAPER_STARTS = np.array(
    [[0.0, 0.0, 0.0], [20.0, 0.0, 0.0], [20.0, 20.0, 0.0], [0.0, 20.0, 0.0], [10.0, 10.0, 0.0]]
)


def test_ground_is_where_the_feet_rest_with_the_origin_at_zero():
    model = mujoco.MjModel.from_xml_path(str(MODEL_PATH))
    feet = [model.geom(f"foot_{corner}") for corner in ("fr", "fl", "rl", "rr")]
    lowest = min(foot.pos[2] - foot.size[0] for foot in feet)  # sphere centre minus radius
    assert ground_height() == pytest.approx(lowest)
    assert ground_height() < -0.05


@pytest.mark.parametrize("name", ["quadrotor", "hexarotor", "nanoquad"])
def test_one_collision_cylinder_encloses_each_built_in_vehicle(name):
    """The hull is the vehicle's only colliding geom, carries no mass, and holds every other geom
    (their bounding boxes, level at the origin): a contact of two vehicles is reported no later
    than their parts would touch."""
    model = mujoco.MjModel.from_xml_path(str(MODEL_PATH.parent / f"{name}.xml"))
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    colliding = np.flatnonzero((model.geom_contype != 0) | (model.geom_conaffinity != 0))
    hull = model.geom("hull")
    assert colliding.tolist() == [hull.id]
    assert hull.type[0] == mujoco.mjtGeom.mjGEOM_CYLINDER
    radius, half = hull.size[0], hull.size[1]
    for g in range(model.ngeom):
        if g == hull.id:
            continue
        R, centre = data.geom_xmat[g].reshape(3, 3), data.geom_xpos[g]
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:  # its vertices, exactly
            mesh = model.geom_dataid[g]
            start, count = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
            points = centre + model.mesh_vert[start : start + count] @ R.T
            reach = np.hypot(points[:, 0], points[:, 1]).max()
            low, high = points[:, 2].min(), points[:, 2].max()
        else:  # its bounding box, a disc's exact reach for the level cylinders
            centre = centre + R @ model.geom_aabb[g, :3]
            extent = np.abs(R) @ model.geom_aabb[g, 3:]
            if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CYLINDER and abs(R[2, 2]) > 0.999:
                reach = np.hypot(*centre[:2]) + model.geom_size[g, 0]
            else:
                corners = centre[:2] + extent[:2] * np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]])
                reach = np.hypot(corners[:, 0], corners[:, 1]).max()
            low, high = centre[2] - extent[2], centre[2] + extent[2]
        assert reach <= radius + 1e-3, model.geom(g).name
        assert hull.pos[2] - half - 1e-9 <= low and high <= hull.pos[2] + half + 1e-3
    assert ground_height(MODEL_PATH.parent / f"{name}.xml") == pytest.approx(hull.pos[2] - half)


def test_the_physics_scene_keeps_mass_inertia_and_contacts_without_visuals_or_actuators():
    yaws = np.array([0.2, -0.4])
    full = compile_scene(MODEL_PATH, PAPER_STARTS[:2], yaws)
    lean = compile_scene(MODEL_PATH, PAPER_STARTS[:2], yaws, physics_only=True)
    roots_full, roots_lean = uav_root_bodies(full, 2), uav_root_bodies(lean, 2)
    np.testing.assert_allclose(lean.body_mass[roots_lean], full.body_mass[roots_full])
    np.testing.assert_allclose(lean.body_inertia[roots_lean], full.body_inertia[roots_full])
    np.testing.assert_allclose(lean.body_ipos[roots_lean], full.body_ipos[roots_full], atol=1e-12)
    np.testing.assert_allclose(lean.qpos0, full.qpos0)
    assert lean.nu == 0 and full.nu == 8
    vehicle_geoms = [lean.geom(g).name for g in range(lean.ngeom) if lean.geom_bodyid[g] != 0]
    assert vehicle_geoms == ["uav0/hull", "uav1/hull"]
    assert lean.geom("ground").pos[2] == pytest.approx(ground_height())


@pytest.mark.parametrize("n", [2, 5])
def test_scene_has_prefixed_vehicles_with_distinct_colours(n):
    yaws = np.linspace(0.0, 1.0, n)
    model = compile_scene(MODEL_PATH, PAPER_STARTS[:n], yaws)
    single = mujoco.MjModel.from_xml_path(str(MODEL_PATH))
    assert model.nu == n * single.nu
    assert model.njnt == n
    roots = uav_root_bodies(model, n)
    for i in range(n):
        assert model.body(roots[i]).name == f"{uav_prefix(i)}base"
        assert model.actuator(i * single.nu).name.startswith(uav_prefix(i))
        qadr = model.jnt_qposadr[model.body_jntadr[roots[i]]]
        np.testing.assert_allclose(model.qpos0[qadr : qadr + 3], PAPER_STARTS[i])
        np.testing.assert_allclose(
            model.qpos0[qadr + 3 : qadr + 7],
            [np.cos(yaws[i] / 2), 0, 0, np.sin(yaws[i] / 2)],
            atol=1e-12,
        )
    colours = np.array([model.material(f"{uav_prefix(i)}livery").rgba for i in range(n)])
    np.testing.assert_allclose(colours, palette.colors(n), atol=1e-6)
    assert len({tuple(c) for c in colours}) == n
    assert model.geom("ground").pos[2] == pytest.approx(ground_height())
    assert model.ntex >= 2 and model.nlight >= 1


def test_vehicles_stand_on_the_ground_without_exploding():
    spec = build_scene(MODEL_PATH, PAPER_STARTS, np.zeros(5))
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_step(model, data, round(2.0 / model.opt.timestep))
    assert not data.warning.number.any()
    roots = uav_root_bodies(model, 5)
    np.testing.assert_allclose(data.xpos[roots, 2], 0.0, atol=0.005)
    np.testing.assert_allclose(data.xpos[roots, :2], PAPER_STARTS[:, :2], atol=1e-3)
    assert np.max(np.abs(data.qvel)) < 1e-2
    ground = model.geom("ground").id
    touching = data.contact.geom[: data.ncon]
    assert data.ncon >= 5 * 3  # each hull stands on three or four points
    assert np.all((touching == ground).any(axis=1))  # only ground contacts, no UAV-UAV ones


def test_explicit_colours_are_used():
    colours = np.array([[1.0, 0.0, 0.0, 1.0], [0.0, 0.0, 1.0, 0.5]])
    model = compile_scene(MODEL_PATH, PAPER_STARTS[:2], np.zeros(2), colours)
    np.testing.assert_allclose(model.material("uav1/livery").rgba, colours[1])


@pytest.mark.parametrize(
    ("starts", "yaws", "colors", "message"),
    [
        (np.zeros((2, 2)), np.zeros(2), None, r"starts must have shape \(n, 3\)"),
        (np.zeros((2, 3)), np.zeros(3), None, r"yaws must have shape \(2,\)"),
        (np.zeros((2, 3)), np.zeros(2), np.zeros((2, 3)), r"colors must have shape \(2, 4\)"),
    ],
)
def test_bad_scene_arguments_are_refused(starts, yaws, colors, message):
    with pytest.raises(ValueError, match=message):
        build_scene(MODEL_PATH, starts, yaws, colors)


def test_model_with_two_free_bodies_is_refused(tmp_path):
    path = tmp_path / "two.xml"
    path.write_text(
        "<mujoco><worldbody><body name='a'><freejoint/><geom size='0.1'/></body>"
        "<body name='b'><freejoint/><geom size='0.1'/></body></worldbody></mujoco>"
    )
    with pytest.raises(VehicleFileError, match=r"2 bodies have a free joint \(a, b\)"):
        build_scene(path, np.zeros((1, 3)), np.zeros(1))


def test_model_without_a_free_joint_is_refused_naming_its_bodies(tmp_path):
    path = tmp_path / "welded.xml"
    path.write_text(
        "<mujoco><worldbody><body name='craft'><geom size='0.1'/></body></worldbody></mujoco>"
    )
    with pytest.raises(VehicleFileError, match=r"no body has a free joint.*bodies: craft"):
        build_scene(path, np.zeros((1, 3)), np.zeros(1))


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("<mujoco><worldbody><body></mujoco>", r"broken.xml'.*[Ee]rror"),
        (None, "no such file"),
    ],
    ids=["malformed", "missing"],
)
def test_broken_file_is_one_line_naming_the_file(tmp_path, text, message):
    path = tmp_path / "broken.xml"
    if text is not None:
        path.write_text(text)
    with pytest.raises(VehicleFileError, match=message) as info:
        build_scene(path, np.zeros((1, 3)), np.zeros(1))
    assert "\n" not in str(info.value)


PUBLISHED = """
<mujoco model="published">
  <option timestep="0.005" integrator="RK4" density="1.225" viscosity="1.8e-5"/>
  <compiler autolimits="true"/>
  <default>
    <default class="pub">
      <default class="visual"><geom group="2" contype="0" conaffinity="0"/></default>
      <default class="collision"><geom group="3"/></default>
    </default>
  </default>
  <asset>
    <material name="shiny" rgba="0.2 0.3 0.4 1"/>
  </asset>
  <worldbody>
    <light name="spot" mode="targetbodycom" target="craft" pos="0 -1 2"/>
    <geom name="floor" type="plane" size="5 5 0.1"/>
    <frame pos="1 2 0.5" euler="0 0 30">
      <body name="craft" pos="0 0 0.1" childclass="pub">
        <freejoint/>
        <camera name="track" pos="-1 0 .5" xyaxes="0 -1 0 1 0 2" mode="trackcom"/>
        <geom class="visual" type="box" size="0.1 0.1 0.02" material="shiny"/>
        <geom class="collision" type="box" size="0.1 0.1 0.02" mass="1.0"/>
      </body>
    </frame>
  </worldbody>
  <keyframe><key name="hover" qpos="0 0 .3 1 0 0 0"/></keyframe>
</mujoco>
"""
"""A model as published: a root pos inside a rotated frame, no livery, its own options, a
floor, a world light aimed at it, a camera on it, a keyframe."""


def test_published_model_starts_exactly_and_takes_the_palette(tmp_path):
    path = tmp_path / "published.xml"
    path.write_text(PUBLISHED)
    starts = np.array([[0.0, 0.0, 0.0], [4.0, -1.0, 2.5]])
    yaws = np.array([0.0, 1.2])
    model = compile_scene(path, starts, yaws, timestep=None)
    roots = uav_root_bodies(model, 2)
    for i in range(2):
        qadr = model.jnt_qposadr[model.body_jntadr[roots[i]]]
        np.testing.assert_allclose(model.qpos0[qadr : qadr + 3], starts[i], atol=1e-12)
        np.testing.assert_allclose(
            model.qpos0[qadr + 3 : qadr + 7],
            [np.cos(yaws[i] / 2), 0, 0, np.sin(yaws[i] / 2)],
            atol=1e-12,
        )
        np.testing.assert_allclose(
            model.material(f"{uav_prefix(i)}shiny").rgba, palette.colors(2)[i], atol=1e-6
        )
    assert model.opt.timestep == 0.005  # the model's options are kept
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    assert model.opt.density == pytest.approx(1.225)
    assert model.nkey == 0 and model.ncam == 2
    assert [model.geom(g).name for g in range(model.ngeom) if model.geom_type[g] == 0] == [
        "ground"
    ]  # the model's floor is left out
    assert model.geom("ground").pos[2] == pytest.approx(-0.02)


def test_geoms_without_materials_are_tinted(tmp_path):
    path = tmp_path / "plain.xml"
    path.write_text(
        "<mujoco><worldbody><body name='b'><freejoint/><geom size='0.1' mass='1'/></body>"
        "</worldbody></mujoco>"
    )
    model = compile_scene(path, np.zeros((1, 3)), np.zeros(1))
    np.testing.assert_allclose(model.geom_rgba[1], palette.colors(1)[0])


def test_visual_geoms_carry_no_mass_and_no_contacts():
    spec = mujoco.MjSpec.from_file(str(MODEL_PATH))
    full = spec.compile()
    visual = [g for g in spec.geoms if g.classname.name == "visual"]
    assert any(g.type == mujoco.mjtGeom.mjGEOM_MESH for g in visual)
    assert all(g.contype == 0 and g.conaffinity == 0 for g in visual)
    for geom in visual:
        spec.delete(geom)
    bare = spec.compile()
    assert bare.body_mass[1] == pytest.approx(full.body_mass[1])
    np.testing.assert_allclose(bare.body_inertia[1], full.body_inertia[1])


def test_mesh_generator_writes_small_closed_meshes(tmp_path):
    written = write_meshes(tmp_path)
    assert sorted(written) == ["arm", "body", "rotor"]
    for path in written.values():
        assert 0 < path.stat().st_size < 200_000
        assert path.read_bytes() == (MESH_DIR / path.name).read_bytes()  # the kept files
