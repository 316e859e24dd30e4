"""mjdmpc campaign: engines agree, a killed campaign resumes, usage errors come before any run,
the compiled solvers build once when many processes need them at once."""

from __future__ import annotations

import json
import multiprocessing
import os
import shlex
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mjdmpc import cli
from mjdmpc.experiments.campaign import report, spec, store
from mjdmpc.experiments.campaign.summary import summarize

FIGURES = ("outcome", "reached", "flight_time_s", "min_separation_m", "steps", "iterations_mean")
"""What must agree between engines, to the digit (kinematic plant; not the compute times)."""


def _campaign(tmp_path: Path, *argv: str) -> tuple[int, dict]:
    out = tmp_path / "out"
    status = cli.main(
        ["campaign", *argv, "--out", str(out), "--json", str(tmp_path / "c.json"), "--quiet"]
    )
    return status, json.loads((tmp_path / "c.json").read_text())


def test_local_and_ray_give_the_same_rows(tmp_path):
    pytest.importorskip("ray", reason="ray is not installed (pip install -e '.[test]' has it)")
    argv = ("random-3", "random-6", "--seeds", "3", "--workers", "2")
    s_local, local = _campaign(tmp_path / "local", *argv)
    s_ray, ray = _campaign(tmp_path / "ray", *argv, "--engine", "ray")
    assert (s_local, s_ray) == (0, 0)
    assert len(local["rows"]) == len(ray["rows"]) == 6
    assert [r["key"] for r in local["rows"]] == [r["key"] for r in ray["rows"]]
    for a, b in zip(local["rows"], ray["rows"], strict=True):
        assert {f: a[f] for f in FIGURES} == {f: b[f] for f in FIGURES}, a["key"]
    assert (local["engine"]["name"], ray["engine"]["name"]) == ("local", "ray")
    assert local["summary"]["runs"] == local["summary"]["arrived"] == 6


def test_a_row_is_reproduced_by_its_command(tmp_path):
    status, data = _campaign(tmp_path, "random-3", "--seeds", "1")
    row = data["rows"][0]
    assert status == 0 and row["command"].startswith("mjdmpc run random-3-s1 ")
    argv = shlex.split(row["command"])[1:] + ["--out", str(tmp_path / "one"), "--quiet"]
    argv += ["--json", str(tmp_path / "one.json")]
    assert cli.main(argv) == 0
    alone = json.loads((tmp_path / "one.json").read_text())
    assert {f: alone[f] for f in FIGURES} == {f: row[f] for f in FIGURES}


def _lines(path: Path) -> list[dict]:
    return [json.loads(x) for x in path.read_text().splitlines() if x.strip()]


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_a_killed_campaign_resumes_with_the_missing_runs(tmp_path, sig):
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "mjdmpc", "campaign", "random-2", "--seeds", "6"]
    argv += ["--workers", "1", "--out", str(out), "--quiet"]
    results = out / store.FILE_NAME
    err_path = tmp_path / "stderr.txt"
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=err_path.open("w"))
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        if results.exists() and len(_lines(results)) >= 2:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the campaign ended before it could be killed"
    proc.send_signal(sig)
    proc.wait(timeout=60)
    assert proc.returncode == (143 if sig == signal.SIGTERM else -signal.SIGKILL), (
        err_path.read_text()
    )
    kept = _lines(results)
    assert 2 <= len(kept) < 6 and all(r["outcome"] == "settled" for r in kept)
    done = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    rows = _lines(results)
    assert len(rows) == 6 and len({r["key"] for r in rows}) == 6  # each run once
    assert rows[: len(kept)] == kept  # the finished ones were not flown again
    assert f"{6 - len(kept)} new runs" in done.stdout and f"{len(kept)} already" in done.stdout


SOURCE = "int probe_answer(void) { return 42; }\n"


def _load_probe(cache: str) -> int:
    os.environ["MJDMPC_CACHE"] = cache
    from controllers.solvers import native

    return native.load("probe", SOURCE).probe_answer()


@pytest.fixture
def counting_cc(tmp_path, monkeypatch):
    """A compiler that logs each build to a file and takes its time (0.5 s) about it."""
    from controllers.solvers.native import compiler

    real = compiler()[0]
    log = tmp_path / "cc.log"
    wrapper = tmp_path / "cc"
    wrapper.write_text(
        "#!/bin/sh\n"
        f'case "$1" in --version) exec {real} --version;; esac\n'
        f'echo build >> {log}\nsleep 0.5\nexec {real} "$@"\n'
    )
    wrapper.chmod(wrapper.stat().st_mode | stat.S_IEXEC)
    monkeypatch.setenv("CC", str(wrapper))
    return log


def test_concurrent_first_use_builds_once(tmp_path, counting_cc):
    spawn = multiprocessing.get_context("spawn")
    with spawn.Pool(1) as pool:  # one build alone: how many compiler calls a build makes
        assert pool.apply(_load_probe, (str(tmp_path / "alone"),)) == 42
    per_build = len(counting_cc.read_text().splitlines())
    counting_cc.write_text("")
    cache = tmp_path / "shared"
    with spawn.Pool(8) as pool:
        answers = pool.map(_load_probe, [str(cache)] * 8, chunksize=1)
    assert answers == [42] * 8
    assert len(counting_cc.read_text().splitlines()) == per_build  # built once
    assert len(list(cache.glob("probe-*.so"))) == 1
    assert not [p for p in cache.iterdir() if p.is_dir()]  # no build folder left behind


