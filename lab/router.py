"""The swarm's meeting point: a Zenoh session in router mode inside a Python process.

On one machine the launcher starts ``cgvf router`` and every other process connects to it as a
client; no separate ``zenohd`` binary is needed. The router only forwards: it decodes nothing.

With a run's security config (``-c DIR/zenoh/router.json5``, written by ``cgvf up``
or by ``cgvf router --write-security``) it admits only the run's members and enforces their
access rules (swarm/zenoh_security.py, docs/SECURITY.md). Such a router refuses a plaintext
endpoint off loopback: a password and the swarm's traffic cross other machines' links only
inside TLS. Without one it admits anyone, and says so on stderr.
"""

from __future__ import annotations

import argparse
import ipaddress
import json
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from types import FrameType
from typing import Any

import zenoh

from swarm.zenoh_session import DEFAULT_ROUTER_ENDPOINT, check_endpoint, init_zenoh_logging, zenoh_config

_PLAINTEXT = ("tcp", "udp", "ws", "quic")
"""Protocols a router given credentials refuses off loopback. quic is encrypted, but a router's
config here does not say whether its peers must present certificates of the run's CA, so it is
held to the same rule; the host routers of ``cgvf up --hosts --host-transport quic`` do require
them (mutual TLS over QUIC, lab/netns.py) and are configured there, not through this check."""


def is_loopback_endpoint(endpoint: str) -> bool:
    """True for ``proto/127.x.x.x:port``, ``proto/[::1]:port`` and ``proto/localhost:port``."""
    host = check_endpoint(endpoint).split("/", 1)[1].split("#", 1)[0].rpartition(":")[0].strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a DNS name other than localhost may resolve anywhere


def check_secured_endpoints(endpoints: Sequence[str], where: str) -> None:
    """Refuse, naming ``where``, a plaintext endpoint that is not on loopback."""
    for endpoint in endpoints:
        protocol = endpoint.split("/", 1)[0]
        if protocol in _PLAINTEXT and not is_loopback_endpoint(endpoint):
            raise ValueError(f"{where}: {endpoint} is plaintext off loopback; with the run's security "
                             f"files use tls/{endpoint.split('/', 1)[1]} (docs/SECURITY.md)")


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
    if json.loads(config.get_json("transport/auth/usrpwd/dictionary_file")):
        check_secured_endpoints(json.loads(config.get_json("listen/endpoints")), "router listen")
        check_secured_endpoints(json.loads(config.get_json("connect/endpoints")), "router connect")
    else:
        print("cgvf router: no credentials configured: any client that reaches this router is admitted "
              "(pass a run's -c/--config router.json5)", file=sys.stderr, flush=True)
    with zenoh.open(config):
        if on_ready is not None:
            on_ready()
        stop_event.wait()


def register(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``cgvf router`` to the top-level CLI's subparsers; the handler is ``args.func(args) -> int``."""
    parser: argparse.ArgumentParser = subparsers.add_parser(
        "router", help="run the swarm's Zenoh meeting point (router mode, no separate binary)",
        description="Run a Zenoh router in this process until SIGINT/SIGTERM.")
    from swarm.cli_common import add_common_arguments
    from swarm.zenoh_session import add_zenoh_arguments

    # -e/--connect: other routers (several machines); -c/--config: e.g. a run's zenoh/router.json5
    add_zenoh_arguments(parser, default_mode="router", mode_flag=False, timeout_flag=False)
    add_common_arguments(parser)
    writer = parser.add_argument_group(
        "writing a swarm's security files (several machines), then exiting",
        "e.g. cgvf router --write-security DIR --swarm ID --ids 0-21 --host 10.0.0.1 --host 10.0.0.2")
    writer.add_argument("--write-security", metavar="DIR", type=Path, default=None,
                        help="write DIR/zenoh/ (credentials, rules, per-run CA and TLS certificates)")
    writer.add_argument("--swarm", default=None, help="swarm id (the scenario's [swarm] id)")
    writer.add_argument("--ids", default=None, help="robot ids, e.g. 0-21")
    writer.add_argument("--mavlink", action="store_true", help="the swarm has a bridge and pose/cmd keys")
    writer.add_argument("--host", action="append", default=None, metavar="ADDRESS",
                        help="an address (IP or DNS name) a router is reached at, repeatable; "
                             "the routers' certificate names every one")
    parser.set_defaults(func=main_from_args)
    return parser


def write_security_from_args(args: argparse.Namespace) -> int:
    """``cgvf router --write-security DIR ...``: write the files, print where, exit."""
    from swarm.ids import parse_ids
    from swarm.zenoh_security import swarm_members, write_run_security

    try:
        if args.swarm is None or args.ids is None or not args.host:
            raise ValueError("--write-security: needs --swarm, --ids and at least one --host")
        ids = parse_ids(args.ids)
        hosts = list(args.host)
        endpoints = args.listen or [f"tls/{h if ':' not in h else f'[{h}]'}:7447" for h in hosts[:1]]
        check_secured_endpoints(endpoints, "--listen")
        members = swarm_members(args.swarm, ids, args.mavlink)
        args.write_security.mkdir(parents=True, exist_ok=True)
        security = write_run_security(args.write_security, args.swarm, members, endpoints, tls=True,
                                      router_hosts=["127.0.0.1", "localhost", *hosts])
    except (ValueError, RuntimeError, OSError) as error:
        print(f"cgvf router: {error}", file=sys.stderr)
        return 2
    print(f"wrote {security.directory}: router.json5 for each machine's router, one config per process")
    return 0


def main_from_args(args: argparse.Namespace) -> int:
    """Run the router for parsed ``cgvf router`` arguments; returns the exit status."""
    from swarm.cli_common import setup_logging

    setup_logging(args, "router")
    init_zenoh_logging()  # Zenoh's own warnings and errors into this process's log
    if args.write_security is not None:
        return write_security_from_args(args)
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
    from swarm.cli_common import OneLineParser

    parser = OneLineParser(prog="cgvf")
    register(parser.add_subparsers(dest="command", required=True, parser_class=OneLineParser))
    args = parser.parse_args(["router", *(sys.argv[1:] if argv is None else argv)])
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
