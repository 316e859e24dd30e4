"""Built-in scenarios and the TOML scenario file: every kind of fault gets its message."""

import numpy as np
import pytest

from mjdmpc import scenario
from mjdmpc.scenario import ScenarioError

GOOD = """
name = "crossing"
[mpc]
N_p = 5
D = 2.5
[limits]
v_max = 2.0
rate_reading = "per-second"
[[agents]]
start = [0, 0, 0]
goal = [10, 0, 5]
attitude = [0, 0, 0.5]
[[agents]]
start = [10, 0, 0]
goal = [10, 0, 0]
"""


def write(tmp_path, text, name="s.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_paper_scenarios_are_the_cube_diagonals_and_the_centre_column():
    s = scenario.load("paper-5")
    assert s.n == 5
    np.testing.assert_array_equal(s.starts[3], [0, 20, 0])
    np.testing.assert_array_equal(s.goals[3], [20, 0, 20])  # the text's typo corrected
    for i in range(4):  # diagonals of the cube: every coordinate changes by 20
        np.testing.assert_array_equal(np.abs(s.goals[i] - s.starts[i]), [20, 20, 20])
    np.testing.assert_array_equal(s.goals[4] - s.starts[4], [0, 0, 20])
    for n in range(2, 6):
        assert scenario.load(f"paper-{n}").n == n


def test_a_good_file_loads_with_its_overrides(tmp_path):
    s = scenario.load(write(tmp_path, GOOD))
    assert s.name == "crossing" and s.n == 2
    assert s.mpc_overrides == {"N_p": 5, "D": 2.5}
    assert s.limit_overrides["v_max"] == 2.0
    np.testing.assert_array_equal(s.attitudes[0], [0, 0, 0.5])
    np.testing.assert_array_equal(s.attitudes[1], [0, 0, 0])


def test_a_start_equal_to_its_goal_is_allowed(tmp_path):
    s = scenario.load(write(tmp_path, GOOD))
    np.testing.assert_array_equal(s.starts[1], s.goals[1])


@pytest.mark.parametrize(
    "text,field,value",
    [
        ("[[agents]]\nstart = [0, 0]\ngoal = [1, 1, 1]", "agents[0].start", "[0, 0]"),
        ("[[agents]]\nstart = [0, 0, 0, 0]\ngoal = [1, 1, 1]", "agents[0].start", "[0, 0, 0, 0]"),
        ('[[agents]]\nstart = [0, 0, "a"]\ngoal = [1, 1, 1]', "agents[0].start", "'a'"),
        ("[[agents]]\nstart = [0, 0, 0]\ngoal = [1, nan, 1]", "agents[0].goal", "nan"),
        ("[[agents]]\nstart = [0, 0, 0]\ngoal = [1, 1, inf]", "agents[0].goal", "inf"),
        (
            "[[agents]]\nstart = [0, 0, 0]\ngoal = [1, 1, 1]\nattitude = [0, true, 0]",
            "agents[0].attitude",
            "True",
        ),
        ('[[agents]]\nstart = [0, 0, 0]\ngoal = "far"', "agents[0].goal", "'far'"),
        ("[[agents]]\nstart = [0, 0, 0]", "agents[0].goal", "missing"),
    ],
)
def test_wrong_types_lengths_and_non_finite_values(tmp_path, text, field, value):
    path = write(tmp_path, text)
    with pytest.raises(ScenarioError) as e:
        scenario.load(path)
    msg = str(e.value)
    assert str(path) in msg and field in msg and value in msg


@pytest.mark.parametrize(
    "text,field",
    [
        ('colour = "red"\n[[agents]]\nstart = [0, 0, 0]\ngoal = [1, 1, 1]', "colour"),
        ("[[agents]]\nstart = [0, 0, 0]\ngoal = [1, 1, 1]\nspeed = 3", "agents[0].speed"),
        ("[mpc]\nN_q = 3\n[[agents]]\nstart = [0, 0, 0]\ngoal = [1, 1, 1]", "mpc.N_q"),
        ("[limits]\nvmax = 3\n[[agents]]\nstart = [0, 0, 0]\ngoal = [1, 1, 1]", "limits.vmax"),
    ],
)
def test_unknown_keys(tmp_path, text, field):
    with pytest.raises(ScenarioError) as e:
        scenario.load(write(tmp_path, text))
    assert f"s.toml: {field}: unknown" in str(e.value)


@pytest.mark.parametrize("text", ['name = "x"', "agents = []"])
def test_no_agents(tmp_path, text):
    with pytest.raises(ScenarioError, match="agents: no agents"):
        scenario.load(write(tmp_path, text))


def test_two_starts_closer_than_D(tmp_path):
    text = (
        "[[agents]]\nstart = [0, 0, 0]\ngoal = [9, 9, 9]\n"
        "[[agents]]\nstart = [1.5, 0, 0]\ngoal = [0, 9, 9]"
    )
    with pytest.raises(
        ScenarioError,
        match=r"agents\[1\]\.start: \[1.5, 0.0, 0.0\] is 1.5 m "
        r"from agents\[0\]\.start .* closer than D = 2",
    ):
        scenario.load(write(tmp_path, text))


def test_closer_than_an_overridden_D(tmp_path):
    text = (
        "[mpc]\nD = 4.0\n[[agents]]\nstart = [0, 0, 0]\ngoal = [9, 9, 9]\n"
        "[[agents]]\nstart = [3, 0, 0]\ngoal = [0, 9, 9]"
    )
    with pytest.raises(ScenarioError, match="closer than D = 4.0"):
        scenario.load(write(tmp_path, text))


@pytest.mark.parametrize(
    "section,text,match",
    [
        ("mpc", "N_p = 2.5", r"mpc\.N_p: must be an integer, got 2.5"),
        ("mpc", "w_x = -1", r"mpc: MPCParameters\.w_x must be >= 0, got -1"),
        ("mpc", "D = nan", r"mpc\.D: must be finite, got nan"),
        ("limits", 'rate_reading = "per-hour"', r"limits\.rate_reading: must be one of"),
        ("limits", "v_max = 0", r"limits: VehicleLimits\.v_max must be > 0, got 0"),
    ],
)
def test_bad_parameter_overrides(tmp_path, section, text, match):
    body = f"[{section}]\n{text}\n[[agents]]\nstart = [0, 0, 0]\ngoal = [1, 1, 1]"
    with pytest.raises(ScenarioError, match=match):
        scenario.load(write(tmp_path, body))


def test_not_toml_and_missing_file(tmp_path):
    with pytest.raises(ScenarioError, match="not valid TOML"):
        scenario.load(write(tmp_path, "[[agents]\nstart = "))
    with pytest.raises(ScenarioError, match="cannot read"):
        scenario.load(tmp_path / "absent.toml")
    with pytest.raises(ScenarioError, match="unknown scenario 'paper-9'"):
        scenario.load("paper-9")


def test_singular_initial_pitch(tmp_path):
    text = "[[agents]]\nstart = [0, 0, 0]\ngoal = [1, 1, 1]\nattitude = [0, 1.5707963, 0]"
    with pytest.raises(ScenarioError, match=r"agents\[0\]\.attitude: pitch"):
        scenario.load(write(tmp_path, text))


TWO_AGENTS = """
[[agents]]
start = [0.0, 0.0, 0.0]
goal = [5.0, 0.0, 5.0]
{first}
[[agents]]
start = [10.0, 0.0, 0.0]
goal = [0.0, 5.0, 5.0]
{second}
"""


def test_vehicle_keys_top_level_and_per_agent(tmp_path):
    model = tmp_path / "models" / "mine.xml"
    model.parent.mkdir()
    model.write_text("<mujoco/>")  # only its existence is checked here
    path = tmp_path / "fleet.toml"
    path.write_text(
        'vehicle = "hexarotor"\n'
        + TWO_AGENTS.format(first='vehicle = "models/mine.xml"', second="")
    )
    scn = scenario.load(path)
    assert scn.vehicles == (str(model.resolve()), "hexarotor")
    path.write_text(TWO_AGENTS.format(first="", second=""))
    assert scenario.load(path).vehicles == ()
    path.write_text(TWO_AGENTS.format(first="", second='vehicle = "nanoquad"'))
    assert scenario.load(path).vehicles == ("quadrotor", "nanoquad")


@pytest.mark.parametrize(
    ("line", "field", "match"),
    [
        ('vehicle = "nope.xml"', "vehicle", r"'nope.xml' is not a built-in vehicle .*looked for"),
        ("vehicle = 3", "vehicle", "must be a built-in vehicle name or an MJCF path"),
    ],
)
def test_bad_vehicle_keys(tmp_path, line, field, match):
    path = tmp_path / "bad.toml"
    path.write_text(line + "\n" + TWO_AGENTS.format(first="", second=""))
    with pytest.raises(ScenarioError, match=rf"bad.toml: {field}: {match}"):
        scenario.load(path)