@pytest.mark.parametrize(
    "argv, field, value",
    [
        (["nosuch-7"], "scenarios", "nosuch-7"),
        (["random-3", "--controller", "fast"], "--controller", "fast"),
        (["random-3", "--preset", "safe,bold"], "--preset", "bold"),
        (["random-3", "--plant", "mavlink:udpout:127.0.0.1:1"], "--plant", "mavlink"),
        (["random-3", "--seeds", "0"], "--seeds", "0"),
        (["random-3", "--wind", "1,2"], "--wind", "1,2"),
        (["random-3", "--max-n", "fast=3"], "--max-n", "fast"),
        (["random-3", "--engine", "spark"], "--engine", "spark"),
        (["random-3", "--workers", "0"], "--workers", "0"),
        (["random-3", "--engine", "ray", "--address", "127.0.0.1:1"], "--address", "127.0.0.1:1"),
    ],
)
def test_usage_errors_come_before_any_run(tmp_path, capsys, argv, field, value):
    out = tmp_path / "out"
    assert cli.main(["campaign", *argv, "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and field in err and value in err, err
    assert not (out / store.FILE_NAME).exists()


def test_a_bad_campaign_file_names_the_field(tmp_path, capsys):
    study = tmp_path / "study.toml"
    study.write_text('scenarios = ["paper-2"]\n[[group]]\ncontroller = "fast"\n')
    assert cli.main(["campaign", str(study), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "group[0].controller" in err and "'fast'" in err


def test_a_campaign_file_expands_groups_sweeps_and_perturbations(tmp_path):
    study = tmp_path / "study.toml"
    study.write_text(
        'scenarios = ["paper-2", "paper-3"]\nt_max = 40.0\nseeds = 3\n'
        '[[group]]\npreset = ["paper", "safe"]\nmpc = {w_i = [1.0, 0.5]}\n'
        '[[group]]\ncontroller = ["centralized", "distributed"]\nstart_std_m = [0.0, 0.05]\n'
        '[[group]]\nscenarios = ["random-12"]\nplant = ["kinematic", "mujoco"]\n'
        'wind = ["none", [3.0, 0.0, 0.0]]\nmax_n = {mujoco = 10}\n'
    )
    campaign = spec.load_file(study)
    tasks = spec.tasks(campaign, tmp_path / "folder")
    # 2 scenarios x 2 presets x 2 w_i; 2 scenarios x 2 controllers x (1 + 3 seeds); 3 kinematic
    assert len(tasks) == 8 + 16 + 3
    assert len({t.key for t in tasks}) == len(tasks)
    swept = [t for t in tasks if "w_i-0.5" in t.scenario]
    assert len(swept) == 4 and all(Path(t.scenario).is_file() for t in swept)
    assert f"mjdmpc run {swept[0].scenario} " in swept[0].command()
    moved = [t for t in tasks if "start5cm-s" in t.scenario]
    assert len(moved) == 12
    assert {t.plant for t in tasks if t.n == 12} == {"kinematic"}  # MuJoCo capped at 10 UAVs


def test_the_report_lists_each_failure_with_its_command(tmp_path):
    def row(key, outcome, reached, sep, error=None):
        return {"key": key, "scenario": key, "n": 3, "controller": "distributed",
                "preset": "paper", "plant": "kinematic", "outcome": outcome, "error": error,
                "reached": reached, "flight_time_s": 9.0 if reached else None,
                "min_separation_m": sep, "D_m": 2.0, "command": f"mjdmpc run {key}",
                "task": {}}  # fmt: skip

    rows = [
        row("ok", "settled", True, 2.5),
        row("close", "settled", True, 0.4),
        row("late", "time-limit", False, 2.2),
        row("broke", "failed", False, None, "SingularPitchError: pitch at 90 deg"),
    ]
    summary = summarize(rows)
    assert (summary["runs"], summary["arrived"], summary["below_D"], summary["failures"]) == (
        4,
        2,
        1,
        3,
    )
    assert summary["min_separation_m"]["min"] == 0.4 and summary["min_separation_m"]["count"] == 3
    paths = report.write(tmp_path, rows, summary, "mjdmpc campaign x", "")
    text = paths[0].read_text()
    for cat, key in (
        ("arrived, below D (1)", "close"),
        ("not arrived (time-limit) (1)", "late"),
        ("failed: SingularPitchError (1)", "broke"),
    ):
        assert f"### {cat}" in text and f"`mjdmpc run {key}`" in text
    assert "`mjdmpc run ok`" not in text.split("## Failures")[1]
    assert all(p.stat().st_size > 0 for p in paths)


def test_runs_that_do_not_arrive_are_reported_and_exit_1(tmp_path):
    status, data = _campaign(tmp_path, "random-2", "--seeds", "2", "--t-max", "1")
    assert status == 1
    assert [r["outcome"] for r in data["rows"]] == ["time-limit", "time-limit"]
    assert data["summary"]["failures"] == 2 and data["summary"]["arrived"] == 0
    text = (tmp_path / "out" / "report.md").read_text()
    assert "### not arrived (time-limit) (2)" in text
    assert all(f"`{r['command']}`" in text for r in data["rows"])
