"""``mjdmpc campaign``: the subcommand (flags, the loop over finished rows, the final lines)."""

from __future__ import annotations

import argparse
import json
import logging
import shlex
import subprocess
import time
from pathlib import Path
from typing import Any

from tqdm import tqdm

from mjdmpc import interrupt, presets
from mjdmpc.experiments.campaign import engines, report, spec, store
from mjdmpc.experiments.campaign.summary import is_failure, summarize
from mjdmpc.runner import ControllerKind

log = logging.getLogger(__name__)

DEFAULT_OUT = Path("runs/campaign")

DESCRIPTION = """\
Fly the cross product of scenarios, controllers, presets, plants and disturbances, each run
a task on a local process pool or on Ray. Each finished run is appended to
<out>/results.jsonl, so the same command resumes a campaign; the report (report.md and its
figures) is written to <out>.

PATTERN: a scenario name, a family without a seed (random-10: seeds 1..K), a scenario .toml,
or one campaign .toml with the same fields (docs/reliability.md). Repeatable flags also take
comma-separated values."""

EPILOG = """exit status:
  0    every run arrived and kept D
  1    some run did not arrive, came closer than D, or failed (all listed in report.md)
  2    usage error (a bad pattern, option value, campaign file or --address), before any run
  130  interrupted by Ctrl-C (SIGINT), 143 by SIGTERM: no new run starts, the finished rows
       are kept in results.jsonl and the same command later flies only the missing runs"""


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Adds ``campaign`` to the ``mjdmpc`` command's subparsers; the new subparser."""
    p = subparsers.add_parser(
        "campaign",
        help="many seeded runs (scenarios x controllers x presets x plants), one report",
        description=DESCRIPTION,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("patterns", nargs="+", metavar="PATTERN")
    p.add_argument("--seeds", help="K: a family without a seed takes seeds 1..K (default: 1)")
    p.add_argument(
        "--controller",
        action="append",
        help=f"{', '.join(k.value for k in ControllerKind)} (repeatable; default: distributed)",
    )
    p.add_argument(
        "--preset",
        action="append",
        help=f"{', '.join(sorted(presets.PRESETS))} (repeatable; default: "
        f"{presets.DEFAULT_PRESET})",
    )
    p.add_argument(
        "--plant", action="append", help="kinematic, mujoco (repeatable; default: kinematic)"
    )
    p.add_argument("--t-max", dest="t_max", help="time limit of each run [s] (default: 60)")
    p.add_argument(
        "--max-n",
        dest="max_n",
        action="append",
        metavar="WHO=N",
        help="skip runs of a controller or plant with more than N UAVs (e.g. centralized=10)",
    )
    g = p.add_argument_group(
        "MuJoCo disturbances (MuJoCo runs only; repeatable: the values are crossed; 'none': "
        "not set)"
    )
    g.add_argument("--wind", action="append", metavar="VX,VY,VZ", help="constant wind, ENU [m/s]")
    g.add_argument("--gust-std", dest="gust_std", action="append", metavar="M/S")
    g.add_argument("--mass-scale", dest="mass_scale", action="append", metavar="K")
    g.add_argument("--motor-lag", dest="motor_lag", action="append", metavar="S")
    e = p.add_argument_group("where the runs fly")
    e.add_argument("--engine", default="local", help="local (a process pool) or ray")
    e.add_argument("--address", help="with --engine ray: a Ray cluster (HOST:PORT, ray://...)")
    e.add_argument(
        "--workers", help="parallel runs (default: the CPUs of this machine or the Ray cluster)"
    )
    p.add_argument(
        "--out",
        type=Path,
        help=f"campaign folder (default: {DEFAULT_OUT}, or {DEFAULT_OUT}/<file stem>)",
    )
    p.add_argument("--json", type=Path, help="write {engine, settings, rows, summary} here")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_campaign)
    return p


def _split(values: list[str] | None) -> list[str] | None:
    if values is None:
        return None
    return [v.strip() for text in values for v in text.split(",") if v.strip()]


def campaign_from_args(args: argparse.Namespace) -> spec.Campaign:
    """The campaign the flags (or the one campaign file) ask for."""
    what = {
        "seeds": args.seeds,
        "controller": _split(args.controller),
        "preset": _split(args.preset),
        "plant": _split(args.plant),
        "wind": args.wind,
        "gust_std": _split(args.gust_std),
        "mass_scale": _split(args.mass_scale),
        "motor_lag": _split(args.motor_lag),
        "t_max": args.t_max,
        "max_n": _split(args.max_n),
    }
    if len(args.patterns) == 1 and spec.is_campaign_file(args.patterns[0]):
        given = [spec.FIELDS[k] for k, v in what.items() if v is not None]
        if given:
            raise spec.CampaignError(
                f"{given[0]}: not with a campaign file ({args.patterns[0]}): put it in the file"
            )
        return spec.load_file(Path(args.patterns[0]))
    fields = {"scenarios": _split(args.patterns), **what}
    return spec.Campaign((spec.group_from_fields(fields, "", flags=True),))


def _workers(text: str | None) -> int | None:
    if text is None:
        return None
    try:
        k = int(text)
    except ValueError:
        raise spec.CampaignError(f"--workers: expected an integer >= 1, got {text!r}") from None
    if k < 1:
        raise spec.CampaignError(f"--workers: expected an integer >= 1, got {text!r}")
    return k


