"""The command line of agent processes: ``mjdmpc run --agents ...`` and ``mjdmpc agent``.

``add_arguments(run)`` adds the flags of ``mjdmpc run`` and ``settings_from_args(args)`` turns
them into the ``RunRequest.agents`` object (None: agents in the plant's process, as before);
``register(sub)`` adds ``mjdmpc agent SCENARIO --id I``, one agent started on its own (another
machine: docs/agents.md). ``python -m mjdmpc.agents`` runs that command without ``mjdmpc``.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

from controllers.solvers.nlp import Solver
from mjdmpc import presets, scenario
from mjdmpc.agents import transport
from mjdmpc.agents.faults import DropAgent, FaultSettings
from mjdmpc.agents.node import AgentNode, PlantSilent
from mjdmpc.agents.proxy import ProcessAgents
from mjdmpc.agents.settings import Clock, Launch, TeamSettings
from mjdmpc.arguments import non_negative_float

log = logging.getLogger(__name__)

IN_PROCESS = "inprocess"


def _positive(text: str) -> float:
    value = non_negative_float(text)
    if value == 0:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return value


def _probability(text: str) -> float:
    value = non_negative_float(text)
    if value >= 1:
        raise argparse.ArgumentTypeError(f"expected a probability in [0, 1), got {text!r}")
    return value


def _uav_number(text: str) -> int:
    """``--id I`` (1-based, the UAV's number) as the agent's 0-based index."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a UAV number >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"UAVs count from 1, got {text!r}")
    return value - 1


def _drop(text: str) -> DropAgent:
    try:
        return DropAgent.parse(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _add_team_arguments(g: argparse._ArgumentGroup) -> None:
    """The flags plant and agents must agree on (and the Zenoh endpoints)."""
    g.add_argument(
        "--clock",
        choices=[c.value for c in Clock],
        default=Clock.LOCKSTEP.value,
        help="lockstep: the plant waits for every input, rounds of a simulated radio (a "
        "fault-free run equals the in-process one); realtime: T_c = 0.2 s of wall clock per "
        "step, rounds with deadlines, late messages count as missing (default: lockstep)",
    )
    g.add_argument(
        "--loss", type=_probability, default=0.0, metavar="P", help="per-link message loss"
    )
    g.add_argument(
        "--delay-ms", type=non_negative_float, default=0.0, metavar="D", help="message delay [ms]"
    )
    g.add_argument(
        "--jitter-ms",
        type=non_negative_float,
        default=0.0,
        metavar="J",
        help="each delay uniform in D +- J [ms]",
    )
    g.add_argument(
        "--run-name",
        default="run",
        metavar="NAME",
        help="the run's name in the key expressions mjdmpc/NAME/... (default: run)",
    )
    g.add_argument(
        "--zenoh-host",
        default=transport.DEFAULT_HOST,
        metavar="HOST",
        help=f"the one-host mesh's address (default: {transport.DEFAULT_HOST})",
    )
    g.add_argument(
        "--zenoh-port",
        type=int,
        default=transport.DEFAULT_PORT,
        metavar="PORT",
        help="the plant listens on PORT, agent i on PORT + 1 + i "
        f"(default: {transport.DEFAULT_PORT})",
    )
    g.add_argument(
        "--zenoh-listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="this process's own endpoint, e.g. tcp/0.0.0.0:7447 (instead of the mesh's)",
    )
    g.add_argument(
        "--zenoh-connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="another process's endpoint, tcp/HOST:PORT (repeat for each; instead of the mesh's)",
    )
    g.add_argument(
        "--round-ms",
        type=_positive,
        metavar="MS",
        help="one Jacobi round [ms] (default: T_c / P_max, less 20 ms of margin in realtime)",
    )
    g.add_argument(
        "--input-hold-ms",
        type=non_negative_float,
        default=200.0,
        metavar="MS",
        help="realtime: a UAV whose agent's input is late keeps its last one this long, then "
        "its failsafe brakes it to a hover until inputs come in time (default: 200)",
    )
    g.add_argument(
        "--v-stale",
        type=_positive,
        metavar="M/S",
        help="widen a stale neighbour's separation by this speed x its age "
        "(default: sqrt(3) v_max)",
    )
    g.add_argument(
        "--startup-timeout",
        type=_positive,
        default=120.0,
        metavar="S",
        help="longest wait for every agent to be up [s] (default: 120)",
    )
    g.add_argument(
        "--step-timeout",
        type=_positive,
        default=60.0,
        metavar="S",
        help="lockstep: longest wait for one step's inputs or one round's messages [s] "
        "(default: 60)",
    )
    g.add_argument(
        "--plant-timeout",
        type=_positive,
        default=60.0,
        metavar="S",
        help="longest an agent waits for its next state [s] (default: 60)",
    )


