"""The swarm's meeting point: a Zenoh session in router mode inside a Python process.

On one machine the launcher starts ``cgvf router`` and every other process connects to it as a
client; no separate ``zenohd`` binary is needed. The router only forwards: it decodes nothing.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from types import FrameType
from typing import Any

import zenoh

from swarm.zenoh_session import DEFAULT_ROUTER_ENDPOINT, zenoh_config


def run_router(
    listen_endpoints: Sequence[str],
    stop_event: threading.Event,
    config_file: str | Path | None = None,
    connect_endpoints: Sequence[str] | None = None,
    on_ready: Callable[[], None] | None = None,
) -> None:
    """Serve as the Zenoh router until ``stop_event`` is set.

    Parameters
    ----------
    listen_endpoints : list of str
        E.g. ``["tcp/127.0.0.1:7447"]``; loopback by default so a run is private to the machine.
    stop_event : threading.Event
        Set it (signal handler, test) to close the session and return.
    config_file : path, optional
        Zenoh JSON5 file to start from (the endpoints above still apply).
    connect_endpoints : list of str, optional
        Other routers to connect to (several machines).
    on_ready : callable, optional
        Called once the session is open and listening.
    """
    config = zenoh_config(mode="router", listen=list(listen_endpoints), connect=connect_endpoints,
                          config_file=config_file)
    with zenoh.open(config):
        if on_ready is not None:
            on_ready()
        stop_event.wait()


def register(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``cgvf router`` to the top-level CLI's subparsers; the handler is ``args.func(args) -> int``."""
    parser: argparse.ArgumentParser = subparsers.add_parser(
        "router", help="run the swarm's Zenoh meeting point (router mode, no separate binary)",
        description="Run a Zenoh router in this process until SIGINT/SIGTERM.")
    parser.add_argument("--listen", action="append", metavar="ENDPOINT", default=None,
                        help=f"endpoint to listen on, repeatable (default {DEFAULT_ROUTER_ENDPOINT})")
    parser.add_argument("--connect", action="append", metavar="ENDPOINT", default=None,
                        help="another router to connect to, repeatable")
    parser.add_argument("--zenoh-config", metavar="FILE", default=None, help="Zenoh JSON5 config file")
    parser.set_defaults(func=main_from_args)
    return parser


def main_from_args(args: argparse.Namespace) -> int:
    """Run the router for parsed ``cgvf router`` arguments; returns the exit status."""
    stop = threading.Event()

    def _stop(signum: int, frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    listen = args.listen or [DEFAULT_ROUTER_ENDPOINT]

    def _ready() -> None:
        # The launcher waits for this line (or polls the port) before starting clients.
        print(f"router ready on {' '.join(listen)}", flush=True)

    try:
        run_router(listen, stop, config_file=args.zenoh_config, connect_endpoints=args.connect,
                   on_ready=_ready)
    except (ValueError, zenoh.ZError) as error:
        print(f"cgvf router: {error}", file=sys.stderr)
        return 2
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m lab.router`` (for when the top-level CLI is not at hand)."""
    parser = argparse.ArgumentParser(prog="cgvf")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["router", *(sys.argv[1:] if argv is None else argv)])
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
