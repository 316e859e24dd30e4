"""VehicleModel from compiled MJCF: mass, inertia, wrench matrix, and refusal of unflyable models.

The small MJCF fixtures here (hexarotor, single-site wrench model) are shared with the
allocation and velocity-loop tests, which import them from this module.
"""

from collections.abc import Callable

import mujoco
import numpy as np
import pytest

from controllers.vehicle.model import FZ, TX, TY, TZ, UnflyableModelError, VehicleModel
from mjdmpc.sim import vehicles as registry
from mjdmpc.sim.meshes import MESH_DIR
from mjdmpc.sim.scene import MODEL_PATH, compile_vehicle
from tests.vehicle_fixtures import NANO_FLYABLE, QUAD_X2, write

G = 9.81

HEXAROTOR_XML = """
<mujoco model="hexarotor">
  <worldbody>
    <body name="hex" pos="0 0 3">
      <freejoint/>
      <geom type="cylinder" size="0.12 0.04" mass="1.4"/>
      {rotors}
    </body>
  </worldbody>
  <actuator>{actuators}</actuator>
</mujoco>
"""
"""Six rotors on a 0.25 m circle, alternating spin; 2.0 kg; thrust-to-weight 2 (6.54 N each)."""


def hexarotor_xml() -> str:
    rotors, actuators = [], []
    for k in range(6):
        angle = np.pi / 6.0 + k * np.pi / 3.0
        x, y = 0.25 * np.cos(angle), 0.25 * np.sin(angle)
        rotors.append(
            f'<geom type="cylinder" pos="{x:.6f} {y:.6f} 0.03" size="0.02 0.02" mass="0.1"/>'
            f'<site name="r{k}" pos="{x:.6f} {y:.6f} 0.05"/>'
        )
        k_tau = 0.02 if k % 2 else -0.02
        actuators.append(
            f'<general site="r{k}" gear="0 0 1 0 0 {k_tau}" ctrlrange="0 6.54" ctrllimited="true"/>'
        )
    return HEXAROTOR_XML.format(rotors="".join(rotors), actuators="".join(actuators))


SINGLE_SITE_XML = """
<mujoco model="single-site">
  <worldbody>
    <body name="craft" pos="0 0 3">
      <freejoint/>
      <geom type="box" size="0.1 0.1 0.05" mass="1.0"/>
      <site name="hub" pos="0 0 0.05"/>
    </body>
  </worldbody>
  <actuator>
    <general name="thrust" site="hub" gear="0 0 1 0 0 0" ctrlrange="0 20" ctrllimited="true"/>
    <general name="roll" site="hub" gear="0 0 0 1 0 0" ctrlrange="-1 1" ctrllimited="true"/>
    <general name="pitch" site="hub" gear="0 0 0 0 1 0" ctrlrange="-1 1" ctrllimited="true"/>
    <general name="yaw" site="hub" gear="0 0 0 0 0 1" ctrlrange="-0.5 0.5" ctrllimited="true"/>
  </actuator>
</mujoco>
"""
"""One site, four wrench actuators: thrust (0-20 N) and three moments; 1.0 kg."""


def compile_quadrotor(edit: Callable[[str], str] = lambda xml: xml) -> mujoco.MjModel:
    """``models/quadrotor.xml`` after a string edit, compiled with its meshes."""
    spec = mujoco.MjSpec.from_string(edit(MODEL_PATH.read_text()))
    spec.meshdir = str(MESH_DIR)
    return spec.compile()


def models() -> dict[str, tuple[mujoco.MjModel, str]]:
    """The three test vehicles by name: (compiled model, root body name)."""
    return {
        "quadrotor": (compile_quadrotor(), "base"),
        "hexarotor": (mujoco.MjModel.from_xml_string(hexarotor_xml()), "hex"),
        "single-site": (mujoco.MjModel.from_xml_string(SINGLE_SITE_XML), "craft"),
    }


MODEL_NAMES = ("quadrotor", "hexarotor", "single-site")


@pytest.fixture(scope="module")
def vehicles() -> dict[str, tuple[mujoco.MjModel, VehicleModel]]:
    return {
        name: (model, VehicleModel.from_mujoco(model, root))
        for name, (model, root) in models().items()
    }


def test_quadrotor_mass_hover_and_thrust_limit_follow_the_mjcf(vehicles):
    model, v = vehicles["quadrotor"]
    assert v.m == pytest.approx(model.body_mass.sum()) == pytest.approx(1.2)
    assert v.T_hover / 4 == pytest.approx(1.2 * G / 4)  # 2.943 N per motor, as commented
    assert v.T_max == pytest.approx(4 * 5.886)
    assert v.T_max / v.T_hover == pytest.approx(2.0, rel=1e-3)  # the stated thrust-to-weight
    np.testing.assert_allclose(v.J, v.J.T)
    assert np.all(np.linalg.eigvalsh(v.J) > 0)
    # X layout: Ixx ~ Iyy < Izz and the COM on the symmetry axis
    assert v.J[2, 2] > max(v.J[0, 0], v.J[1, 1])
    np.testing.assert_allclose(v.r_com[:2], 0.0, atol=1e-12)