def _folder(args: argparse.Namespace, campaign: spec.Campaign) -> Path:
    folder = args.out or (
        DEFAULT_OUT / campaign.name if campaign.name != "campaign" else DEFAULT_OUT
    )
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise spec.CampaignError(f"--out: cannot create the folder {str(folder)!r}: {e}") from e
    if args.json is not None and not args.json.parent.exists():
        raise spec.CampaignError(f"--json: the folder of {str(args.json)!r} does not exist")
    return folder


def command_line(args: argparse.Namespace) -> str:
    """The ``mjdmpc campaign`` command the arguments came from."""
    argv = ["mjdmpc", "campaign", *args.patterns]
    for flag in ("seeds", "t_max", "engine", "address", "workers"):
        value = getattr(args, flag)
        if value is not None and not (flag == "engine" and value == "local"):
            argv += [f"--{flag.replace('_', '-')}", str(value)]
    for flag in ("controller", "preset", "plant", "max_n", "wind", "gust_std", "mass_scale",
                 "motor_lag"):  # fmt: skip
        for value in getattr(args, flag) or ():
            argv += [f"--{flag.replace('_', '-')}", value]
    return shlex.join(argv)


def code_version() -> str | None:
    """The commit of the code that flies the runs (``+modified`` when tracked files differ
    from it), or None outside a git checkout: what a row's figures belong to."""
    root = Path(__file__).resolve().parents[3]
    try:
        head = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "--short", "HEAD"],
            capture_output=True, text=True, timeout=10,
        )  # fmt: skip
        changed = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True, text=True, timeout=10,
        )  # fmt: skip
    except (OSError, subprocess.TimeoutExpired):
        return None
    if head.returncode != 0:
        return None
    return head.stdout.strip() + ("+modified" if changed.stdout.strip() else "")


def cmd_campaign(args: argparse.Namespace) -> int:
    """Runs ``mjdmpc campaign`` from parsed arguments; its exit status."""
    command = command_line(args)
    campaign = campaign_from_args(args)
    engine = engines.make(args.engine, _workers(args.workers), args.address)
    folder = _folder(args, campaign)
    tasks = spec.tasks(campaign, folder)
    results_path = folder / store.FILE_NAME
    done = store.read(results_path)
    todo = [t for t in tasks if t.key not in done]
    started = time.perf_counter()
    engine.start()  # a Ray that cannot start or be reached: a usage error, before any run
    start_s = time.perf_counter() - started
    started = time.perf_counter()
    try:
        new, stop = _fly(engine, todo, results_path, progress=not args.quiet)
    finally:
        engine.close()
    elapsed = time.perf_counter() - started
    rows = [r for r in (new.get(t.key) or done.get(t.key) for t in tasks) if r is not None]
    summary = summarize(rows)
    rate = len(new) / elapsed * 60.0 if new and elapsed > 0 else None
    speed = (
        f"{len(new)} new runs in {elapsed:.1f} s on {engine.workers} {engine.name} workers"
        + (f" ({rate:.1f} runs/min, the engine started in {start_s:.1f} s)" if rate else "")
        + f"; {len(tasks) - len(todo)} already in {results_path.name}"
    )
    code = code_version()
    if code is not None:
        speed += f"; code {code}"
    saved = report.write(folder, rows, summary, command, speed)
    if args.json is not None:
        timing = {"runs_per_min": rate, "start_s": start_s, "wall_s": elapsed, "new_runs": len(new)}
        engine_info = {"name": engine.name, "workers": engine.workers, "address": args.address}
        document = {
            "engine": {**engine_info, **timing},
            "settings": {**campaign.settings(), "code": code},
            "rows": rows,
            "summary": summary,
        }
        args.json.write_text(json.dumps(document, indent=1) + "\n")
        saved.append(args.json)
    print(
        f"campaign: {summary['runs']} of {len(tasks)} runs, {summary['arrived']} arrived, "
        f"{summary['below_D']} below D, {summary['failures']} failures; {speed}"
    )
    print("saved " + ", ".join(str(p) for p in [results_path, *saved]))
    if stop.is_set():
        return stop.exit_status or 130
    return 1 if summary["failures"] or len(rows) < len(tasks) else 0


def _fly(
    engine: engines.Engine, todo: list, results_path: Path, progress: bool
) -> tuple[dict[str, dict[str, Any]], interrupt.StopRequest]:
    """Flies the runs, appending each finished row to ``results_path`` as it arrives; the new
    rows by key, and the stop request (set when a signal stopped the campaign)."""
    new: dict[str, dict[str, Any]] = {}
    failures = 0
    with (
        interrupt.StopRequest() as stop,
        store.ResultsFile(results_path) as results,
        tqdm(total=len(todo), desc="campaign", unit="run", disable=not progress or not todo) as bar,
    ):

        def on_row(row: dict[str, Any]) -> None:
            nonlocal failures
            if row["outcome"] == "interrupted":
                return  # not finished: a resumed campaign flies it again
            results.append(row)
            new[row["key"]] = row
            failures += is_failure(row)
            bar.set_postfix_str(f"failures {failures}")
            bar.update()

        if todo:
            engine.run(todo, on_row, stop)
    return new, stop
