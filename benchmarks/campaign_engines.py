"""Runs per minute of ``mjdmpc campaign`` on the local process pool and on Ray, and Ray's
overhead per run against the pool.

Both engines fly the same campaign (default: random-3 random-6 random-10, seeds 1..20, 60 runs
of the distributed MPC on the kinematic plant) into fresh folders with the same number of
workers, in rounds of local, ray, ray, local (a drift in a shared machine's load hits both
alike). Runs per minute count from the first submission to the last row; the engine's start
(Ray's ``ray.init``, which also starts its worker processes; the pool starts its processes with
the first runs) is given apart. The overhead per run is the extra worker time per run,
(wall_ray - wall_local) x workers / runs, from the medians.

    python benchmarks/campaign_engines.py [--seeds 20] [--workers 2] [--rounds 2] [PATTERN ...]
"""

from __future__ import annotations

import argparse
import json
import statistics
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
    parser.add_argument(
        "--rounds", type=int, default=2, help="rounds of local, ray, ray, local (default: 2)"
    )
    args = parser.parse_args()
    results: dict[str, list[dict]] = {"local": [], "ray": []}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.rounds):  # ABBA: a drift in the machine's load hits both alike
            for j, engine in enumerate(("local", "ray", "ray", "local")):
                folder = Path(tmp) / f"{i}-{j}"
                results[engine].append(fly(engine, args.patterns, args.seeds, args.workers, folder))
    figures = ("outcome", "flight_time_s", "min_separation_m", "steps")
    rows = {
        e: [{r["key"]: tuple(r[f] for f in figures) for r in d["rows"]} for d in runs]
        for e, runs in results.items()
    }
    reference = rows["local"][0]
    same = all(r == reference for runs in rows.values() for r in runs)
    wall = {}
    for engine, runs in results.items():
        e = [d["engine"] for d in runs]
        wall[engine] = statistics.median(x["wall_s"] for x in e)
        start = statistics.median(x["start_s"] for x in e)
        n = e[0]["new_runs"]
        print(
            f"{engine:5}: {n} runs on {e[0]['workers']} workers, median of {len(e)}: "
            f"{wall[engine]:6.1f} s, {n / wall[engine] * 60:6.1f} runs/min; with the engine's "
            f"start ({start:.1f} s) {n / (wall[engine] + start) * 60:6.1f} runs/min "
            f"(each: {', '.join(format(x['runs_per_min'], '.0f') for x in e)} runs/min)"
        )
    n = results["local"][0]["engine"]["new_runs"]
    overhead = (wall["ray"] - wall["local"]) * args.workers / max(n, 1)
    print(f"Ray's overhead per run against the local pool: {overhead * 1e3:+.0f} ms of worker time")
    print(
        "rows identical on every engine and round (outcome, flight time, separation, steps): "
        f"{same}"
    )
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