def _team_settings(args: argparse.Namespace, drop: DropAgent | None) -> TeamSettings:
    faults = FaultSettings(
        loss=args.loss,
        delay_s=args.delay_ms * 1e-3,
        jitter_s=args.jitter_ms * 1e-3,
        drop_agent=drop,
        seed=args.seed,
    )
    return TeamSettings(
        scenario=args.scenario,
        preset=args.preset,
        solver=args.solver,
        run=args.run_name,
        clock=Clock(args.clock),
        faults=faults,
        host=args.zenoh_host,
        port=args.zenoh_port,
        listen=tuple(args.zenoh_listen),
        connect=tuple(args.zenoh_connect),
        round_s=None if args.round_ms is None else args.round_ms * 1e-3,
        v_stale=args.v_stale,
        startup_timeout_s=args.startup_timeout,
        step_timeout_s=args.step_timeout,
        plant_timeout_s=args.plant_timeout,
        input_hold_s=args.input_hold_ms * 1e-3,
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags of ``mjdmpc run`` for agents in processes of their own."""
    g = parser.add_argument_group("agent processes (distributed MPC; --seed seeds the faults too)")
    g.add_argument(
        "--agents",
        choices=[IN_PROCESS] + [launch.value for launch in Launch],
        default=IN_PROCESS,
        help="where the agents run: inprocess (all in this process), processes (one process "
        "per UAV, predictions over Zenoh), external (started on their own with `mjdmpc agent`; "
        "the run waits for them) (default: inprocess)",
    )
    _add_team_arguments(g)
    g.add_argument(
        "--drop-agent",
        type=_drop,
        metavar="I@T",
        help="kill UAV I's agent process (UAVs count from 1) at simulated time T [s]; its UAV "
        "brakes and hovers",
    )
    g.add_argument(
        "--agents-report",
        type=Path,
        metavar="FILE",
        help="write the message summary and records here (.json) and the plot of message "
        "ages beside it",
    )
    g.add_argument(
        "--agents-log-dir",
        type=Path,
        metavar="DIR",
        help="where spawned agents write their output (default: a temporary folder)",
    )


def settings_from_args(args: argparse.Namespace) -> ProcessAgents | None:
    """The ``RunRequest.agents`` the flags ask for (None: in this process); ValueError names
    the flag and the value."""
    if args.agents == IN_PROCESS:
        return None
    if args.controller != "distributed":
        raise ValueError(
            f"--agents {args.agents}: needs --controller distributed, got {args.controller!r}"
        )
    launch = Launch(args.agents)
    if launch is Launch.PROCESSES and (args.zenoh_listen or args.zenoh_connect):
        raise ValueError(
            "--agents processes: the spawned agents use the one-host mesh of --zenoh-host and "
            "--zenoh-port; --zenoh-listen/--zenoh-connect are for --agents external"
        )
    settings = _team_settings(args, args.drop_agent)
    return ProcessAgents(settings, launch, args.agents_log_dir, args.agents_report)


def _add_agent_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", help="a built-in name (see `mjdmpc scenarios`) or a .toml file")
    parser.add_argument(
        "--id",
        type=_uav_number,
        required=True,
        metavar="I",
        help="the agent: UAV I of the scenario, counted from 1 as plots and videos count",
    )
    parser.add_argument(
        "--preset",
        choices=sorted(presets.PRESETS),
        default=presets.DEFAULT_PRESET,
        help=f"parameter preset (default: {presets.DEFAULT_PRESET})",
    )
    parser.add_argument(
        "--solver",
        choices=[s.value for s in Solver],
        default=Solver.AUTO.value,
        help="the agent's solver, as `mjdmpc run --solver` (default: auto)",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the faults (default: 0)")
    parser.add_argument("-v", "--verbose", action="store_true", help="log at INFO")
    _add_team_arguments(parser.add_argument_group("team (as the plant's `mjdmpc run`)"))


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Adds ``mjdmpc agent`` to the ``mjdmpc`` command's subparsers."""
    parser = subparsers.add_parser(
        "agent",
        help="one UAV's distributed MPC agent, on its own (e.g. on another computer)",
        description="Run one agent of the distributed MPC: it receives its UAV's state from "
        "the plant (`mjdmpc run SCENARIO --agents external`) and its neighbours' predictions "
        "over Zenoh, and publishes its input. Exits 0 when the plant ends the run, 1 when the "
        "plant is silent, 2 for a usage error (a taken endpoint included).",
    )
    _add_agent_arguments(parser)
    parser.set_defaults(func=cmd_agent)
    return parser


def cmd_agent(args: argparse.Namespace) -> int:
    """Runs one agent until the plant stops it."""
    if args.verbose:
        logging.getLogger("mjdmpc.agents").setLevel(logging.INFO)
    scn = scenario.load(args.scenario)
    p = presets.get(args.preset)
    params, limits = scn.apply(p.params_for("distributed"), p.limits)
    settings = _team_settings(args, None)
    node = AgentNode(args.id, scn.goals, params, limits, settings)
    node.run()
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m mjdmpc.agents SCENARIO --id I ...``."""
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    parser = argparse.ArgumentParser(prog="python -m mjdmpc.agents", description=__doc__)
    _add_agent_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return cmd_agent(args)
    except (ValueError, transport.EndpointInUse) as e:
        print(f"mjdmpc agent {args.id + 1}: error: {e}", file=sys.stderr)
        return 2
    except PlantSilent as e:
        print(f"mjdmpc agent {args.id + 1}: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
