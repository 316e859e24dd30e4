"""The compiled solvers' OpenMP threads sleep when idle unless the user says otherwise: the
policy is set before libgomp is first loaded, which is when libgomp reads it."""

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
