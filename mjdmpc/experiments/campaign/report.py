"""A campaign's report, written to its folder: ``report.md`` (the summary, a table by
controller, preset and plant, every failure by category with the command that reproduces it)
and two figures: minimum separation against D, and flight time by team size."""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from mjdmpc import palette  # noqa: E402
from mjdmpc.experiments.campaign.summary import (  # noqa: E402
    below_d,
    distribution,
    is_failure,
)

SEPARATION_PNG = "min-separation.png"
FLIGHT_TIME_PNG = "flight-time.png"
MAX_RUN_TABLE = 100
"""Up to this many runs the report also lists every run."""


def category(row: dict[str, Any]) -> str | None:
    """Why a run counts as a failure (None: it arrived and kept D)."""
    if row["outcome"] == "failed":
        error = row.get("error") or ""
        return f"failed: {error.split(':', 1)[0] or 'unknown'}"
    if not row.get("reached"):
        return f"not arrived ({row['outcome']})"
    if below_d(row):
        return "arrived, below D"
    return None


def disturbed(row: dict[str, Any]) -> bool:
    t = row.get("task") or {}
    return any(t.get(k) is not None for k in ("wind", "gust_std", "mass_scale", "motor_lag"))


def _fmt(x: float | None, spec: str = ".2f") -> str:
    return "-" if x is None else format(x, spec)


