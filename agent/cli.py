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
from swarm.clock import PendingEpochClock, StartTimeout, SwarmClock
from swarm.scenario import ScenarioError, load_scenario
from swarm.zenoh_session import add_zenoh_arguments
from swarm.zenoh_session import config_from_args as zenoh_config_from_args

from .agent import AgentConfig, run


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cgvf-agent", description="One CGVF robot as its own process.")
    return _add_arguments(parser)


def register(subparsers: Any) -> argparse.ArgumentParser:
    """``cgvf agent``: the same process as ``cgvf-agent``."""
    parser: argparse.ArgumentParser = subparsers.add_parser(
        "agent", description="One CGVF robot as its own process."
    )
    _add_arguments(parser)
    parser.set_defaults(func=run_args)
    return parser


def _add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    parser.add_argument(
        "--scenario", required=True, help="scenario TOML (the launcher passes the resolved one)"
    )
    parser.add_argument("--case", default=None, help="case of the scenario")
    parser.add_argument("--id", type=int, required=True, help="this robot's id")
    parser.add_argument("--swarm", default=None, help="swarm id (default: the scenario's)")
    parser.add_argument(
        "--epoch",
        type=float,
        default=None,
        help="time.time() of swarm time 0; skips the start barrier (default: the target announces it)",
    )
    parser.add_argument(
        "--start-timeout", type=float, default=300.0, help="give up when no epoch is announced in [s]"
    )
    parser.add_argument("--duration", type=float, default=None, help="stop at this swarm time [s]")
    parser.add_argument("--vehicles", choices=("ideal", "mavlink"), default=None)
    parser.add_argument("--control-rate", type=float, default=None, help="control loop rate [Hz]")
    parser.add_argument("--publish-rate", type=float, default=None, help="state publication rate [Hz]")
    parser.add_argument(
        "--neighbour-timeout", type=float, default=None, help="drop silent neighbours after [s]"
    )
    parser.add_argument(
        "--pose-timeout", type=float, default=None, help="mavlink: pose age that zeroes the command [s]"
    )
    parser.add_argument(
        "--join-listen", type=float, default=None,
        help="a robot starting late listens this long before it joins [s] (default: 2 x neighbour timeout)",
    )  # fmt: skip
    parser.add_argument("--substep", type=float, default=None, help="inner integration step [s]")
    parser.add_argument("--gap-rate", type=float, default=None, help="safety rule gain [1/s]")
    parser.add_argument("--log-level", default="INFO")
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
    timeout = args.neighbour_timeout or swarm.neighbour_timeout_s
    safety = SafetyConfig(
        substep_s=args.substep if args.substep is not None else swarm.substep_s,
        gap_rate=args.gap_rate if args.gap_rate is not None else defaults.gap_rate,
        promise_window_s=timeout,
    )
    vehicles = args.vehicles or swarm.vehicles
    return AgentConfig(
        robot_id=args.id,
        scenario=scenario,
        duration_s=args.duration if args.duration is not None else scenario.run.duration_s,
        vehicles=vehicles,
        control_rate_hz=args.control_rate or swarm.control_rate_hz,
        publish_rate_hz=args.publish_rate or swarm.publish_rate_hz,
        neighbour_timeout_s=timeout,
        safety=safety,
        diagnostics_rate_hz=swarm.diagnostics_rate_hz,
        vehicle_lag_s=scenario.mavlink.lag_compensated_s if vehicles == "mavlink" else 0.0,
        **({"pose_timeout_s": args.pose_timeout} if args.pose_timeout is not None else {}),
        **({"join_listen_s": args.join_listen} if args.join_listen is not None else {}),
    )


def main(argv: Sequence[str] | None = None) -> int:
    from swarm.procs import enable_stack_dumps

    enable_stack_dumps()
    return run_args(build_parser().parse_args(argv))


def run_args(args: argparse.Namespace) -> int:
    """Run the agent for parsed arguments; returns the exit status."""
    import zenoh

    logging.basicConfig(
        level=args.log_level.upper(), format="%(asctime)s agent-%(process)d %(levelname)s %(message)s"
    )
    try:
        cfg = agent_config_from_args(args)
        zconf = zenoh_config_from_args(args)
    except (ScenarioError, ValueError, OSError) as error:
        print(f"cgvf-agent: {str(error).splitlines()[0]}", file=sys.stderr)
        return 2
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    clock: SwarmClock | PendingEpochClock
    try:
        clock = SwarmClock(args.epoch) if args.epoch is not None else PendingEpochClock(args.start_timeout)
    except ValueError as error:
        print(f"cgvf-agent: --epoch/--start-timeout: {error}", file=sys.stderr)
        return 2
    with zenoh.open(zconf) as session:
        try:
            counters = run(cfg, session, clock, stop)
        except StartTimeout as error:
            print(f"cgvf-agent {cfg.robot_id}: {error}", file=sys.stderr)
            return 1
    logging.getLogger("cgvf.agent").info(
        "robot %d done: %d ticks, %d missed deadlines, %.2f s coasted, %d neighbours dropped",
        cfg.robot_id,
        counters.ticks,
        counters.missed_deadlines,
        counters.coasted_s,
        counters.neighbours_dropped,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
