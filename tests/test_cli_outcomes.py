"""What a script or a user at the terminal gets back: exit status, interruption with the run
kept, pre-run checks, file names that never collide, and errors that name the field."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from controllers.solvers.nlp import Solver
from mjdmpc import cli, interrupt, preflight, presets, runner, scenario
from mjdmpc.cli import main
from mjdmpc.loop import Outcome, run_closed_loop
from mjdmpc.scenario import ScenarioError, paper_scenario
from mjdmpc.sim.mujoco_plant import Disturbances
from mjdmpc.sim.plant import KinematicPlant


def _write(tmp_path, text, name="s.toml"):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


AGENT = "[[agents]]\nstart = {start}\ngoal = {goal}\n"


def test_exit_status_is_0_settled_1_time_limit_2_usage(tmp_path, capsys):
    out = str(tmp_path)
    assert main(["run", "paper-2", "--quiet", "--out", out]) == 0
    assert main(["run", "paper-2", "--quiet", "--out", out, "--t-max", "3"]) == 1
    assert "outcome time-limit" in capsys.readouterr().out
    assert main(["run", "no-such-scenario", "--quiet", "--out", out]) == 2


def test_the_saved_line_lists_every_file_written(tmp_path, capsys):
    js = tmp_path / "copy.json"
    assert main(["run", "paper-2", "--quiet", "--out", str(tmp_path), "--json", str(js)]) == 0
    line = [x for x in capsys.readouterr().out.splitlines() if x.startswith("saved ")][0]
    listed = line.removeprefix("saved ").split(", ")
    stem = tmp_path / "paper-2-distributed-safe-kinematic"
    expected = [f"{stem}{s}" for s in (".npz", ".json", "-trajectories.png", "-distances.png")]
    assert listed == expected + [str(js)]
    assert all(os.path.exists(p) for p in listed)


class _SignalAt:
    """An observer that sends the process a signal at one step (as a user or supervisor
    would, in the middle of a run)."""

    def __init__(self, signum: int, step: int):
        self.signum, self.step, self.count = signum, step, 0

    def on_step(self, t, state, step):
        self.count += 1
        if self.count == self.step:
            os.kill(os.getpid(), self.signum)

    def summary(self):
        return {"handshakes": None}

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return None


@pytest.mark.parametrize("signum,status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_ends_the_run_after_the_step_and_saves_it(
    signum, status, tmp_path, capsys, monkeypatch
):
    observer = _SignalAt(signum, step=5)
    monkeypatch.setattr(cli.stream, "observer_from_args", lambda args, n: observer)
    assert main(["run", "paper-3", "--quiet", "--out", str(tmp_path)]) == status
    summary = json.loads((tmp_path / "paper-3-distributed-safe-kinematic.json").read_text())
    assert summary["outcome"] == "interrupted" and summary["mavlink_stream"] == {"handshakes": None}
    assert summary["steps"] == 5  # the step in progress finished, no other began
    assert (tmp_path / "paper-3-distributed-safe-kinematic-trajectories.png").exists()
    assert "outcome interrupted" in capsys.readouterr().out
    assert signal.getsignal(signum) is not observer  # handlers restored after the run


def test_a_second_interrupt_still_keeps_the_record():
    scn = paper_scenario(2)
    p = presets.get("safe")
    params, limits = p.params_for("distributed"), p.limits
    from controllers.mpc.distributed import DistributedMPC

    class Impatient:
        def __init__(self):
            self.count = 0

        def on_step(self, t, state, step):
            self.count += 1
            if self.count == 3:
                raise KeyboardInterrupt

    rec, outcome, error = run_closed_loop(
        DistributedMPC(scn.goals, params, limits),
        KinematicPlant(scn.initial_state(), params.T_c),
        scn.goals,
        observers=[Impatient()],
    )
    assert outcome is Outcome.INTERRUPTED and error is None
    assert len(rec.arrays()["step_time_s"]) == 2


def test_stop_request_restores_the_handlers_and_reports_the_signal():
    before = signal.getsignal(signal.SIGTERM)
    with interrupt.StopRequest() as stop:
        assert signal.getsignal(signal.SIGTERM) is not before
        os.kill(os.getpid(), signal.SIGTERM)
        deadline = time.monotonic() + 5
        while not stop.is_set() and time.monotonic() < deadline:
            time.sleep(0.01)
        assert stop.is_set() and stop.exit_status == 143
    assert signal.getsignal(signal.SIGTERM) is before


def test_ctrl_c_in_a_terminal_run_prints_no_traceback(tmp_path):
    """The real thing: Ctrl-C to ``python -m mjdmpc run`` in the middle of a long run."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "mjdmpc", "run", "swap-40", "--out", str(tmp_path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        seen = ""
        deadline = time.monotonic() + 120
        while "step" not in seen and time.monotonic() < deadline:  # the progress bar is up
            seen += proc.stderr.read(1)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    assert "outcome interrupted" in out
    summary = json.loads((tmp_path / "swap-40-distributed-safe-kinematic.json").read_text())
    assert summary["outcome"] == "interrupted" and summary["steps"] >= 1


