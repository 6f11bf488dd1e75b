"""``cgvf-agent``: one robot as its own process. Thin: parse, wire, call ``agent.agent.run``."""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from collections.abc import Sequence
from typing import Any

from cgvf.networked import SafetyConfig
from swarm.cli_common import (
    OneLineParser,
    add_common_arguments,
    add_epoch_arguments,
    add_flag,
    add_scenario_arguments,
    setup_logging,
)
from swarm.clock import PendingEpochClock, StartTimeout, SwarmClock
from swarm.scenario import ScenarioError, load_scenario
from swarm.zenoh_session import add_zenoh_arguments, init_zenoh_logging, zenoh_config_from_args

from .agent import AgentConfig, run

DESCRIPTION = "One CGVF robot as its own process."


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="cgvf-agent", description=DESCRIPTION)
    return _add_arguments(parser)


def register(subparsers: Any) -> argparse.ArgumentParser:
    """``cgvf agent``: the same process as ``cgvf-agent``."""
    parser: argparse.ArgumentParser = subparsers.add_parser("agent", description=DESCRIPTION)
    _add_arguments(parser)
    parser.set_defaults(func=run_args)
    return parser


def _add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    add_scenario_arguments(parser, scenario_help="scenario TOML (the launcher passes the resolved one)")
    parser.add_argument("--id", type=int, required=True, help="this robot's id")
    add_epoch_arguments(parser)
    add_flag(parser, "--duration-s", aliases=("--duration",), type=float, default=None, metavar="S",
             help="stop at this swarm time [s] (default: the scenario's run.duration_s)")
    parser.add_argument("--vehicles", choices=("ideal", "mavlink"), default=None,
                        help="ideal: integrate the command itself; mavlink: command a vehicle through "
                             "the bridge (default: the scenario's swarm.vehicles)")
    add_flag(parser, "--control-rate-hz", aliases=("--control-rate",), type=float, default=None, metavar="HZ",
             help="control loop rate [Hz] (default: the scenario's swarm.control_rate_hz)")
    add_flag(parser, "--publish-rate-hz", aliases=("--publish-rate",), type=float, default=None, metavar="HZ",
             help="state publication rate [Hz] (default: the scenario's swarm.publish_rate_hz)")
    add_flag(parser, "--neighbour-timeout-s", aliases=("--neighbour-timeout",), type=float, default=None,
             metavar="S", help="drop silent neighbours after this long [s] "
                               "(default: the scenario's swarm.neighbour_timeout_s)")
    add_flag(parser, "--pose-timeout-s", aliases=("--pose-timeout",), type=float, default=None, metavar="S",
             help="mavlink: a vehicle pose older than this zeroes the command [s]")
    add_flag(parser, "--join-listen-s", aliases=("--join-listen",), type=float, default=None, metavar="S",
             help="a robot starting late listens this long before it joins [s] "
                  "(default: 2 x neighbour timeout)")
    add_flag(parser, "--substep-s", aliases=("--substep",), type=float, default=None, metavar="S",
             help="inner integration step [s] (default: the scenario's swarm.substep_s)")
    parser.add_argument("--gap-rate", type=float, default=None, metavar="PER_S",
                        help="gain of the safety rule on the pair gap [1/s]")
    parser.add_argument(
        "--clock-offset-s", type=float, default=0.0, metavar="S",
        help="for tests: add this to every clock reading [s], as if this machine's clock were off",
    )  # fmt: skip
    parser.add_argument(
        "--shared-clock", action="store_true",
        help="every peer shares this machine's clock (cgvf up on one machine): do not measure their "
        "offsets; [swarm] clock_offset_bound_s still applies",
    )  # fmt: skip
    add_common_arguments(parser)
    add_zenoh_arguments(parser)
    return parser


