"""``cgvf-target``: the virtual target's broadcast as its own process."""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
import time
from collections.abc import Sequence
from typing import Any

from swarm.clock import SwarmClock
from swarm.scenario import ScenarioError, load_scenario
from swarm.zenoh_session import add_zenoh_arguments
from swarm.zenoh_session import config_from_args as zenoh_config_from_args

from .target import TargetConfig, run


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="cgvf-target", description="Broadcast the virtual target Omega*(t)."
    )
    return _add_arguments(parser)


def register(subparsers: Any) -> argparse.ArgumentParser:
    """``cgvf target``: the same process as ``cgvf-target``."""
    parser: argparse.ArgumentParser = subparsers.add_parser(
        "target", description="Broadcast the virtual target."
    )
    _add_arguments(parser)
    parser.set_defaults(func=run_args)
    return parser


def _add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    parser.add_argument("--scenario", required=True)
    parser.add_argument("--case", default=None)
    parser.add_argument("--swarm", default=None, help="swarm id (default: the scenario's)")
    parser.add_argument(
        "--epoch", type=float, default=None, help="time.time() of swarm time 0 (default: now + 2 s)"
    )
    parser.add_argument("--duration", type=float, default=None, help="stop at this swarm time [s]")
    parser.add_argument(
        "--rate", type=float, default=None, help="broadcast rate [Hz] (default: target.rate_hz)"
    )
    add_zenoh_arguments(parser)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    from swarm.procs import enable_stack_dumps

    enable_stack_dumps()
    return run_args(build_parser().parse_args(argv))


def run_args(args: argparse.Namespace) -> int:
    """Run the target for parsed arguments; returns the exit status."""
    import zenoh

    logging.basicConfig(level=logging.INFO, format="%(asctime)s target %(levelname)s %(message)s")
    try:
        overrides = {"swarm.id": args.swarm} if args.swarm else None
        scenario = load_scenario(args.scenario, case=args.case, overrides=overrides)
        cfg = TargetConfig(
            scenario=scenario,
            rate_hz=args.rate if args.rate is not None else scenario.target.rate_hz,
            duration_s=args.duration if args.duration is not None else scenario.run.duration_s,
        )
        zconf = zenoh_config_from_args(args)
    except (ScenarioError, ValueError, OSError) as error:
        print(f"cgvf-target: {str(error).splitlines()[0]}", file=sys.stderr)
        return 2
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    epoch = args.epoch if args.epoch is not None else time.time() + 2.0
    with zenoh.open(zconf) as session:
        sent = run(cfg, session, SwarmClock(epoch), stop)
    logging.getLogger("cgvf.target").info("target done: %d broadcasts", sent)
    return 0


if __name__ == "__main__":
    sys.exit(main())
