"""Step times on a shared machine: each case quiet and beside K CPU-bound processes, with
OpenMP's wait policy as the solvers set it (passive) and as libgomp's default (active).

    python benchmarks/shared_machine.py [--load K] [--repeats R] [--steps S]

Each measurement is a fresh process (libgomp reads the policy once) flying the case's first S
control steps on the kinematic plant; the figure is the median step time over those steps, and
the median over R interleaved repetitions. Prints one row per case and policy with the quiet
and loaded medians and their ratio.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import statistics
import subprocess
import sys

CASES = {
    "centralized paper-5": ("centralized", "paper-5"),
    "distributed paper-5": ("distributed", "paper-5"),
    "distributed swap-50": ("distributed", "swap-50"),
}

PROBE = """
import json, sys
from mjdmpc import runner, scenario
controller, name, steps = sys.argv[1], sys.argv[2], int(sys.argv[3])
req = runner.RunRequest(scenario.load(name), runner.ControllerKind(controller))
params, _ = req.parameters()
run = runner.execute(
    runner.RunRequest(req.scenario, req.controller, t_max=steps * params.T_c), progress=False
)
print(json.dumps(run.summary()["step_time_s"]["median"]))
"""


def _burn() -> None:
    while True:
        pass


def measure(controller: str, name: str, steps: int, policy: str) -> float:
    env = dict(os.environ, OMP_WAIT_POLICY=policy)
    out = subprocess.run(
        [sys.executable, "-c", PROBE, controller, name, str(steps)],
        capture_output=True,
        text=True,
        env=env,
        check=True,
        timeout=900,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--load", type=int, default=1, help="CPU-bound processes (default 1)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--steps", type=int, default=40)
    args = parser.parse_args()
    results: dict[tuple[str, str, int], list[float]] = {}
    for _ in range(args.repeats):
        for load in (0, args.load):
            burners = [multiprocessing.Process(target=_burn, daemon=True) for _ in range(load)]
            for b in burners:
                b.start()
            try:
                for case, (controller, name) in CASES.items():
                    for policy in ("passive", "active"):
                        t = measure(controller, name, args.steps, policy)
                        results.setdefault((case, policy, load), []).append(t)
            finally:
                for b in burners:
                    b.terminate()
    print(f"step median [ms], {args.repeats} interleaved repetitions, {os.cpu_count()} cores")
    print(f"{'case':22} {'OMP_WAIT_POLICY':16} {'quiet':>8} {f'load {args.load}':>8} {'ratio':>6}")
    for case in CASES:
        for policy in ("passive", "active"):
            quiet = statistics.median(results[(case, policy, 0)]) * 1e3
            loaded = statistics.median(results[(case, policy, args.load)]) * 1e3
            print(f"{case:22} {policy:16} {quiet:8.2f} {loaded:8.2f} {loaded / quiet:6.2f}")


if __name__ == "__main__":
    main()
