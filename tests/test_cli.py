"""The command line: runs, summaries, and clear errors for bad requests."""

import json

import pytest

from mjdmpc import runner, scenario
from mjdmpc.cli import main
from mjdmpc.experiments import bench
from tests.test_loop import REQUIRED


def test_run_writes_the_run_the_json_summary_and_plots(tmp_path, capsys):
    out = tmp_path / "out"
    js = tmp_path / "summary.json"
    rc = main(
        ["run", "paper-2", "--preset", "paper", "--out", str(out), "--json", str(js), "--quiet"]
    )
    assert rc == 0
    summary = json.loads(js.read_text())
    assert REQUIRED <= set(summary)
    assert summary["reached"] and summary["n"] == 2 and summary["preset"] == "paper"
    stem = "paper-2-distributed-paper-kinematic"
    for suffix in (".npz", ".json", "-trajectories.png", "-distances.png"):
        assert (out / f"{stem}{suffix}").exists()
    assert "paper-2 distributed (paper, kinematic): reached" in capsys.readouterr().out


def test_scenarios_lists_builtins_and_presets(capsys):
    assert main(["scenarios"]) == 0
    text = capsys.readouterr().out
    assert "paper-5" in text and "safe" in text and "(default)" in text


@pytest.mark.parametrize(
    "argv,message",
    [
        (["run", "paper-2", "--controller", "greedy"], "invalid choice: 'greedy'"),
        (["run", "paper-2", "--t-max", "-3"], "--t-max: expected a positive finite number"),
        (["run", "paper-2", "--t-max", "abc"], "--t-max: expected a number, got 'abc'"),
        (["run", "paper-2", "--bogus"], "unrecognized arguments: --bogus"),
        (["bench", "--max-n", "0"], "--max-n: expected an integer >= 1, got '0'"),
        (["run", "paper-2", "--solver", "magic"], "--solver: invalid choice: 'magic'"),
    ],
)
def test_bad_flags_exit_2_naming_the_flag(argv, message, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    assert message in capsys.readouterr().err


def test_unknown_scenario_and_bad_file(tmp_path, capsys):
    assert main(["run", "paper-9"]) == 2
    assert "unknown scenario 'paper-9'" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text("[[agents]]\nstart = [0, 0]\ngoal = [1, 1, 1]\n")
    assert main(["run", str(bad), "--out", str(tmp_path)]) == 2
    assert "agents[0].start: must be a list of 3 numbers, got [0, 0]" in capsys.readouterr().err


def test_unwritable_output_folder_fails_before_the_run(tmp_path, capsys):
    """A file where the folder should be (chmod does not stop root, so no permission test)."""
    target = tmp_path / "file"
    target.write_text("not a folder")
    assert main(["run", "paper-2", "--out", str(target / "sub")]) == 2
    assert "--out: cannot create the folder" in capsys.readouterr().err
    assert main(["run", "paper-2", "--out", str(tmp_path), "--json", "/nonexistent/x.json"]) == 2
    assert "--json: the folder of '/nonexistent/x.json' does not exist" in capsys.readouterr().err


def test_validate_prints_kinematic_and_mujoco_side_by_side(tmp_path, capsys):
    js = tmp_path / "v.json"
    argv = [
        "validate",
        "paper-2",
        "--t-max",
        "1",
        "--out",
        str(tmp_path),
        "--json",
        str(js),
        "--quiet",
        "--wind",
        "1,0,0",
    ]
    assert main(argv) == 1  # 1 s flies, but nobody arrives: the time limit's status
    text = capsys.readouterr().out
    assert "kinematic" in text and "mujoco + disturbances" in text and "max tilt" in text
    rows = json.loads(js.read_text())["rows"]
    assert [r["plant"] for r in rows] == ["kinematic", "mujoco", "mujoco"]
    assert rows[2]["plant_summary"]["uav_collision"] is False
    assert (tmp_path / "paper-2-distributed-validate.png").exists()


def test_disturbances_need_the_mujoco_plant(tmp_path, capsys):
    assert main(["run", "paper-2", "--wind", "1,0,0", "--out", str(tmp_path)]) == 2
    assert "disturbances need --plant mujoco" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["run", "paper-2", "--wind", "1,0"])
    assert "--wind: expected three finite numbers 'x,y,z', got '1,0'" in capsys.readouterr().err


def test_a_rendering_error_after_the_run_keeps_the_saved_run(tmp_path, capsys, monkeypatch):
    from mjdmpc.render import frames
    from mjdmpc.render.gl import RenderSetupError

    def broken(*args, **kwargs):
        raise RenderSetupError("the GL context was lost")

    monkeypatch.setattr(frames, "render_run", broken)
    argv = [
        "run",
        "paper-2",
        "--t-max",
        "1",
        "--out",
        str(tmp_path),
        "--quiet",
        "--video",
        str(tmp_path / "v.mp4"),
        "--size",
        "64x48",
    ]
    assert main(argv) == 2
    assert "the GL context was lost" in capsys.readouterr().err
    assert (tmp_path / "paper-2-distributed-safe-kinematic.npz").exists()


