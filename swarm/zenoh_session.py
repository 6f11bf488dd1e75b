"""The one place every process's Zenoh configuration is built (from explicit arguments or the CLI).

Defaults are chosen for a swarm on one machine, where the launcher provides a router as the
meeting point (``bench/bench_latency.py``, numbers in bench/README.md: router + clients scales,
a full peer mesh does not):

- ``client`` (agents, target, recorder, bridges): connect to ``tcp/127.0.0.1:7447``, listen on
  nothing, gossip off (a client has nobody to gossip with: everything goes through the router).
- ``router``: listen on ``tcp/127.0.0.1:7447`` (loopback only unless told otherwise).
- ``peer``: listen on ``tcp/127.0.0.1:0`` (an ephemeral loopback port) and find other peers through
  gossip via whatever it connects to.
- Multicast scouting is off in every mode: runs on one machine must not find strangers' sessions
  on the LAN (or each other's, when two runs share a machine).

Nothing is read from the environment (no ``ZENOH_CONFIG``); a config file is used only when passed.
A config file may hold credentials (``cgvf up`` writes one per process, swarm/zenoh_security.py):
such a file is refused unless only its owner can read it, and the files it names (password
dictionary, certificates, keys) are resolved relative to the file's own directory, so a run's
``zenoh/`` directory can be copied to another machine as it is.

Zenoh's threads are configured by the environment of the process, before its first session
(``ZENOH_RUNTIME``, read by the Rust library): :func:`child_environment` is what the launcher
gives its children, :data:`CHILD_RUNTIME` the setting (bench/README.md, "Zenoh's own cost").
Zenoh's own log (the Rust library's warnings and errors: a link it cannot reach, a transport it
closes) is printed when ``RUST_LOG`` sets a level, as for any Zenoh program
(:func:`init_zenoh_logging`, which every process calls before its first session; under
``cgvf up`` it lands in the process's log file, and the children inherit the variable).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import stat
from collections.abc import Mapping, Sequence
from pathlib import Path

import zenoh

MODES = ("client", "peer", "router")
DEFAULT_ROUTER_ENDPOINT = "tcp/127.0.0.1:7447"
_DEFAULT_PEER_LISTEN = "tcp/127.0.0.1:0"
_FILE_KEYS = (
    "transport/auth/usrpwd/dictionary_file",
    "transport/link/tls/root_ca_certificate",
    "transport/link/tls/listen_private_key",
    "transport/link/tls/listen_certificate",
    "transport/link/tls/connect_private_key",
    "transport/link/tls/connect_certificate",
)
"""Config entries that name a file: a relative name is relative to the config file's directory."""
_SECRET_MARKERS = ("password", "private_key")
CLIENT_RETRY = "{period_init_ms: 250, period_max_ms: 1000, period_increase_factor: 2}"
"""``connect/retry`` of a client: how soon it tries its router again once the link is lost. A client
session of zenoh 1.x reconnects by itself and declares its subscribers, publishers and liveliness
tokens again (tests/integration/test_zenoh_reconnect.py); Zenoh's default backs off to 4 s between
attempts, so a restarted router would leave the swarm deaf for up to 4 s after it is back. Here a
client retries within a second at most (a few SYNs a second to loopback while the router is down)."""
CHILD_RUNTIME = "(rx: (handover: app), acc: (handover: app), net: (handover: app))"
"""``ZENOH_RUNTIME`` for the swarm's processes: the receive, accept and network runtimes hand
their work to the application runtime, so a client has one pool of worker threads instead of
four. A process publishing and hearing a few kB/s gains nothing from parallel runtimes and pays
for their wake-ups; ``tx`` keeps its own thread, so sending never waits behind receiving."""
_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream", "unixpipe", "serial", "vsock")


def init_zenoh_logging() -> None:
    """Print the Zenoh library's log when ``RUST_LOG`` asks for it, as any Zenoh program does.

    Without this call zenoh-python prints nothing of its own, whatever ``RUST_LOG`` says. Its log
    goes to stdout (zenoh-python's choice), which ``cgvf up`` writes to the process's log file
    with its stderr. Without ``RUST_LOG`` nothing changes: a process's stdout keeps only its own
    lines (``router ready``, a report). Colours are kept for a terminal only: stdout not being
    one, ``NO_COLOR`` is set, so a log file holds no escape codes. Calling it again changes nothing.
    """
    import sys

    if not os.environ.get("RUST_LOG"):
        return
    if not sys.stdout.isatty():
        os.environ.setdefault("NO_COLOR", "1")
    zenoh.try_init_log_from_env()


