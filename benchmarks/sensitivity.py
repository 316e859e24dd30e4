"""How the paper cases respond to what the paper leaves open or the world perturbs.

Runs the campaign ``benchmarks/sensitivity.toml`` (finished runs are kept and not flown again)
and prints, for the distributed MPC, flight time and minimum separation against the Jacobi
weight w_i (the paper does not give it), and for both controllers of the safe preset the same
figures when every start is perturbed by a seeded 5 cm (std) offset.

    python benchmarks/sensitivity.py [--workers W] [--engine ray]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from mjdmpc import cli
from mjdmpc.experiments import paper

STUDY = Path(__file__).with_suffix(".toml")
SIZES = (2, 3, 4, 5)


def cell(row: dict | None) -> str:
    if row is None:
        return "   (not run)   "
    ft = row["flight_time_s"]
    sep = row["min_separation_m"]
    return f"{'-' if ft is None else f'{ft:5.2f}'} s / {'-' if sep is None else f'{sep:.2f}'} m"


def tables(rows: list[dict]) -> list[str]:
    """The two tables, from the campaign's rows."""
    by = {(r["scenario"], r["controller"], r["preset"]): r for r in rows}
    lines = ["Jacobi weight w_i, distributed MPC: flight time / min separation"]
    for preset in ("paper", "safe"):
        for w_i in (1.0, 0.7, 0.5):
            cells = [by.get((f"paper-{n}-w_i-{w_i:g}", "distributed", preset)) for n in SIZES]
            lines.append(f"  {preset:5} w_i = {w_i:3}: " + " | ".join(map(cell, cells)))
    lines += [
        "",
        "Starts perturbed by 5 cm (std), safe preset: flight time / min separation "
        "(limit 1.2 x Table III)",
    ]
    for controller in ("centralized", "distributed"):
        for n in SIZES:
            names = [f"paper-{n}"] + [f"paper-{n}-start5cm-s{k}" for k in (1, 2, 3)]
            cells = [by.get((name, controller, "safe")) for name in names]
            limit = 1.2 * paper.paper_flight_time(n, controller)
            lines.append(
                f"  {controller:11} n = {n} (limit {limit:5.2f} s): " + " | ".join(map(cell, cells))
            )
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", help="parallel runs (default: the CPUs)")
    parser.add_argument("--engine", default="local", help="local or ray")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "sensitivity.json"
        command = ["campaign", str(STUDY), "--engine", args.engine, "--json", str(out)]
        status = cli.main(command + (["--workers", args.workers] if args.workers else []))
        if status not in (0, 1):  # 1: some run failed, which the tables show
            return status
        rows = json.loads(out.read_text())["rows"]
    print("\n".join(tables(rows)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
