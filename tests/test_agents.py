"""Agent processes over Zenoh (mjdmpc.agents): equality with the in-process run, faults, stale
neighbours, errors, separate launch. Everything on 127.0.0.1, every process ended."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import random
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from mjdmpc import runner, scenario
from mjdmpc.agents import codec, faults, stale, transport
from mjdmpc.agents.mailbox import Mailbox
from mjdmpc.agents.proxy import AgentCrashed, AgentsNotReady, ProcessAgents
from mjdmpc.agents.settings import Clock, Launch, TeamSettings

T_C = 0.2


def free_port_block(size: int) -> int:
    """A base port with ``size`` free TCP ports above it on 127.0.0.1, below the ephemeral
    range (where the mesh's own outgoing connections take their ports)."""
    rng = random.Random(os.getpid() ^ time.monotonic_ns())
    for _ in range(200):
        base = rng.randrange(20000, 32000 - size)
        socks = []
        try:
            for p in range(base, base + size):
                t = socket.socket()
                socks.append(t)
                t.bind(("127.0.0.1", p))
            return base
        except OSError:
            continue
        finally:
            for t in socks:
                t.close()
    raise RuntimeError("no free block of ports")


def team(name: str, n: int, **kw) -> TeamSettings:
    return TeamSettings(name, "safe", port=free_port_block(n + 2), startup_timeout_s=60.0, **kw)


def fly(name: str, agents=None, t_max: float = 40.0) -> runner.loop.Run:
    req = runner.RunRequest(scenario.load(name), t_max=t_max, agents=agents)
    return runner.execute(req, progress=False)


def ended(launcher: ProcessAgents) -> bool:
    procs = launcher.controller.processes.procs.values()
    return all(p.poll() is not None for p in procs)


# -- pieces ----------------------------------------------------------------------------------


def test_codec_round_trip_is_exact():
    x = np.random.default_rng(1).normal(size=(8, 3))
    msg = codec.Prediction(2, 5, 1, x, 0.123456789, False)
    back = codec.Prediction.from_bytes(msg.to_bytes())
    assert np.array_equal(back.positions, x) and back.K == msg.K and back.sender == 2
    with pytest.raises(codec.CodecError):
        codec.Prediction.from_bytes(b"[1, 2]")


def test_fate_is_seeded_per_message_and_link():
    f = faults.FaultSettings(loss=0.3, delay_s=0.05, jitter_s=0.02, seed=4)
    a = [faults.fate(f, 0, 1, k, 0) for k in range(200)]
    assert a == [faults.fate(f, 0, 1, k, 0) for k in range(200)]
    assert a != [faults.fate(f, 1, 0, k, 0) for k in range(200)]  # links are independent
    assert all(0.03 - 1e-12 <= x.delay_s <= 0.07 + 1e-12 for x in a)
    assert 0.15 < np.mean([x.lost for x in a]) < 0.45


def test_stale_prediction_is_shifted_held_and_widened():
    other = np.array([[float(h), 0.0, 0.0] for h in range(1, 6)])
    assert np.array_equal(stale.shifted(other, 2)[:, 0], [3, 4, 5, 5, 5])
    own = np.tile([10.0, 0.0, 0.0], (5, 1))
    seen = stale.as_seen(own, other, 1, T_C, 2.5, half_planes=False)
    # one step old: shifted by one, then 0.5 m (2.5 m/s x 0.2 s) closer to the agent
    assert np.allclose(seen[:, 0], np.array([2, 3, 4, 5, 5]) + 0.5)
    planes = stale.as_seen(own, other, 1, T_C, 2.5, half_planes=True)
    assert np.allclose(planes[:, 0], np.array([2, 3, 4, 5, 5]) + 1.0)  # the midplane moves 0.5
    near = stale.widened(own, own + [0.2, 0, 0], 5.0)  # never pushed through the agent
    assert np.all(near[:, 0] > own[:, 0])
    assert np.array_equal(stale.as_seen(own, other, 0, T_C, 2.5, False), other)


def test_lockstep_mailbox_delivers_by_simulated_arrival():
    f = faults.FaultSettings(delay_s=0.05)  # longer than a 40 ms round
    box = Mailbox(0, Clock.LOCKSTEP, f, T_C, 0.04)
    x = np.zeros((8, 3))
    box.receive(codec.Prediction(1, 3, 2, x + 1, 0.5, False))
    box.receive(codec.Prediction(1, 3, 2, x + 1, 0.5, True))  # its last of step 3
    box.receive(codec.Prediction(1, 4, 0, x + 2, 1.0, False))
    assert box.wait_round(4, 1, [1], time.monotonic() + 1.0)
    used = box.inbox(4, 1)[1]  # (4, 0) arrives 10 ms after round 1 starts: step 3's plan
    assert used.pred.step == 3 and used.pred.final and used.age_steps == 1 and not used.fresh
    used = box.inbox(4, 2)[1]
    assert (used.pred.step, used.pred.round, used.age_steps) == (4, 0, 0)
    assert not used.fresh  # round 2 wants round 1's message
    c = box.take_counts()
    assert (c.delivered, c.late, c.lost, c.stale_used, c.max_age_s) == (0, 2, 0, 2, T_C)
    assert not box.wait_round(4, 2, [1], time.monotonic() + 0.05)  # (4, 1) never comes
    box.close()


def test_zenoh_config_has_no_scouting_and_only_given_endpoints():
    e = transport.local_mesh("127.0.0.1", 7000, 3, 1)
    assert e.listen == ("tcp/127.0.0.1:7002",)
    assert set(e.connect) == {"tcp/127.0.0.1:7000", "tcp/127.0.0.1:7001", "tcp/127.0.0.1:7003"}
    c = transport.config(e)
    assert c.get_json("scouting/multicast/enabled") == "false"
    assert c.get_json("scouting/gossip/enabled") == "false"
    with pytest.raises(ValueError, match="endpoint"):
        transport.Endpoints(("127.0.0.1:7000",), ())


# -- lockstep equals the in-process run ------------------------------------------------------


@pytest.mark.parametrize("name", ["paper-2", "paper-5"])
def test_lockstep_processes_equal_in_process(name):
    n = scenario.load(name).n
    launcher = ProcessAgents(team(name, n))
    t0 = time.perf_counter()
    ours = fly(name, launcher)
    wall = time.perf_counter() - t0
    ref = fly(name).summary()
    s = ours.summary()
    assert ended(launcher)
    assert s["outcome"] == ref["outcome"] == "settled", s["error"]
    assert abs(s["flight_time_s"] - ref["flight_time_s"]) <= T_C + 1e-9
    assert abs(s["min_separation_m"] - ref["min_separation_m"]) <= 0.01
    m = launcher.controller.summary()
    assert m["agents"] == "processes" and m["transport"] == "zenoh"
    assert m["messages"]["lost"] == m["messages"]["late"] == m["messages"]["stale_used"] == 0
    assert m["messages"]["sent"] == m["messages"]["delivered"] > 0
    print(f"{name}: processes {wall:.1f} s wall, flight {s['flight_time_s']} s")


# -- faults ----------------------------------------------------------------------------------


def within_binomial(lost: int, n: int, p: float, sigmas: float = 4.0) -> bool:
    return abs(lost - n * p) <= sigmas * math.sqrt(n * p * (1 - p))


@pytest.mark.parametrize("name", ["paper-5", "random-10-s3"])
def test_loss_and_delay_keep_D(name):
    n = scenario.load(name).n
    f = faults.FaultSettings(loss=0.2, delay_s=0.05, seed=1)
    launcher = ProcessAgents(team(name, n, faults=f))
    s = fly(name, launcher).summary()
    assert ended(launcher)
    assert s["reached"], s["error"]
    assert s["min_separation_m"] >= s["D_m"]
    m = launcher.controller.summary()["messages"]
    arrived = m["lost"] + m["delivered"] + m["late"]
    assert arrived <= m["sent"]
    assert within_binomial(m["lost"], arrived, 0.2), m
    assert m["late"] > 0 and m["stale_used"] > 0  # 50 ms is longer than a 40 ms round


def test_dropped_agent_hovers_and_the_others_keep_D_and_arrive():
    name, n = "paper-5", 5
    f = faults.FaultSettings(drop_agent=faults.DropAgent(2, 4.0))
    launcher = ProcessAgents(team(name, n, faults=f))
    run = fly(name, launcher, t_max=20.0)
    s = run.summary()
    assert ended(launcher)
    arrive = s["arrival_times_s"]
    assert arrive[2] is None and all(arrive[i] is not None for i in (0, 1, 3, 4))
    assert s["min_separation_m"] >= s["D_m"]
    a = run.recorder.arrays()
    k4 = int(round(4.0 / T_C))
    speed = np.linalg.norm(np.diff(a["states"][:, 2, :3], axis=0), axis=-1) / T_C
    assert speed[-10:].max() < 1e-6  # braked and hovering
    assert np.all(a["fallback"][k4:, 2])
    assert launcher.controller.summary()["dropped"] == {"2": 4.0}


def test_realtime_clock_with_real_loss_and_delay_flies_paper_2():
    name = "paper-2"
    f = faults.FaultSettings(loss=0.2, delay_s=0.05, jitter_s=0.01, seed=2)
    launcher = ProcessAgents(team(name, 2, clock=Clock.REALTIME, faults=f))
    t0 = time.perf_counter()
    s = fly(name, launcher).summary()
    wall = time.perf_counter() - t0
    assert ended(launcher)
    assert s["reached"] and s["min_separation_m"] >= s["D_m"]
    assert wall >= s["duration_s"] - 0.5  # paced at T_c of wall clock per step
    m = launcher.controller.summary()
    assert m["clock"] == "realtime"
    msg = m["messages"]
    arrived = msg["lost"] + msg["delivered"] + msg["late"]
    assert within_binomial(msg["lost"], arrived, 0.2), msg
    assert msg["late"] > 0  # 40-60 ms against 36 ms rounds


def test_realtime_agents_silent_for_3_s_are_braked_by_their_failsafes_and_keep_d():
    """Both agents stopped (SIGSTOP) for 3 s as they close in: their vehicles keep the last
    input for input_hold_s, then brake to a hover and beacon; the agents resume on the plant's
    clock from the inputs their vehicles applied. Holding the last input for as long as the
    agents were silent flew the two UAVs through each other (1e-13 m)."""
    name = "paper-2"
    launcher = ProcessAgents(team(name, 2, clock=Clock.REALTIME))
    stalled = []

    def stall():
        while launcher.controller is None or launcher.controller._k < 12:
            time.sleep(0.01)
        pids = [p.pid for p in launcher.controller.processes.procs.values()]
        for pid in pids:
            os.kill(pid, signal.SIGSTOP)
        time.sleep(3.0)
        for pid in pids:
            os.kill(pid, signal.SIGCONT)
        stalled.extend(pids)

    threading.Thread(target=stall, daemon=True).start()
    s = fly(name, launcher).summary()
    assert len(stalled) == 2 and ended(launcher)
    m = launcher.controller.summary()
    hold = round(m["input_hold_s"] / T_C)
    print(f"min separation {s['min_separation_m']:.3f} m, {m}")
    assert m["late_inputs"] >= 2 * 13  # 15 silent steps each, the first ones may make it
    assert m["late_inputs"] <= 2 * (15 + 3)  # and on time again within 3 steps of resuming
    assert m["failsafe_steps"] >= 2 * (13 - hold)
    assert s["reached"] and s["min_separation_m"] >= s["D_m"]


# -- errors: clear, no orphans, the partial run kept ------------------------------------------


def agent_processes(run_name: str) -> list[int]:
    """Pids of live processes whose command line names this run."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().split(b"\0")
            stat = (d / "stat").read_text()
        except OSError:
            continue
        if run_name.encode() in cmd and "mjdmpc.agents" in b" ".join(cmd).decode(errors="replace"):
            if stat.split(") ")[1][0] != "Z":
                out.append(int(d.name))
    return out


def test_crashed_agent_fails_the_run_keeps_it_and_ends_every_process(tmp_path):
    name = "paper-2"
    settings = dataclasses.replace(team(name, 2), run="crash")
    launcher = ProcessAgents(settings)

    def kill_agent_1():
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            c = launcher.controller
            if c is not None and c.processes is not None and c._k >= 5:
                os.kill(c.processes.procs[1].pid, signal.SIGKILL)
                return
            time.sleep(0.01)

    killer = threading.Thread(target=kill_agent_1)
    killer.start()
    run = fly(name, launcher)
    killer.join()
    assert run.outcome is runner.loop.Outcome.FAILED
    assert "AgentCrashed" in run.error and "agent 1" in run.error and "status -9" in run.error
    assert len(run.recorder.arrays()["step_time_s"]) >= 5
    npz, js = runner.save_run(run, tmp_path, "crash")
    assert npz.exists() and js.exists()
    assert ended(launcher) and not agent_processes("crash")


def test_plant_endpoint_in_use_is_a_clear_error():
    settings = dataclasses.replace(team("paper-2", 2), run="inuse")
    with socket.socket() as s:
        s.bind(("127.0.0.1", settings.port))
        s.listen()
        with pytest.raises(transport.EndpointInUse, match=f"127.0.0.1:{settings.port}"):
            fly("paper-2", ProcessAgents(settings))
    assert not agent_processes("inuse")


def test_agent_endpoint_in_use_fails_the_start_and_ends_the_others():
    settings = dataclasses.replace(team("paper-2", 2), run="agentinuse")
    with socket.socket() as s:
        s.bind(("127.0.0.1", settings.port + 2))  # agent 1's
        s.listen()
        with pytest.raises(AgentCrashed, match="agent 1.*already in use"):
            fly("paper-2", ProcessAgents(settings))
    assert not agent_processes("agentinuse")


def test_agents_that_never_come_are_a_timeout():
    settings = dataclasses.replace(team("paper-2", 2), run="nobody", startup_timeout_s=1.5)
    with pytest.raises(AgentsNotReady, match=r"never heard from: \[0, 1\]"):
        fly("paper-2", ProcessAgents(settings, Launch.EXTERNAL))


def agent_command(name: str, i: int, port: int, run_name: str, *extra: str) -> list[str]:
    return [
        sys.executable, "-m", "mjdmpc", "agent", name, "--id", str(i + 1),
        "--zenoh-port", str(port), "--run-name", run_name, *extra,
    ]  # fmt: skip


def test_agent_without_a_plant_exits_with_a_clear_error():
    port = free_port_block(4)
    cmd = agent_command("paper-2", 0, port, "silent", "--startup-timeout", "1",
                        "--plant-timeout", "1")  # fmt: skip
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert out.returncode == 1
    assert "no state from the plant" in out.stderr and "mjdmpc/silent/agent/0/state" in out.stderr


# -- separate launch -------------------------------------------------------------------------


def test_separately_launched_agents_and_plant_equal_the_in_process_run(tmp_path):
    """As on separate computers (docs/agents.md), on 127.0.0.1: every process is given its
    own listen endpoint and the others' to connect to."""
    name, n = "paper-2", 2
    port = free_port_block(n + 2)
    ends = [f"tcp/127.0.0.1:{port + k}" for k in range(n + 1)]  # the plant's, then each agent's

    def endpoints(k: int) -> list[str]:
        flags = ["--zenoh-listen", ends[k]]
        for other in ends[:k] + ends[k + 1 :]:
            flags += ["--zenoh-connect", other]
        return flags

    agents = [
        subprocess.Popen(
            agent_command(name, i, port, "apart", *endpoints(i + 1)),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
        )
        for i in range(n)
    ]
    try:
        plant = subprocess.run(
            [sys.executable, "-m", "mjdmpc", "run", name, "--agents", "external", "--quiet",
             "--run-name", "apart", "--zenoh-listen", ends[0], "--out", str(tmp_path),
             "--json", str(tmp_path / "s.json")],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert plant.returncode == 0, plant.stderr
        for a in agents:
            assert a.wait(timeout=20) == 0
    finally:
        for a in agents:
            if a.poll() is None:
                a.kill()
                a.wait()
    s = json.loads((tmp_path / "s.json").read_text())
    ref = fly(name).summary()
    assert abs(s["flight_time_s"] - ref["flight_time_s"]) <= T_C + 1e-9
    assert abs(s["min_separation_m"] - ref["min_separation_m"]) <= 0.01


def test_run_flags_refuse_what_cannot_work(capsys, tmp_path):
    from mjdmpc import cli

    base = ["run", "paper-2", "--quiet", "--agents", "processes", "--out", str(tmp_path)]
    assert cli.main(base + ["--controller", "centralized"]) == 2
    assert "needs --controller distributed" in capsys.readouterr().err
    assert cli.main(base + ["--drop-agent", "5@1"]) == 2
    assert "--drop-agent: agent 5" in capsys.readouterr().err
    assert cli.main(base + ["--zenoh-connect", "tcp/127.0.0.1:9"]) == 2
    assert "--agents external" in capsys.readouterr().err


def test_ctrl_c_ends_the_run_as_interrupted_and_every_agent(tmp_path):
    port = free_port_block(8)
    cmd = [
        sys.executable, "-m", "mjdmpc", "run", "paper-5", "--agents", "processes", "--quiet",
        "--clock", "realtime", "--zenoh-port", str(port), "--run-name", "ctrlc",
        "--out", str(tmp_path),
    ]  # fmt: skip
    plant = subprocess.Popen(cmd, start_new_session=True, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while len(agent_processes("ctrlc")) < 5 and time.monotonic() < deadline:
            time.sleep(0.2)
        time.sleep(4.0)  # started and flying
        os.killpg(plant.pid, signal.SIGINT)  # as a terminal's Ctrl-C: the whole group
        assert plant.wait(timeout=60) == 130, plant.stderr.read()
    finally:
        if plant.poll() is None:
            os.killpg(plant.pid, signal.SIGKILL)
            plant.wait()
    assert not agent_processes("ctrlc")
    assert list(tmp_path.glob("paper-5-*.npz"))  # what it flew is saved