def _group_table(rows: Sequence[dict[str, Any]]) -> list[str]:
    def group_key(r: dict[str, Any]) -> tuple[str, str, str, str]:
        return (r["controller"], r["preset"], r["plant"], "yes" if disturbed(r) else "no")

    lines = [
        "| controller | preset | plant | disturbed | runs | n | arrived | below D | failed "
        "| flight time median / p95 [s] | min separation min / median [m] |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for key, group in itertools.groupby(sorted(rows, key=group_key), key=group_key):
        g = list(group)
        ns = [r["n"] for r in g]
        ft = distribution([r.get("flight_time_s") for r in g])
        sep = distribution([r.get("min_separation_m") for r in g])
        lines.append(
            f"| {' | '.join(key)} | {len(g)} | {min(ns)}–{max(ns)} "
            f"| {sum(bool(r.get('reached')) for r in g)} | {sum(below_d(r) for r in g)} "
            f"| {sum(r['outcome'] == 'failed' for r in g)} "
            f"| {_fmt(ft['median'])} / {_fmt(ft['p95'])} "
            f"| {_fmt(sep['min'], '.3f')} / {_fmt(sep['median'], '.3f')} |"
        )
    return lines


def _run_table(rows: Sequence[dict[str, Any]]) -> list[str]:
    lines = [
        "| scenario | controller | preset | plant | outcome | flight time [s] "
        "| min separation [m] |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['scenario']} | {r['controller']} | {r['preset']} | {r['plant']} "
            f"| {r['outcome']} | {_fmt(r.get('flight_time_s'))} "
            f"| {_fmt(r.get('min_separation_m'), '.3f')} |"
        )
    return lines


def _category_table(rows: Sequence[dict[str, Any]]) -> list[str]:
    """How many runs of each controller, preset and plant fail in each category."""
    counts: dict[tuple[str, str, str, str, str], list[int]] = {}
    for r in rows:
        cat = category(r)
        if cat is not None:
            key = (cat, r["controller"], r["preset"], r["plant"], "yes" if disturbed(r) else "no")
            counts.setdefault(key, []).append(r["n"])
    if not counts:
        return []
    lines = [
        "| category | controller | preset | plant | disturbed | runs | n |",
        "|---|---|---|---|---|---|---|",
    ]
    for key, ns in sorted(counts.items()):
        sizes = ", ".join(str(n) for n in sorted(set(ns)))
        lines.append(f"| {' | '.join(key)} | {len(ns)} | {sizes} |")
    return lines + [""]


def _failure_list(rows: Sequence[dict[str, Any]]) -> list[str]:
    failures = [(category(r), r) for r in rows if is_failure(r)]
    if not failures:
        return ["No run failed: every UAV arrived and every pair kept D."]
    lines = []
    failures.sort(key=lambda cr: (cr[0], cr[1]["controller"], cr[1]["preset"], cr[1]["n"]))
    for cat, group in itertools.groupby(failures, key=lambda cr: cr[0]):
        g = [r for _, r in group]
        lines += ["", f"### {cat} ({len(g)})", ""]
        for r in g:
            detail = f"min separation {_fmt(r.get('min_separation_m'), '.3f')} m"
            if r.get("error"):
                detail += f", {r['error'].splitlines()[0][:160]}"
            lines.append(f"- `{r['command']}` ({r['outcome']}, {detail})")
    return lines


def separation_plot(rows: Sequence[dict[str, Any]], path: Path) -> Path:
    """Histogram of each run's minimum separation by controller and preset, D marked."""
    fig, ax = plt.subplots(figsize=(7, 4))
    groups = sorted({(r["controller"], r["preset"]) for r in rows})
    seps = [r["min_separation_m"] for r in rows if r.get("min_separation_m") is not None]
    if seps:
        bins = np.linspace(0.0, max(max(seps), 2.5), 40)
        for i, (c, p) in enumerate(groups):
            x = [
                r["min_separation_m"]
                for r in rows
                if (r["controller"], r["preset"]) == (c, p)
                and r.get("min_separation_m") is not None
            ]
            ax.hist(
                x, bins=bins, histtype="step", lw=1.5, color=palette.color(i), label=f"{c}, {p}"
            )
    ds = {r["D_m"] for r in rows if r.get("D_m") is not None}
    for d in ds:
        ax.axvline(d, color="k", ls="--", lw=1)
        ax.text(d, ax.get_ylim()[1] * 0.95, f" D = {d:g} m", va="top")
    ax.set_xlabel("minimum separation over the run [m]")
    ax.set_ylabel("runs")
    ax.set_title(f"Minimum separation, {len(rows)} runs")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def flight_time_plot(rows: Sequence[dict[str, Any]], path: Path) -> Path:
    """Flight time against the number of UAVs, by controller and preset (arrived runs)."""
    fig, ax = plt.subplots(figsize=(7, 4))
    groups = sorted({(r["controller"], r["preset"]) for r in rows})
    for i, (c, p) in enumerate(groups):
        g = [r for r in rows if (r["controller"], r["preset"]) == (c, p) and r.get("flight_time_s")]
        if not g:
            continue
        jitter = (i - (len(groups) - 1) / 2) * 0.15
        ax.scatter(
            [r["n"] + jitter for r in g],
            [r["flight_time_s"] for r in g],
            s=10,
            alpha=0.6,
            color=palette.color(i),
            label=f"{c}, {p}",
        )
    ax.set_xlabel("UAVs in the team")
    ax.set_ylabel("flight time [s]")
    ax.set_title("Flight time by team size (runs that arrived)")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write(
    folder: Path,
    rows: Sequence[dict[str, Any]],
    summary: dict[str, Any],
    command: str,
    speed: str,
) -> list[Path]:
    """Writes report.md and its figures into ``folder``; their paths."""
    sep_png = separation_plot(rows, folder / SEPARATION_PNG)
    ft_png = flight_time_plot(rows, folder / FLIGHT_TIME_PNG)
    ft, sep = summary["flight_time_s"], summary["min_separation_m"]
    lines = [
        "# Campaign report",
        "",
        f"`{command}`",
        "",
        f"{summary['runs']} runs: {summary['arrived']} arrived, {summary['below_D']} below D, "
        f"{summary['failures']} failures (not arrived or below D); outcomes "
        + ", ".join(f"{k} {v}" for k, v in sorted(summary["outcomes"].items()))
        + f". {speed}",
        "",
        "| | min | median | p95 | max |",
        "|---|---|---|---|---|",
        f"| flight time [s] | {_fmt(ft['min'])} | {_fmt(ft['median'])} | {_fmt(ft['p95'])} "
        f"| {_fmt(ft['max'])} |",
        f"| min separation [m] | {_fmt(sep['min'], '.3f')} | {_fmt(sep['median'], '.3f')} "
        f"| {_fmt(sep['p95'], '.3f')} | {_fmt(sep['max'], '.3f')} |",
        "",
        "## By controller, preset and plant",
        "",
        *_group_table(rows),
        "",
        f"![minimum separation]({SEPARATION_PNG})",
        "",
        f"![flight time]({FLIGHT_TIME_PNG})",
        "",
    ]
    if len(rows) <= MAX_RUN_TABLE:
        lines += ["## Every run", "", *_run_table(rows), ""]
    lines += ["## Failures, by category", "", *_category_table(rows), *_failure_list(rows), ""]
    path = folder / "report.md"
    path.write_text("\n".join(lines))
    return [path, sep_png, ft_png]
