"""Agent processes over Zenoh (mjdmpc.agents): equality with the in-process run, faults, stale
neighbours, errors, separate launch. Everything on 127.0.0.1, every process ended."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest

from mjdmpc import runner, scenario
from mjdmpc.agents import codec, faults, stale, transport
from mjdmpc.agents.proxy import ProcessAgents
from mjdmpc.agents.settings import TeamSettings

T_C = 0.2


def free_port_block(size: int) -> int:
    """A base port with ``size`` free TCP ports above it on 127.0.0.1."""
    for _ in range(200):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            base = s.getsockname()[1]
        if base + size >= 65000:
            continue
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