def agent_config_from_args(args: argparse.Namespace) -> AgentConfig:
    """The agent's config: the scenario, with the command line's overrides."""
    overrides = {}
    if args.swarm is not None:
        overrides["swarm.id"] = args.swarm
    scenario = load_scenario(args.scenario, case=args.case, overrides=overrides or None)
    swarm = scenario.swarm
    defaults = SafetyConfig()
    timeout = args.neighbour_timeout_s or swarm.neighbour_timeout_s
    safety = SafetyConfig(
        substep_s=args.substep_s if args.substep_s is not None else swarm.substep_s,
        gap_rate=args.gap_rate if args.gap_rate is not None else defaults.gap_rate,
        promise_window_s=timeout,
    )
    vehicles = args.vehicles or swarm.vehicles
    return AgentConfig(
        robot_id=args.id,
        scenario=scenario,
        duration_s=args.duration_s if args.duration_s is not None else scenario.run.duration_s,
        vehicles=vehicles,
        control_rate_hz=args.control_rate_hz or swarm.control_rate_hz,
        publish_rate_hz=args.publish_rate_hz or swarm.publish_rate_hz,
        neighbour_timeout_s=timeout,
        safety=safety,
        diagnostics_rate_hz=swarm.diagnostics_rate_hz,
        tick_phase=swarm.tick_phase,
        vehicle_lag_s=scenario.mavlink.lag_compensated_s if vehicles == "mavlink" else 0.0,
        vehicle_delay_s=scenario.mavlink.command_delay_s if vehicles == "mavlink" else 0.0,
        measure_clocks=not args.shared_clock,
        **({"pose_timeout_s": args.pose_timeout_s} if args.pose_timeout_s is not None else {}),
        **({"join_listen_s": args.join_listen_s} if args.join_listen_s is not None else {}),
    )


def main(argv: Sequence[str] | None = None) -> int:
    from swarm.procs import enable_stack_dumps

    enable_stack_dumps()
    return run_args(build_parser().parse_args(argv))


def run_args(args: argparse.Namespace) -> int:
    """Run the agent for parsed arguments; returns the exit status."""
    import zenoh

    setup_logging(args, "agent-%(process)d")
    init_zenoh_logging()  # Zenoh's own warnings and errors into this process's log
    try:
        cfg = agent_config_from_args(args)
        zconf = zenoh_config_from_args(args)
        SwarmClock(0.0, offset_s=args.clock_offset_s)  # a bad offset is bad input: exit 2, one line
    except (ScenarioError, ValueError, OSError) as error:
        print(f"cgvf-agent: {str(error).splitlines()[0]}", file=sys.stderr)
        return 2
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    if args.clock_offset_s:
        logging.getLogger("cgvf.agent").warning(
            "clock offset by %+g s (--clock-offset-s, tests)", args.clock_offset_s
        )
    clock: SwarmClock | PendingEpochClock
    try:
        if args.epoch is not None:
            clock = SwarmClock(args.epoch, offset_s=args.clock_offset_s)
        else:
            clock = PendingEpochClock(args.start_timeout_s, offset_s=args.clock_offset_s)
    except ValueError as error:
        print(f"cgvf-agent: --epoch/--start-timeout-s/--clock-offset-s: {error}", file=sys.stderr)
        return 2
    with zenoh.open(zconf) as session:
        try:
            counters = run(cfg, session, clock, stop)
        except StartTimeout as error:
            print(f"cgvf-agent {cfg.robot_id}: {error}", file=sys.stderr)
            return 1
    logging.getLogger("cgvf.agent").info(
        "robot %d done: %d ticks, %d missed deadlines, %.2f s coasted, %d neighbours dropped, "
        "%d diagnostics and stats queued for the recorder, %d sent, %d dropped (outbox full), "
        "%d commands unsent (no subscriber)",
        cfg.robot_id,
        counters.ticks,
        counters.missed_deadlines,
        counters.coasted_s,
        counters.neighbours_dropped,
        counters.diagnostics_queued,
        counters.diagnostics_sent,
        counters.diagnostics_dropped,
        counters.commands_unwatched,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
