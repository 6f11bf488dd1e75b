"""``cgvf-target``: the virtual target's broadcast as its own process."""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

from swarm.barrier import (
    EPOCH_LEAD_S,
    EpochAnnouncer,
    ReadyWatcher,
    describe_missing,
    expected_ready,
    wait_ready,
)
from swarm.cli_common import (
    OneLineParser,
    add_common_arguments,
    add_epoch_arguments,
    add_flag,
    add_scenario_arguments,
    setup_logging,
)
from swarm.clock import PendingEpochClock
from swarm.clock_sync import serve_target_clock
from swarm.scenario import ScenarioError, load_scenario
from swarm.zenoh_session import add_zenoh_arguments, init_zenoh_logging, zenoh_config_from_args

from .target import TargetProcessConfig, run

DESCRIPTION = "Broadcast the virtual target Omega*(t)."


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="cgvf-target", description=DESCRIPTION)
    return _add_arguments(parser)


def register(subparsers: Any) -> argparse.ArgumentParser:
    """``cgvf target``: the same process as ``cgvf-target``."""
    parser: argparse.ArgumentParser = subparsers.add_parser("target", description=DESCRIPTION)
    _add_arguments(parser)
    parser.set_defaults(func=run_args)
    return parser


def _add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    add_scenario_arguments(parser, scenario_help="scenario TOML (the launcher passes the resolved one)")
    add_epoch_arguments(parser)
    parser.add_argument(
        "--barrier-roles",
        default=None,
        metavar="ROLES",
        help="comma-separated roles the barrier waits for (default: agent,recorder and in mavlink "
        "mode vehicle)",
    )
    add_flag(parser, "--duration-s", aliases=("--duration",), type=float, default=None, metavar="S",
             help="stop at this swarm time [s] (default: the scenario's run.duration_s)")
    add_flag(parser, "--rate-hz", aliases=("--rate",), type=float, default=None, metavar="HZ",
             help="broadcast rate [Hz] (default: the scenario's target.rate_hz)")
    add_common_arguments(parser)
    add_zenoh_arguments(parser)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    from swarm.procs import enable_stack_dumps

    enable_stack_dumps()
    return run_args(build_parser().parse_args(argv))


def run_args(args: argparse.Namespace) -> int:
    """Run the target for parsed arguments; returns the exit status."""
    import zenoh

    setup_logging(args, "target")
    init_zenoh_logging()  # Zenoh's own warnings and errors into this process's log
    try:
        overrides = {"swarm.id": args.swarm} if args.swarm else None
        scenario = load_scenario(args.scenario, case=args.case, overrides=overrides)
        cfg = TargetProcessConfig(
            scenario=scenario,
            rate_hz=args.rate_hz if args.rate_hz is not None else scenario.target.rate_hz,
            duration_s=args.duration_s if args.duration_s is not None else scenario.run.duration_s,
        )
        zconf = zenoh_config_from_args(args)
    except (ScenarioError, ValueError, OSError) as error:
        print(f"cgvf-target: {str(error).splitlines()[0]}", file=sys.stderr)
        return 2
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    log = logging.getLogger("cgvf.target")
    try:
        roles = None if args.barrier_roles is None else [r for r in args.barrier_roles.split(",") if r]
        expected = expected_ready(scenario, roles)
    except ValueError as error:
        print(f"cgvf-target: {error}", file=sys.stderr)
        return 2
    # The target's clock defines swarm time: it announces the epoch on it, and serves it from the
    # start so that every agent disciplines its own clock to it while the barrier waits.
    clock = PendingEpochClock()
    with zenoh.open(zconf) as session:
        clock_server = serve_target_clock(session, scenario.swarm.id, clock)
        try:
            if args.epoch is not None:
                epoch = args.epoch
            else:
                epoch_or_none = _barrier(
                    session, scenario.swarm.id, expected, args.start_timeout_s, stop, log, now=clock.wall_now
                )
                if epoch_or_none is None:
                    return 0 if stop.is_set() else 1
                epoch = epoch_or_none
            clock.set_epoch(epoch)
            # announced with --epoch too, so a process started without one still learns it
            announcer = EpochAnnouncer(session, scenario.swarm.id, epoch)
            try:
                sent = run(cfg, session, clock, stop, on_pre_epoch=announcer.publish)
            finally:
                announcer.close()
        finally:
            clock_server.close()
    log.info("target done: %d broadcasts", sent)
    return 0


def _barrier(
    session: Any,
    swarm: str,
    expected: set[tuple[str, int]],
    timeout_s: float,
    stop: threading.Event,
    log: logging.Logger,
    now: Callable[[], float] = time.time,
) -> float | None:
    """Wait for every expected ready token; the epoch to announce (``now() + EPOCH_LEAD_S``, on the
    target's clock), or None (timeout / stop)."""
    watcher = ReadyWatcher(session, swarm)
    try:
        log.info("start barrier: waiting for %s", describe_missing(expected))
        met = wait_ready(
            watcher, expected, timeout_s, stop,
            on_wait=lambda text: log.info("start barrier: waiting for %s", text),
        )  # fmt: skip
        if not met:
            if not stop.is_set():
                print(
                    f"cgvf-target: start barrier not met after {timeout_s:g} s: "
                    f"waiting for {watcher.describe(expected)}",
                    file=sys.stderr,
                )
            return None
    finally:
        watcher.close()
    epoch = now() + EPOCH_LEAD_S
    log.info("start barrier met (%d processes/vehicles ready): epoch in %.1f s", len(expected), EPOCH_LEAD_S)
    return epoch


if __name__ == "__main__":
    sys.exit(main())
