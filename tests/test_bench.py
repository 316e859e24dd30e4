"""mjdmpc bench: loaded runs beside busy processes that always stop, the limits of large sizes."""

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from mjdmpc.experiments import bench


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    with open(f"/proc/{pid}/stat") as f:  # a zombie waiting for its parent counts as gone
        return f.read().split(")")[-1].split()[0] == "Z"


def test_busy_processes_run_for_the_block_and_stop_when_it_raises():
    with pytest.raises(KeyboardInterrupt):
        with bench.busy_processes(2) as procs:
            assert len(procs) == 2 and all(p.poll() is None for p in procs)
            raise KeyboardInterrupt  # as Ctrl-C would
    assert all(p.poll() is not None for p in procs)


def test_busy_processes_stop_by_themselves_when_their_parent_is_killed(tmp_path):
    pids = tmp_path / "pids"
    parent = subprocess.Popen(
        [
            sys.executable,
            "-c",
            textwrap.dedent(f"""
                import time
                from mjdmpc.experiments import bench
                with bench.busy_processes(2) as procs:
                    open({str(pids)!r}, "w").write(" ".join(str(p.pid) for p in procs))
                    time.sleep(60)
            """),
        ]
    )
    try:
        deadline = time.monotonic() + 30
        while not (pids.exists() and pids.read_text()) and time.monotonic() < deadline:
            time.sleep(0.05)
        burners = [int(p) for p in pids.read_text().split()]
        parent.send_signal(signal.SIGKILL)
        parent.wait()
        deadline = time.monotonic() + 10
        while not all(_gone(p) for p in burners) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert all(_gone(p) for p in burners)
    finally:
        parent.kill()


def test_a_loaded_bench_gives_every_row_its_ratio_to_the_quiet_run():
    settings = bench.BenchSettings(
        t_max=0.4, swap_sizes=(("distributed", (2, 5)),), isolate=False, load=1, paper_sizes=()
    )
    rows = bench.run(settings, progress=False, log=lambda line: None)
    cases = {(r["family"], r["n"], r["controller"]) for r in rows}
    assert sorted(r["load"] for r in rows) == [0] * len(cases) + [1] * len(cases)
    report = bench.format_report(rows).splitlines()
    loaded = [line for line in report if "[load 1: " in line]
    assert len(loaded) == len(cases)
    assert all(line.endswith("x quiet]") for line in loaded)


def test_large_swap_sizes_get_longer_limits():
    settings = bench.BenchSettings(wall_limit_s=60.0, t_max=40.0)
    assert settings.limits("paper", 5) == (60.0, 40.0)
    assert settings.limits("swap", 100) == (60.0, 40.0)
    wall, t_max = settings.limits("swap", 1000)
    assert wall == 600.0
    assert t_max == pytest.approx(40.0 * 2**0.5)  # swap-1000 flies about 42 s
    assert 1000 in dict(bench.SWAP_SIZES)["distributed"]


@pytest.mark.parametrize("load", [-1, 1.5, True])
def test_bench_settings_name_a_bad_load(load):
    with pytest.raises(ValueError, match="BenchSettings.load"):
        bench.BenchSettings(load=load)