def test_no_vehicle_answering_is_a_clear_error_within_the_connect_timeout(tmp_path, capsys):
    t0 = time.monotonic()
    url = "udpout:127.0.0.1:9"  # the discard port: nothing answers
    argv = ["run", "paper-2", "--plant", f"mavlink:{url}", "--connect-timeout", "1"]
    assert main(argv + ["--quiet", "--out", str(tmp_path)]) == 1
    assert time.monotonic() - t0 < 30
    err = capsys.readouterr().err
    assert f"on {url!r} within 1.0 s" in err and "concatenate" not in err


def test_file_names_carry_the_solver_and_the_disturbances():
    scn = paper_scenario(2)
    base = runner.RunRequest(scn)
    ipopt = runner.RunRequest(scn, solver=Solver.IPOPT)
    windy = runner.RunRequest(scn, plant="mujoco", disturbances=Disturbances(wind=(2, 0, 0)))
    gusty = runner.RunRequest(scn, plant="mujoco", disturbances=Disturbances(gust_std=0.5))
    reseeded = runner.RunRequest(
        scn, plant="mujoco", disturbances=Disturbances(gust_std=0.5), seed=1
    )
    margin = runner.RunRequest(scn, d_margin=0.6)
    stems = [r.stem for r in (base, ipopt, windy, gusty, reseeded, margin)]
    assert stems[0] == "paper-2-distributed-safe-kinematic"
    assert stems[1] == "paper-2-distributed-safe-kinematic-ipopt"
    assert stems[2].startswith("paper-2-distributed-safe-mujoco-disturbed-")
    assert stems[5] == "paper-2-distributed-safe-kinematic-margin-0.6"
    assert len(set(stems)) == len(stems)