def check_endpoint(endpoint: str, where: str = "endpoint") -> str:
    """Return ``endpoint`` if it looks like ``proto/address`` (e.g. ``tcp/127.0.0.1:7447``).

    Raises
    ------
    ValueError
        Naming ``where`` and the bad value.
    """
    if not isinstance(endpoint, str) or "/" not in endpoint:
        raise ValueError(f"{where}: must look like tcp/127.0.0.1:7447, got {endpoint!r}")
    protocol, address = endpoint.split("/", 1)
    if protocol not in _PROTOCOLS or not address:
        raise ValueError(
            f"{where}: unknown protocol {protocol!r} in {endpoint!r} (one of {', '.join(_PROTOCOLS)})")
    if protocol in ("tcp", "udp", "tls", "quic"):
        host, _, port = address.split("#", 1)[0].rpartition(":")
        if not host or not port.isdigit() or not 0 <= int(port) <= 65535:
            raise ValueError(f"{where}: needs host:port, got {endpoint!r}")
    return endpoint


def read_config_file(
    path: str | Path, flag: str = "zenoh config file (-c/--config/--zenoh-config)"
) -> zenoh.Config:
    """The Zenoh config in ``path``, with the files it names resolved against its directory.

    Raises
    ------
    ValueError
        Naming ``flag`` when the file is missing, not a regular file, not valid, or holds a
        password or private key and is readable by anyone but its owner.
    """
    path = Path(path)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW)
    except OSError as exc:
        raise ValueError(f"{flag}: cannot open {str(path)!r}: {exc.strerror}") from None
    with os.fdopen(fd, "r", encoding="utf-8", errors="replace") as f:
        info = os.fstat(f.fileno())  # what was checked is what is read
        if not stat.S_ISREG(info.st_mode):
            raise ValueError(f"{flag}: {str(path)!r} is not a regular file")
        text = f.read()
    mode = stat.S_IMODE(info.st_mode)
    if mode & 0o077 and any(marker in text for marker in _SECRET_MARKERS):
        raise ValueError(f"{flag}: {str(path)!r} holds credentials and has mode {mode:04o}; "
                         "it must be readable by its owner only (chmod 600)")
    try:
        config = zenoh.Config.from_json5(text)
    except zenoh.ZError as exc:
        raise ValueError(f"{flag}: {str(path)!r} is not a valid Zenoh config: {exc}") from None
    for key in _FILE_KEYS:
        name = json.loads(config.get_json(key))
        if isinstance(name, str) and name and not Path(name).is_absolute():
            config.insert_json5(key, json.dumps(str(path.resolve().parent / name)))
    return config


def zenoh_config(
    mode: str | None = None,
    connect: Sequence[str] | None = None,
    listen: Sequence[str] | None = None,
    config_file: str | Path | None = None,
    multicast_scouting: bool | None = False,
    connect_timeout_s: float | None = None,
) -> zenoh.Config:
    """Build a Zenoh configuration.

    Parameters
    ----------
    mode : {"client", "peer", "router"}, optional
        Default ``"client"``, or the config file's mode when a file is given.
    connect : list of str, optional
        Endpoints to connect to. Default for a client without a file: the local router.
    listen : list of str, optional
        Endpoints to listen on. Defaults: router ``tcp/127.0.0.1:7447``, peer ``tcp/127.0.0.1:0``,
        client none.
    config_file : path, optional
        A Zenoh JSON5 config file to start from (:func:`read_config_file`); the other arguments,
        when given, override it.
    multicast_scouting : bool or None
        Default False; None leaves the file's (or Zenoh's) setting alone.
    connect_timeout_s : float, optional
        How long opening the session may retry the connect endpoints [s] (e.g. while the launcher's
        router is still starting); None keeps Zenoh's default (a client fails at once).

    Raises
    ------
    ValueError
        On a bad mode or endpoint, naming the argument.
    """
    if mode is not None and mode not in MODES:
        raise ValueError(f"zenoh mode: must be one of {', '.join(MODES)}, got {mode!r}")
    if config_file is not None:
        config = read_config_file(config_file)
        if mode is None:
            mode = json.loads(config.get_json("mode")) or "peer"  # Zenoh's own default mode
    else:
        config = zenoh.Config()
        mode = mode or "client"
        if connect is None and mode == "client":
            connect = [DEFAULT_ROUTER_ENDPOINT]
        if listen is None:
            listen = {"router": [DEFAULT_ROUTER_ENDPOINT], "peer": [_DEFAULT_PEER_LISTEN], "client": []}[mode]
        if mode == "client":
            config.insert_json5("scouting/gossip/enabled", "false")
    config.insert_json5("mode", json.dumps(mode))
    if connect is not None:
        endpoints = [check_endpoint(e, "zenoh connect") for e in connect]
        config.insert_json5("connect/endpoints", json.dumps(endpoints))
    if listen is not None:
        endpoints = [check_endpoint(e, "zenoh listen") for e in listen]
        config.insert_json5("listen/endpoints", json.dumps(endpoints))
    if mode == "client":
        config.insert_json5("connect/retry", CLIENT_RETRY)
    if multicast_scouting is not None:
        config.insert_json5("scouting/multicast/enabled", json.dumps(bool(multicast_scouting)))
    if connect_timeout_s is not None:
        if not connect_timeout_s >= 0:
            raise ValueError(f"zenoh connect timeout: must be >= 0 s, got {connect_timeout_s!r}")
        config.insert_json5("connect/timeout_ms", json.dumps(int(connect_timeout_s * 1000)))
    return config