def test_quadrotor_diagonal_rotors_spin_the_same_way(vehicles):
    _, v = vehicles["quadrotor"]
    np.testing.assert_allclose(v.B[FZ], 1.0)
    arm = v.B[[TX, TY]]  # (tau_x, tau_y) = (y, -x) * thrust for a rotor at (x, y)
    yaw_sign = np.sign(v.B[TZ])
    for i in range(4):
        for j in range(i + 1, 4):
            opposite = np.allclose(arm[:, i], -arm[:, j])
            assert (yaw_sign[i] == yaw_sign[j]) == opposite, (i, j)
    assert yaw_sign.sum() == 0


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_wrench_matrix_matches_mujocos_actuator_forces(vehicles, name):
    """B from site algebra equals MuJoCo's own generalised actuator force on the free joint.

    With the root level at the origin, the free joint's generalised force is the world (= body)
    force and the torque about the body origin; moved to the COM: tau_com = tau_o - r_com x F.
    """
    model, v = vehicles[name]
    data = mujoco.MjData(model)
    data.qpos[:7] = [0, 0, 0, 1, 0, 0, 0]
    for column, actuator in enumerate(v.actuator_ids):
        unit = 0.5 * v.ctrl_max[column]  # inside the range, which MuJoCo clamps to
        data.ctrl[:] = 0.0
        data.ctrl[actuator] = unit
        mujoco.mj_forward(model, data)
        force, torque_origin = data.qfrc_actuator[:3] / unit, data.qfrc_actuator[3:6] / unit
        expected = np.concatenate([force, torque_origin - np.cross(v.r_com, force)])
        np.testing.assert_allclose(v.B[:, column], expected, atol=1e-12)


def test_hexarotor_and_single_site_models_are_read(vehicles):
    _, hexa = vehicles["hexarotor"]
    assert hexa.n_act == 6
    assert hexa.m == pytest.approx(2.0)
    assert hexa.T_max == pytest.approx(6 * 6.54)
    _, single = vehicles["single-site"]
    np.testing.assert_allclose(single.B[[FZ, TX, TY, TZ]], np.eye(4), atol=1e-12)
    assert single.T_max == pytest.approx(20.0)


def test_vehicle_arrays_are_read_only(vehicles):
    _, v = vehicles["quadrotor"]
    with pytest.raises(ValueError):
        v.B[0, 0] = 1.0


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda xml: xml.replace('<freejoint name="root"/>', ""), "no free joint"),
        (
            lambda xml: xml.replace('<freejoint name="root"/>', '<joint type="hinge"/>'),
            r"no free joint \(found mjJNT_HINGE\)",
        ),
        (lambda xml: xml.replace('gear="0 0 1 ', 'gear="1 0 0 '), "collective thrust"),
        (lambda xml: xml.replace('ctrlrange="0 5.886"', 'ctrlrange="0 2.5"'), "does not exceed"),
        (lambda xml: xml.replace("0 0 0.016", "0 0 -0.016"), "yaw torque"),
        (lambda xml: xml.replace(' ctrlrange="0 5.886"', ""), "has no ctrlrange"),
    ],
    ids=["welded", "hinge", "no-thrust", "too-little-thrust", "no-yaw", "no-ctrlrange"],
)
def test_unflyable_models_are_refused_with_the_reason(edit, message):
    model = compile_quadrotor(edit)
    with pytest.raises(UnflyableModelError, match=message):
        VehicleModel.from_mujoco(model, "base")


def test_unflyable_thrust_message_states_thrust_and_weight():
    model = compile_quadrotor(lambda xml: xml.replace('ctrlrange="0 5.886"', 'ctrlrange="0 2.5"'))
    with pytest.raises(UnflyableModelError, match=r"10 N does not exceed the weight .* 11.77 N"):
        VehicleModel.from_mujoco(model, "base")


def test_unknown_body_is_a_value_error():
    with pytest.raises(ValueError, match="no body named 'nope'"):
        VehicleModel.from_mujoco(compile_quadrotor(), "nope")


def test_a_single_thrust_actuator_is_not_enough():
    xml = """<mujoco><worldbody><body name="b"><freejoint/><geom size="0.1" mass="1"/>
    <site name="s"/></body></worldbody><actuator>
    <general site="s" gear="0 0 1 0 0 0" ctrlrange="0 30"/></actuator></mujoco>"""
    with pytest.raises(UnflyableModelError, match="roll torque, pitch torque, yaw torque"):
        VehicleModel.from_mujoco(mujoco.MjModel.from_xml_string(xml), "b")


@pytest.mark.parametrize("name", ["hexarotor", "nanoquad", "x2-style", "cf2-style"])
def test_built_in_and_published_style_wrench_matrices_match_mujoco(tmp_path, name):
    """The same check on the built-in models and the Menagerie-style test models (the x2 style
    places its rotors at two heights; the cf2 style has an explicit inertial and negative
    gears), each compiled alone with its root pose as published."""
    texts = {"x2-style": QUAD_X2, "cf2-style": NANO_FLYABLE}
    path = write(tmp_path, name, texts[name]) if name in texts else registry.resolve(name).path
    model, body = compile_vehicle(path)
    v = VehicleModel.from_mujoco(model, model.body(body).name)
    data = mujoco.MjData(model)
    adr = model.jnt_qposadr[model.body_jntadr[body]]
    data.qpos[adr : adr + 7] = [0, 0, 0, 1, 0, 0, 0]
    for column, actuator in enumerate(v.actuator_ids):
        unit = 0.5 * v.ctrl_max[column]
        data.ctrl[:] = 0.0
        data.ctrl[actuator] = unit
        mujoco.mj_forward(model, data)
        force, torque_origin = data.qfrc_actuator[:3] / unit, data.qfrc_actuator[3:6] / unit
        expected = np.concatenate([force, torque_origin - np.cross(v.r_com, force)])
        np.testing.assert_allclose(v.B[:, column], expected, rtol=1e-12, atol=1e-15)