def test_d_margin_replaces_the_presets_and_a_margin_below_the_right_hand_offset_is_refused(
    tmp_path, capsys
):
    params, _ = runner.RunRequest(paper_scenario(2), d_margin=0.6).parameters()
    assert params.D_margin == 0.6 and params.D_eff == pytest.approx(2.6)
    assert main(["run", "paper-2", "--d-margin", "0.1", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--d-margin 0.1" in err and "right_hand" in err
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize(
    "name", ["x/../../y", "../up", "/abs", ".hidden", "a b", "-flag", "x" * 101, "é"]
)
def test_a_scenario_name_must_be_a_plain_file_stem(name, tmp_path):
    path = _write(
        tmp_path, f"name = {json.dumps(name)}\n" + AGENT.format(start=[0, 0, 0], goal=[5, 0, 0])
    )
    with pytest.raises(ScenarioError, match=r"name: must be a plain file-name stem"):
        scenario.load_file(path)


def test_a_name_from_the_file_stem_is_made_plain(tmp_path):
    path = _write(tmp_path, AGENT.format(start=[0, 0, 0], goal=[5, 0, 0]), "my run (2).toml")
    assert scenario.load_file(path).name == "my-run--2-"


def test_a_traversing_name_writes_nothing_outside_the_output_folder(tmp_path, capsys):
    out = tmp_path / "a" / "b" / "out"
    path = _write(tmp_path, 'name = "x/../../y"\n' + AGENT.format(start=[0, 0, 0], goal=[5, 0, 0]))
    assert main(["run", path, "--quiet", "--out", str(out)]) == 2
    assert "name: must be a plain file-name stem" in capsys.readouterr().err
    assert not (tmp_path / "a" / "y-distributed-safe-kinematic.npz").exists()


def test_coordinates_out_of_range_are_refused_before_numpy_overflows(tmp_path, capsys):
    path = _write(tmp_path, AGENT.format(start=[0, 0, 0], goal=[1e308, 0, 0]))
    assert main(["run", path, "--quiet", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "agents[0].goal: coordinates must lie within +-100000 m, got [1e+308, 0, 0]" in err


@pytest.mark.parametrize(
    "goal2,what", [([5, 0, 0], "the same goal as"), ([5, 1.5, 0], "a goal 1.5 m from that of")]
)
def test_goals_closer_than_D_are_an_error(goal2, what, tmp_path, capsys):
    text = AGENT.format(start=[0, 0, 0], goal=[5, 0, 0]) + AGENT.format(
        start=[10, 0, 0], goal=goal2
    )
    assert main(["run", _write(tmp_path, text), "--quiet", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert f"agents[1].goal: UAV 2 has {what} UAV 1" in err and "closer than D = 2.0 m" in err


def test_a_goal_out_of_reach_in_the_time_limit_is_a_warning(tmp_path, caplog):
    text = AGENT.format(start=[0, 0, 0], goal=[100, 0, 0])
    argv = ["run", _write(tmp_path, text), "--quiet", "--out", str(tmp_path), "--t-max", "4"]
    assert main(argv) == 1
    assert "UAV 1's goal is 100.0 m away" in caplog.text and "--t-max" in caplog.text


def test_the_reach_bound_is_a_lower_bound_of_every_flight():
    # 20 m along x, arrival 0.5 m short, at 2.5 m/s after 2 s at 1.25 m/s^2, in steps of
    # 0.2 s: 19.5/2.5 + 1 - 0.1 s
    t = preflight.min_flight_time(np.array([[20.0, 0, 0], [1.0, 0, 0]]), 2.5, 1.25, 0.2)
    assert t == pytest.approx([8.7, np.sqrt(2 * 0.5 / 1.25) - 0.1])
    # every paper case flies 20 m per axis: no run may beat the bound (Table III: >= 8.8 s)
    p = presets.get("paper")
    run = runner.execute(runner.RunRequest(paper_scenario(2), preset="paper"), progress=False)
    flight = run.summary()["flight_time_s"]
    bound = preflight.min_flight_time(np.array([[20.0, 20, 20]]), p.limits.v_max, 1.25, 0.2)[0]
    assert bound <= flight < bound + 0.5


def test_the_per_second_rate_reading_warns_of_the_overshoot(tmp_path, caplog):
    text = '[limits]\nrate_reading = "per-second"\n' + AGENT.format(
        start=[0, 0, 0], goal=[20, 0, 0]
    )
    argv = ["run", _write(tmp_path, text), "--quiet", "--out", str(tmp_path), "--t-max", "1"]
    main(argv)
    assert "needs 12.5 m to stop from v_max = 2.5 m/s" in caplog.text


def test_a_mujoco_start_below_the_ground_is_an_error(tmp_path, capsys):
    path = _write(tmp_path, AGENT.format(start=[0, 0, -1], goal=[5, 0, 3]))
    assert main(["run", path, "--plant", "mujoco", "--quiet", "--out", str(tmp_path)]) == 2
    assert "UAV 1's start z = -1 m is below the ground" in capsys.readouterr().err


def test_validate_help_names_only_its_own_flags(capsys):
    with pytest.raises(SystemExit):
        main(["validate", "--help"])
    text = capsys.readouterr().out
    assert "--plant" not in text and "motor_tau" not in text and "--motor-lag" in text
    assert "exit status" in text


def test_a_dotted_scenario_name_keeps_its_whole_name_in_every_file(tmp_path):
    text = 'name = "cross.v2"\n' + AGENT.format(start=[0, 0, 0], goal=[5, 0, 0])
    assert main(["run", _write(tmp_path, text), "--quiet", "--out", str(tmp_path)]) == 0
    stem = "cross.v2-distributed-safe-kinematic"
    for suffix in (".npz", ".json", "-trajectories.png", "-distances.png"):
        assert (tmp_path / f"{stem}{suffix}").exists(), suffix
