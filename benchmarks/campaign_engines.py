"""Runs per minute of ``mjdmpc campaign`` on the local process pool and on Ray, and Ray's
overhead per run against the pool.

Both engines fly the same campaign (default: random-3 random-6 random-10, seeds 1..20, 60 runs
of the distributed MPC on the kinematic plant) into fresh folders with the same number of
workers. Runs per minute count from the first submission to the last row (the engine's start,
Ray's ``ray.init``, is given apart); the overhead per run is the extra worker time per run,
(wall_ray - wall_local) x workers / runs.

    python benchmarks/campaign_engines.py [--seeds 20] [--workers 2] [PATTERN ...]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path


def fly(engine: str, patterns: list[str], seeds: int, workers: int, folder: Path) -> dict:
    out = folder / engine
    argv = [sys.executable, "-m", "mjdmpc", "campaign", *patterns, "--seeds", str(seeds)]
    argv += ["--engine", engine, "--workers", str(workers), "--out", str(out)]
    argv += ["--json", str(out) + ".json", "--quiet"]
    done = subprocess.run(argv, capture_output=True, text=True)
    if done.returncode not in (0, 1):
        raise RuntimeError(f"{engine}: exit {done.returncode}: {done.stderr.strip()}")
    return json.loads(Path(str(out) + ".json").read_text())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("patterns", nargs="*", default=["random-3", "random-6", "random-10"])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        results = {
            e: fly(e, args.patterns, args.seeds, args.workers, Path(tmp)) for e in ("local", "ray")
        }
    figures = ("outcome", "flight_time_s", "min_separation_m", "steps")
    rows = {
        e: {r["key"]: tuple(r[f] for f in figures) for r in d["rows"]} for e, d in results.items()
    }
    same = rows["local"] == rows["ray"]
    for engine, data in results.items():
        e = data["engine"]
        print(
            f"{engine:5}: {e['new_runs']} runs in {e['wall_s']:6.1f} s on {e['workers']} workers: "
            f"{e['runs_per_min']:6.1f} runs/min (engine start {e['start_s']:.1f} s)"
        )
    local, ray = results["local"]["engine"], results["ray"]["engine"]
    overhead = (ray["wall_s"] - local["wall_s"]) * args.workers / max(local["new_runs"], 1)
    print(f"Ray's overhead per run against the local pool: {overhead * 1e3:+.0f} ms of worker time")
    print(f"rows identical on both engines (outcome, flight time, separation, steps): {same}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