def add_zenoh_arguments(
    parser: argparse.ArgumentParser, default_mode: str = "client", *, mode_flag: bool = True,
    timeout_flag: bool = True,
) -> None:
    """Add Zenoh's own flags (its tools' short forms) to a process's parser.

    ``-e/--connect``, ``-l/--listen``, ``-c/--config``, ``-m/--mode`` (``mode_flag``) and
    ``--connect-timeout-s`` (``timeout_flag``; a router, which has the mode fixed and only accepts,
    takes neither); the older ``--zenoh-config``, ``--zenoh-mode`` and
    ``--zenoh-connect-timeout`` stay accepted (hidden). :func:`zenoh_config_from_args` reads them.
    """
    from swarm.cli_common import add_flag

    group = parser.add_argument_group("zenoh")
    connect_default = f"default: {DEFAULT_ROUTER_ENDPOINT}" if default_mode == "client" else "default: none"
    group.add_argument("-e", "--connect", action="append", metavar="ENDPOINT", default=None,
                       help=f"endpoint to connect to, repeatable ({connect_default})")
    listen_defaults = {"router": DEFAULT_ROUTER_ENDPOINT, "peer": _DEFAULT_PEER_LISTEN}
    listen_default = listen_defaults.get(default_mode, "none")
    group.add_argument("-l", "--listen", action="append", metavar="ENDPOINT", default=None,
                       help=f"endpoint to listen on, repeatable (default: {listen_default})")
    add_flag(group, "-c", "--config", aliases=("--zenoh-config",), dest="zenoh_config", metavar="FILE",
             default=None,
             help="Zenoh JSON5 config file to start from, e.g. the credentials cgvf up writes "
                  "(mode 0600 if it holds any); the other zenoh flags override it")
    if mode_flag:
        add_flag(group, "-m", "--mode", aliases=("--zenoh-mode",), dest="zenoh_mode", choices=MODES,
                 default=None, help=f"session mode (default: {default_mode}, or the config file's)")
    if timeout_flag:
        add_flag(group, "--connect-timeout-s", aliases=("--zenoh-connect-timeout",),
                 dest="zenoh_connect_timeout", type=float, metavar="S", default=None,
                 help="keep retrying the connect endpoints this long at start-up [s] (default: fail at once)")
    parser.set_defaults(_zenoh_default_mode=default_mode)


def config_from_args(args: argparse.Namespace) -> zenoh.Config:
    """The Zenoh config for a namespace parsed by a parser given :func:`add_zenoh_arguments`."""
    mode = getattr(args, "zenoh_mode", None)
    if mode is None and args.zenoh_config is None:
        mode = getattr(args, "_zenoh_default_mode", "client")
    return zenoh_config(mode=mode, connect=args.connect, listen=args.listen, config_file=args.zenoh_config,
                        connect_timeout_s=getattr(args, "zenoh_connect_timeout", None))


zenoh_config_from_args = config_from_args
"""The name every entry point imports (the pair of :func:`add_zenoh_arguments`)."""


def child_environment(base: Mapping[str, str]) -> dict[str, str]:
    """``base`` with :data:`CHILD_RUNTIME` as ``ZENOH_RUNTIME``, unless ``base`` sets one itself."""
    env = dict(base)
    env.setdefault("ZENOH_RUNTIME", CHILD_RUNTIME)
    return env


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port that was free a moment ago (bound to port 0 and released)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return int(sock.getsockname()[1])


def tcp_endpoint(port: int, host: str = "127.0.0.1") -> str:
    """``tcp/<host>:<port>``."""
    return f"tcp/{host}:{port}"
