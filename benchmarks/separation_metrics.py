"""The run summary's separation metrics against every pair at every sample (prints figures).

    python benchmarks/separation_metrics.py RUN.npz        (a saved run, e.g. of mjdmpc run)
    python benchmarks/separation_metrics.py --scenario swap-200

Times ``metrics.min_separation`` and ``metrics.closest_distance`` (the pairs that can be
closest, from a triangle-inequality bound and the neighbour grid) and the same two figures
over every pair at every fine sample, one UAV at a time, and says whether they are the same
floats.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mjdmpc import metrics, recorder, runner, scenario  # noqa: E402


def every_pair(
    fine_t: np.ndarray, fine_positions: np.ndarray
) -> tuple[float, tuple, float, np.ndarray]:
    """The minimum separation (distance, pair, time) and the closest-distance curve over every
    pair: UAV i against UAVs i+1..n-1 at every sample."""
    best, pair, at = np.inf, (-1, -1), np.nan
    curve = np.full(len(fine_positions), np.inf)
    for i in range(fine_positions.shape[1] - 1):
        d = np.linalg.norm(fine_positions[:, i + 1 :] - fine_positions[:, i : i + 1], axis=-1)
        np.minimum(curve, d.min(axis=1), out=curve)
        k, j = np.unravel_index(int(np.argmin(d)), d.shape)
        if d[k, j] < best:
            best, pair, at = float(d[k, j]), (i, i + 1 + int(j)), float(fine_t[k])
    return best, pair, at, curve


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", nargs="?", help="a saved run (.npz)")
    ap.add_argument("--scenario", default="swap-200", help="flown when no run is given")
    args = ap.parse_args()
    if args.run:
        arrays, _ = recorder.load_run(args.run)
        name = Path(args.run).name
    else:
        run = runner.execute(runner.RunRequest(scenario.load(args.scenario)), progress=False)
        arrays, name = run.recorder.arrays(), args.scenario
    fine_t, fine_positions = arrays["fine_t"], arrays["fine_positions"]
    m, n = fine_positions.shape[:2]
    t0 = time.perf_counter()
    sep = metrics.min_separation(fine_t, fine_positions)
    t1 = time.perf_counter()
    curve = metrics.closest_distance(fine_positions)
    t2 = time.perf_counter()
    best, pair, at, every_curve = every_pair(fine_t, fine_positions)
    t3 = time.perf_counter()
    print(f"{name}: {n} UAVs, {m} samples")
    print(
        f"  min_separation    {t1 - t0:7.2f} s   {sep.distance_m:.10f} m, pair {sep.pair}, "
        f"t {sep.time_s:.2f} s"
    )
    print(f"  closest_distance  {t2 - t1:7.2f} s")
    print(f"  every pair (both) {t3 - t2:7.2f} s   {best:.10f} m, pair {pair}, t {at:.2f} s")
    same = (sep.distance_m, sep.pair, sep.time_s) == (best, pair, at)
    same_curve = np.array_equal(curve, every_curve)
    print(f"  the same minimum: {same}; the same curve, bit for bit: {same_curve}")


if __name__ == "__main__":
    main()