def test_a_bad_video_request_fails_before_the_run(tmp_path, capsys):
    argv = ["run", "paper-2", "--out", str(tmp_path), "--video", str(tmp_path / "v.avi")]
    assert main(argv) == 2
    assert ".avi" in capsys.readouterr().err
    assert not list(tmp_path.glob("*.npz"))


def test_bench_prints_table_II_form_and_swap_sizes(tmp_path, capsys):
    js = tmp_path / "b.json"
    argv = [
        "bench",
        "--t-max",
        "0.6",
        "--max-n",
        "2",
        "--out",
        str(tmp_path),
        "--json",
        str(js),
        "--quiet",
        "--in-process",
        "--load",
        "1",
    ]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "Table II form" in text and "n =    2 distributed" in text
    assert "beside 1 busy process" in text
    saved = json.loads(js.read_text())
    assert saved["settings"]["load"] == 1 and saved["settings"]["isolate"] is False
    rows = saved["rows"]
    assert {(r["family"], r["n"]) for r in rows} == {("paper", n) for n in (2, 3, 4, 5)} | {
        ("swap", 2)
    }
    assert all(r["steps"] == 3 for r in rows)
    assert (tmp_path / "bench-compute-time.png").exists()


def test_paper_tables_print_the_measured_beside_the_papers(tmp_path):
    from mjdmpc.experiments import paper

    rows = paper.run_all(["paper"], tmp_path, ns=(2,), progress=False)
    text = paper.format_tables(rows)
    assert "Table III" in text and "Table II" in text
    assert "paper    2 centralized" in text and "8.8" in text  # Table III's 2-UAV time
    assert "420 / 6800 / 12420 / 3530" in text  # Table II's centralized 2-UAV row, in ms
    assert (tmp_path / "compute-time-paper.png").exists()
    assert (tmp_path / "paper-2-distributed-paper-kinematic-trajectories.png").exists()


@pytest.mark.parametrize("solver", ["ipopt", "gauss-newton", "native"])
def test_run_takes_the_agents_solver(solver, tmp_path):
    argv = ["run", "paper-2", "--solver", solver, "--t-max", "1", "--quiet"]
    assert main(argv + ["--out", str(tmp_path), "--json", str(tmp_path / "s.json")]) == 1
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["steps"] == 5 and summary["outcome"] == "time-limit"


def test_the_centralized_mpc_refuses_the_agents_gauss_newton(tmp_path, capsys):
    argv = ["run", "paper-2", "--controller", "centralized", "--solver", "gauss-newton"]
    assert main(argv + ["--t-max", "1", "--quiet", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--solver gauss-newton: the centralized MPC solves with native" in err


def test_an_isolated_bench_run_is_the_same_run_in_a_process_of_its_own():
    req = runner.RunRequest(scenario.load("paper-2"), runner.ControllerKind.DISTRIBUTED, t_max=1.0)
    here, _ = bench._execute(req, 60.0, False)
    ballast = bytearray(400 * 2**20)  # this process's peak grows by 400 MiB ...
    ballast[::4096] = b"x" * len(ballast[::4096])  # (touched, so resident)
    alone, rss_alone = bench._run_isolated(req, 60.0, False)
    for key in ("outcome", "steps", "min_separation_m", "arrival_times_s"):
        assert alone[key] == here[key]
    assert 0 < rss_alone < bench.peak_rss_mib() - 300  # ... the isolated run's does not
    del ballast


def test_a_bench_run_that_fails_is_logged_and_the_others_kept(monkeypatch):
    real = bench._execute

    def fail(request, wall_limit_s, progress):
        if request.scenario.name == "paper-3":
            raise RuntimeError("the solver went away")
        return real(request, wall_limit_s, progress)

    monkeypatch.setattr(bench, "_execute", fail)
    settings = bench.BenchSettings(t_max=0.4, swap_sizes=(), isolate=False)
    lines = []
    rows = bench.run(settings, progress=False, log=lines.append)
    assert sorted({r["n"] for r in rows}) == [2, 4, 5]
    assert (
        sum("paper-3" in line and "RuntimeError: the solver went away" in line for line in lines)
        == 2
    )


def test_bench_settings_name_a_bad_isolate():
    with pytest.raises(ValueError, match="BenchSettings.isolate must be True or False, got 1"):
        bench.BenchSettings(isolate=1)
