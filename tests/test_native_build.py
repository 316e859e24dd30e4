"""How the compiled solvers are built and loaded: their OpenMP threads sleep when idle unless
the user says otherwise (the policy is set before libgomp is first loaded, which is when
libgomp reads it), and a build for AVX2 computes what the plain build computes."""

import os
import subprocess
import sys

import pytest

PROBE = """
import os
from controllers.mpc.distributed import DistributedMPC
from mjdmpc import presets
from mjdmpc.scenario import paper_scenario
def gomp():
    return any("libgomp" in line for line in open("/proc/self/maps"))
before = gomp()
scn, p = paper_scenario(3), presets.get("safe")
DistributedMPC(scn.goals, p.params_for("distributed"), p.limits).step(scn.initial_state())
print(before, gomp(), os.environ.get("OMP_WAIT_POLICY"))
"""


@pytest.mark.parametrize("given,expected", [(None, "passive"), ("active", "active")])
def test_the_wait_policy_is_set_before_libgomp_loads(given, expected):
    env = {"PATH": "/usr/bin:/bin"} | ({"OMP_WAIT_POLICY": given} if given else {})
    env |= {k: v for k, v in os.environ.items() if k in ("HOME", "MJDMPC_CACHE", "XDG_CACHE_HOME")}
    out = subprocess.run(
        [sys.executable, "-c", PROBE], capture_output=True, text=True, timeout=300, env=env
    )
    assert out.returncode == 0, out.stderr
    before, after, policy = out.stdout.split()
    if after == "False":
        pytest.skip("the compiled solver was built without OpenMP")
    assert before == "False" and policy == expected


FLIGHT = """
import hashlib
from controllers.solvers import native
from mjdmpc import runner, scenario
from mjdmpc.runner import ControllerKind, RunRequest
request = RunRequest(scenario.load("paper-2"), ControllerKind.DISTRIBUTED)
inputs = runner.execute(request, progress=False).recorder.arrays()["inputs"]
print(" ".join(native.cpu_flags()) or "-", hashlib.sha1(inputs.tobytes()).hexdigest())
"""


def test_a_build_for_avx2_flies_the_plain_builds_flight_bit_for_bit():
    """The same flight from the agent solver built with and without AVX2 (ISO C does not
    contract to FMA, so only the vector width differs): the applied inputs hash the same."""
    env = {k: v for k, v in os.environ.items() if k != "MJDMPC_NO_AVX2"}
    runs = {}
    for plain in (False, True):
        out = subprocess.run(
            [sys.executable, "-c", FLIGHT],
            capture_output=True,
            text=True,
            timeout=300,
            env=env | ({"MJDMPC_NO_AVX2": "1"} if plain else {}),
        )
        assert out.returncode == 0, out.stderr
        runs[plain] = out.stdout.split()
    if runs[False][0] == "-":
        pytest.skip("this CPU has no AVX2: both builds are the plain one")
    assert runs[True][0] == "-"
    assert runs[False][1] == runs[True][1]
