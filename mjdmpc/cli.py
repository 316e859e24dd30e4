"""The ``mjdmpc`` command.

Exit status: 0 when every UAV arrived and settled, 1 when a run ends on a time or wall limit,
fails, or cannot start (no vehicle answers), 2 for a usage error (a bad flag, scenario file or
model), 128 + the signal number when interrupted (130 for Ctrl-C, 143 for SIGTERM): an
interrupted run ends after the step in progress and saves what it recorded.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import math
import sys
from collections.abc import Sequence
from pathlib import Path

from bridge import BridgeError
from controllers.solvers.native import CompilerError
from controllers.solvers.nlp import Solver
from mjdmpc import families, interrupt, plots, presets, runner, scenario
from mjdmpc.agents import cli as agents_cli
from mjdmpc.arguments import non_negative_float, positive_float, positive_int
from mjdmpc.experiments import bench, paper, validate
from mjdmpc.experiments.campaign import command as campaign_cli
from mjdmpc.mavlink import plant as mavlink_plant
from mjdmpc.mavlink import sitl_cli, stream
from mjdmpc.render import frames
from mjdmpc.render.gl import RenderSetupError
from mjdmpc.sim import vehicles_cli

log = logging.getLogger(__name__)


class CliError(Exception):
    """A bad request from the command line: printed as ``error: ...``, exit status 2."""


def _vector3(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    try:
        values = tuple(float(x) for x in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected three numbers 'x,y,z', got {text!r}") from None
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"expected three finite numbers 'x,y,z', got {text!r}")
    return values  # type: ignore[return-value]


def _add_plant_arguments(parser: argparse.ArgumentParser, title: str) -> None:
    g = parser.add_argument_group(title)
    g.add_argument(
        "--wind", type=_vector3, metavar="VX,VY,VZ", help="constant wind, world ENU [m/s]"
    )
    g.add_argument(
        "--gust-std",
        type=non_negative_float,
        metavar="M/S",
        help="standard deviation of the gusts per axis [m/s] (seeded)",
    )
    g.add_argument(
        "--mass-scale",
        type=positive_float,
        metavar="K",
        help="simulated mass over the MJCF's, the loops keep the MJCF's (e.g. 1.2)",
    )
    g.add_argument(
        "--motor-lag",
        type=non_negative_float,
        metavar="S",
        help="first-order lag of the motors [s]",
    )
    g.add_argument("--seed", type=int, default=0, help="seed of the gusts (default: 0)")


def _disturbances(args: argparse.Namespace):
    """The Disturbances the flags ask for, or None for still air and the nominal model."""
    from mjdmpc.sim.mujoco_plant import Disturbances

    given = {
        k: getattr(args, a)
        for k, a in (
            ("wind", "wind"),
            ("gust_std", "gust_std"),
            ("mass_scale", "mass_scale"),
            ("motor_tau", "motor_lag"),
        )
        if getattr(args, a, None) is not None
    }
    if not given:
        return None
    try:
        return Disturbances(**given)
    except ValueError as e:
        raise CliError(f"disturbances: {e}") from e


def _plant_name(text: str) -> str:
    if text in ("kinematic", "mujoco") or (text.startswith("mavlink:") and len(text) > 8):
        return text
    raise argparse.ArgumentTypeError(f"expected kinematic, mujoco or mavlink:URL, got {text!r}")


def _writable_dir(path: Path) -> Path:
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise CliError(f"--out: cannot create the folder {str(path)!r}: {e.strerror}") from e
    probe = path / ".mjdmpc-write-test"
    try:
        probe.write_text("")
        probe.unlink()
    except OSError as e:
        raise CliError(f"--out: the folder {str(path)!r} is not writable: {e.strerror}") from e
    return path


def _check_json_path(path: Path | None) -> None:
    if path is not None and not path.parent.exists():
        raise CliError(f"--json: the folder of {str(path)!r} does not exist")


def _write_json(path: Path, data: object) -> None:
    path.write_text(json.dumps(data, indent=2) + "\n")


def cmd_run(args: argparse.Namespace) -> int:
    scn = scenario.load(args.scenario)
    req = runner.RunRequest(
        scn,
        runner.ControllerKind(args.controller),
        args.preset,
        args.plant,
        args.t_max,
        _disturbances(args),
        args.seed,
        Solver(args.solver),
        plant_settings=(
            mavlink_plant.settings_from_args(args) if args.plant.startswith("mavlink:") else None
        ),
        hold_s=args.hold,
        agents=agents_cli.settings_from_args(args),
        vehicle=args.vehicle,
        limits_from_vehicle=args.limits == "from-vehicle",
        d_margin=args.d_margin,
    )
    for warning in req.preflight():  # and the overrides, before any work
        log.warning("%s", warning)
    if args.hold >= args.t_max:
        log.warning(
            "--hold %g s is not shorter than --t-max %g s: the run ends on its time limit "
            "before it can count as settled (raise --t-max)",
            args.hold,
            args.t_max,
        )
    out = _writable_dir(args.out)
    _check_json_path(args.json)
    video = frames.video_request_from_args(args, n_uavs=scn.n)  # and the GL, before the run
    observer = stream.observer_from_args(args, scn.n)
    with interrupt.StopRequest() as stop:
        with observer if observer is not None else contextlib.nullcontext():
            observers = [observer] if observer is not None else []
            run = runner.execute(req, progress=not args.quiet, observers=observers, stop=stop)
        summary = run.summary()  # the streamed vehicles were handed back as the observer closed
        if observer is not None:
            summary["mavlink_stream"] = observer.summary()
        team = getattr(req.agents, "controller", None)
        agent_arrays = None
        if team is not None:  # agents in processes of their own: their messages
            summary["agents"], agent_arrays = team.summary(), team.arrays()
        for line in _takeover_lines(summary["plant_summary"], summary.get("mavlink_stream")):
            print(line)
        saved = _save(run, out, req.stem, args.json, summary, agent_arrays)
        print(runner.summary_line(summary))
        print("saved " + ", ".join(str(p) for p in saved))
        if stop.is_set():
            return stop.exit_status or 130
    if video is not None:  # after the run is saved: a rendering error cannot lose it
        arrays, summary = run.recorder.arrays(), run.summary()
        print(f"saved {frames.render_run(arrays, summary, video, progress=not args.quiet)}")
    return run_status(run)


def run_status(run) -> int:
    """The exit status of a finished run: 0 when it settled, 130/143 when interrupted (by the
    signal, 130 without one), 1 otherwise."""
    if run.outcome is runner.loop.Outcome.SETTLED:
        return 0
    if run.outcome is runner.loop.Outcome.INTERRUPTED:
        return 130
    return 1


def _takeover_lines(*summaries: dict | None) -> list[str]:
    """One line per vehicle taken over by the offboard handshake, and how the run ended."""
    lines = []
    for s in summaries:
        if not s or not s.get("handshakes"):
            continue
        for h in s["handshakes"]:
            lines.append(
                f"system {h['system_id']} ({h['autopilot']}): {h['mode_before']} -> "
                f"{h['mode_after']}, armed, in {h['seconds']:.1f} s"
            )
        if s.get("control_lost"):
            lines.append(f"control lost: {s['control_lost']}")
        if s.get("end"):
            end = s["end"]
            parts = []
            for sid, ok in end["accepted"].items():
                landed = end["landed_s"].get(sid)
                if not ok:
                    parts.append(f"system {sid} refused: {end['errors'].get(sid, '?')}")
                elif landed is not None:
                    parts.append(f"system {sid} landed and disarmed in {landed:.1f} s")
                else:
                    parts.append(f"system {sid} accepted")
            lines.append(f"at the end, {end['action']}: " + "; ".join(parts))
        follow = s.get("follow")
        if follow and follow["held_steps"]:
            lines.append(
                f"waited {follow['held_s']:.1f} s for the vehicles on {follow['held_steps']} "
                f"of {follow['steps']} steps (--max-lag {follow['tolerance_m']:g})"
            )
    return lines


def _save(
    run,
    out: Path,
    stem: str,
    json_path: Path | None,
    summary: dict | None = None,
    agent_arrays: dict | None = None,
) -> list[Path]:
    """Writes the run's arrays, summary and plots (and the --json copy, and the agents'
    message ages when their processes recorded them); their paths."""
    summary = run.summary() if summary is None else summary
    npz, js = runner.save_run(run, out, stem, summary)
    arrays = run.recorder.arrays()
    title = f"{run.scenario}, {run.controller} MPC ({run.preset}, {run.plant})"
    saved = [npz, js]
    if len(arrays["t"]) > 1:
        saved.append(plots.trajectories(arrays, out / f"{stem}-trajectories.png", title))
        saved.append(plots.distances(arrays, run.params.D, out / f"{stem}-distances.png", title))
        if agent_arrays is not None:
            from mjdmpc.agents import plots as agent_plots

            path = out / f"{stem}-message-ages.png"
            saved.append(agent_plots.message_ages(agent_arrays, path, title))
    if json_path:
        _write_json(json_path, summary)
        saved.append(json_path)
    return saved


def cmd_paper(args: argparse.Namespace) -> int:
    out = _writable_dir(args.out)
    _check_json_path(args.json)
    chosen = args.preset or list(presets.PRESETS)
    rows = paper.run_all(chosen, out, args.plant, progress=not args.quiet)
    print(paper.format_tables(rows))
    if args.json:
        _write_json(args.json, {"rows": rows})
    print(f"\nruns and plots saved under {out}")
    return 0


VALIDATE_DISTURBANCES = {
    "wind": (3.0, 0.0, 0.0),
    "gust_std": 0.5,
    "mass_scale": 1.1,
    "motor_tau": 0.03,
}
"""What ``mjdmpc validate --disturbed`` applies when no disturbance flag is given."""


def cmd_validate(args: argparse.Namespace) -> int:
    from mjdmpc.sim.mujoco_plant import Disturbances

    scn = scenario.load(args.scenario)
    out = _writable_dir(args.out)
    _check_json_path(args.json)
    kind = runner.ControllerKind(args.controller)
    fleet = {"vehicle": args.vehicle, "limits_from_vehicle": args.limits == "from-vehicle"}
    requests = [
        runner.RunRequest(scn, kind, args.preset, "kinematic", args.t_max, **fleet),
        runner.RunRequest(scn, kind, args.preset, "mujoco", args.t_max, **fleet),
    ]
    disturbed = _disturbances(args)
    if disturbed is None and args.disturbed:
        disturbed = Disturbances(**VALIDATE_DISTURBANCES)
    if disturbed is not None:
        requests.append(
            runner.RunRequest(
                scn, kind, args.preset, "mujoco", args.t_max, disturbed, args.seed, **fleet
            )
        )
    for warning in requests[0].preflight():
        log.warning("%s", warning)
    runs, rows, status = {}, [], 0
    with interrupt.StopRequest() as stop:
        for req in requests:
            run = runner.execute(req, progress=not args.quiet, stop=stop)
            status = max(status, run_status(run))
            runner.save_run(run, out, req.stem)
            label = req.plant + (" + disturbances" if req.disturbances is not None else "")
            runs[label] = run.recorder.arrays()
            row = run.summary()
            row["label"] = label
            rows.append(row)
            if run.error:
                print(f"{label}: {run.error}", file=sys.stderr)
            if stop.is_set():
                break
    if stop.is_set():
        print(f"interrupted after the {label} run; its recording is saved", file=sys.stderr)
        status = stop.exit_status or 130
    print(validate.format_side_by_side(rows))
    first, *others = runs
    path = plots.trajectories(
        runs[first],
        out / f"{scn.name}-{kind.value}-validate.png",
        f"{scn.name}, {kind.value} MPC: {' vs '.join(runs)}",
        others={k: runs[k] for k in others},
        label=first,
    )
    print(f"\nplot: {path}")
    if args.json:
        _write_json(args.json, {"rows": rows})
    return status


def cmd_bench(args: argparse.Namespace) -> int:
    out = _writable_dir(args.out)
    _check_json_path(args.json)
    sizes = tuple(
        (c, tuple(n for n in ns if args.max_n is None or n <= args.max_n))
        for c, ns in bench.SWAP_SIZES.items()
    )
    settings = bench.BenchSettings(
        args.preset, args.wall_limit, args.t_max, sizes, isolate=not args.in_process, load=args.load
    )
    rows = bench.run(settings, progress=not args.quiet)
    print()
    print(bench.format_report(rows))
    print(f"\nplot: {bench.plot(rows, out / 'bench-compute-time.png')}")
    if args.json:
        _write_json(
            args.json,
            {
                "settings": {
                    "preset": settings.preset,
                    "wall_limit_s": settings.wall_limit_s,
                    "t_max": settings.t_max,
                    "load": settings.load,
                    "isolate": settings.isolate,
                },
                "rows": rows,
            },
        )
    return 0


def cmd_scenarios(args: argparse.Namespace) -> int:
    for name, text in scenario.BUILTINS.items():
        print(f"{name:10} {text}")
    print("\ngenerated families (e.g. swap-20, grid-10, random-30-s4):")
    for name, text in families.DESCRIPTIONS.items():
        print(f"{name:17} {text}")
    print("\npresets:")
    for p in presets.PRESETS.values():
        default = " (default)" if p.name == presets.DEFAULT_PRESET else ""
        print(f"{p.name:10} {p.summary}{default}")
    return 0


def _add_flight_arguments(parser: argparse.ArgumentParser) -> None:
    """SCENARIO, --controller, --preset and --t-max, as ``run`` and ``validate`` take them."""
    parser.add_argument("scenario", help="a built-in name (see `mjdmpc scenarios`) or a .toml file")
    parser.add_argument(
        "--controller",
        choices=[k.value for k in runner.ControllerKind],
        default="distributed",
        help="which MPC (default: distributed)",
    )
    parser.add_argument(
        "--preset",
        choices=sorted(presets.PRESETS),
        default=presets.DEFAULT_PRESET,
        help=f"parameter preset (default: {presets.DEFAULT_PRESET})",
    )
    parser.add_argument(
        "--t-max",
        type=positive_float,
        default=60.0,
        dest="t_max",
        help="time limit [s] (default: 60)",
    )
    vehicles_cli.add_vehicle_arguments(parser)


def _add_output_arguments(parser: argparse.ArgumentParser, out: str, json_help: str) -> None:
    """--out, --json and --quiet."""
    parser.add_argument(
        "--out", type=Path, default=Path(out), help=f"output folder (default: {out})"
    )
    parser.add_argument("--json", type=Path, help=json_help)
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


EXIT_STATUS = """exit status:
  0    every UAV arrived and settled
  1    the run ended on its time or wall limit, failed, or could not start
  2    usage error (a bad flag, scenario file or model)
  130  interrupted by Ctrl-C (SIGINT), 143 by SIGTERM: the run stops after the step in
       progress and saves what it recorded"""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mjdmpc",
        description="Centralized and distributed MPC for multiple UAVs (Mansouri et al.), "
        "a testbed.",
        epilog=EXIT_STATUS,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    run = sub.add_parser(
        "run",
        help="fly one scenario and save the run",
        description="Fly one scenario in closed loop and save the run "
        "(.npz + .json) and its plots.",
        epilog=EXIT_STATUS,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _add_flight_arguments(run)
    run.add_argument(
        "--plant",
        type=_plant_name,
        default="kinematic",
        metavar="{kinematic,mujoco,mavlink:URL}",
        help="what the MPC flies (default: kinematic); mavlink:URL flies the vehicles behind "
        "a MAVLink link, e.g. `mjdmpc sitl` or a PX4/ArduPilot SITL",
    )
    run.add_argument(
        "--solver",
        choices=[s.value for s in Solver],
        default=Solver.AUTO.value,
        help="the solver: native (distributed, decentralized: compiled Gauss-Newton, batched; "
        "centralized: a compiled interior-point method, IPOPT where it does not converge), "
        "gauss-newton (the agents' Gauss-Newton in Python), ipopt (the reference); auto: "
        "native where a C compiler works (default: auto)",
    )
    run.add_argument(
        "--hold",
        type=non_negative_float,
        default=2.0,
        metavar="S",
        help="keep flying S seconds after every UAV is within r_goal before the run counts as "
        "settled (default: 2)",
    )
    run.add_argument(
        "--d-margin",
        type=non_negative_float,
        metavar="M",
        help="the margin [m] the MPC adds to D, in place of the preset's (safe: 0.3); vehicles "
        "that lag the plan need more: the summary's prediction_error_m says how much "
        "(docs/mavlink.md: 0.6 for PX4)",
    )
    _add_output_arguments(run, "runs", "also write the JSON summary here")
    _add_plant_arguments(run, "MuJoCo plant disturbances (with --plant mujoco)")
    mavlink_plant.add_arguments(run)
    agents_cli.add_arguments(run)
    stream.add_arguments(run)
    frames.add_video_arguments(run)
    run.set_defaults(func=cmd_run)

    pap = sub.add_parser(
        "paper",
        help="reproduce Tables II and III",
        description="Run the paper's 2- to 5-UAV cases with the centralized "
        "and distributed MPC and print Tables II and III beside "
        "the paper's numbers.",
    )
    pap.add_argument(
        "--preset",
        choices=sorted(presets.PRESETS),
        action="append",
        help="only this preset (repeatable; default: all)",
    )
    pap.add_argument("--plant", choices=("kinematic", "mujoco"), default="kinematic")
    _add_output_arguments(pap, "runs/paper", "write {'rows': [...]} here")
    pap.set_defaults(func=cmd_paper)

    val = sub.add_parser(
        "validate",
        help="the same scenario on the kinematic and MuJoCo plants",
        description="Fly one scenario on the kinematic plant and on MuJoCo "
        "(and with disturbances when asked) and print the "
        "metrics side by side, with a plot of the trajectories.",
        epilog=EXIT_STATUS.replace("the run", "a run"),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _add_flight_arguments(val)
    val.add_argument(
        "--disturbed",
        action="store_true",
        help="add a disturbed MuJoCo run (default: --wind 3,0,0 --gust-std 0.5 "
        "--mass-scale 1.1 --motor-lag 0.03, or those the flags below give)",
    )
    _add_output_arguments(val, "runs/validate", "write {'rows': [...]} here")
    _add_plant_arguments(val, "disturbances of the disturbed MuJoCo run (imply --disturbed)")
    val.set_defaults(func=cmd_validate)

    ben = sub.add_parser(
        "bench",
        help="per-step compute time by number of UAVs, with the outcome of each run",
        description="Closed-loop runs of the paper cases (Table II form) and of swap-N for "
        "growing N with the centralized and distributed MPC; prints per-step compute time, "
        "growth exponents and each run's outcome.",
    )
    ben.add_argument("--preset", choices=sorted(presets.PRESETS), default=presets.DEFAULT_PRESET)
    ben.add_argument(
        "--wall-limit",
        type=positive_float,
        default=60.0,
        metavar="S",
        help="wall time allowed to one run [s] (default: 60; swap-N above 100 UAVs gets N/100 "
        "times it)",
    )
    ben.add_argument(
        "--t-max",
        type=positive_float,
        default=40.0,
        dest="t_max",
        help="simulated time limit of one run [s] (default: 40)",
    )
    ben.add_argument("--max-n", type=positive_int, metavar="N", help="skip swap sizes above N")
    ben.add_argument(
        "--load",
        type=positive_int,
        default=0,
        metavar="K",
        help="also run every case beside K CPU-bound processes (always stopped at the end) and "
        "print each loaded row's median step over its quiet run's (default: quiet runs only)",
    )
    ben.add_argument(
        "--in-process",
        action="store_true",
        help="run every case in this process instead of a fresh process each (faster to start; "
        "the peak RSS column is then this process's peak so far)",
    )
    _add_output_arguments(ben, "runs/bench", "write {'settings':..., 'rows': [...]} here")
    ben.set_defaults(func=cmd_bench)

    sitl_cli.register(sub)
    agents_cli.register(sub)
    campaign_cli.register(sub)
    frames.register(sub)
    vehicles_cli.register(sub)

    scn = sub.add_parser("scenarios", help="list the built-in scenarios and presets")
    scn.set_defaults(func=cmd_scenarios)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    args = build_parser().parse_args(argv)
    if not getattr(args, "quiet", False):  # say so when a first use compiles a solver
        logging.getLogger("controllers.solvers.native").setLevel(logging.INFO)
    try:
        return args.func(args)
    except (CliError, ValueError, BridgeError, RenderSetupError, CompilerError) as e:
        print(f"mjdmpc {args.command}: error: {e}", file=sys.stderr)
        return 2
    except TimeoutError as e:  # a vehicle that does not answer: the run cannot start
        print(f"mjdmpc {args.command}: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"mjdmpc {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
