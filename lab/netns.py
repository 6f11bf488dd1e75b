"""Several hosts on one machine: Linux network namespaces joined by a bridge, with kernel loss.

``cgvf up --hosts K`` splits a run over K *host namespaces*. Each host namespace has one veth
whose peer sits in a *bridge namespace*, where a Linux bridge joins them: a switched LAN of K
machines, with nothing of it in the machine's own namespace. Addresses come only from the
loopback range, ``127.<run octet>.0.<k+1>/24`` on host k's veth (``route_localnet=1`` lets the
kernel route them off ``lo``); no private or public address is ever assigned, not even inside a
namespace, so no packet of a run can leave the machine.

Kernel loss (``--host-loss P``) is one nftables rule in the bridge namespace's ``bridge`` family
forward hook, ``numgen random mod 1000 < P*1000 drop``: every frame between two hosts crosses
it exactly once, TCP's ACKs and retransmissions included. Traffic inside one host (a client to
its own router) never reaches the bridge and is never dropped. This kernel has no netem, so
delay between hosts is the in-app link model's (``--host-delay``), not the kernel's.

TCP between hosts is tuned per route by default (:meth:`HostPlan.tuning_commands`: ``rto_min``,
``quickack``, linear thin-stream timeouts), since with Linux's defaults a lost segment stalls
every later message between two routers for at least 200 ms; ``transport="quic"`` peers the
routers over QUIC instead (docs/NETWORKED.md, "Across hosts").

Security between hosts (issue 8): :meth:`HostNetwork.open` makes a CA for the run alone and one
certificate per host's router (its address as IP SAN); routers listen and connect only with
mutual TLS, so a namespace on the bridge without the run's certificates cannot join. Clients
never cross the network: each reaches its own host's router on a Unix socket in ``STATE_DIR``
(mode 0700). Everything of a run under ``STATE_DIR`` is named ``<run>-...`` and removed with it.

Names start with :data:`PREFIX` and the run id (``cgvf-<run>-h<k>``, ``cgvf-<run>-br``; veths
``cv<run>h<k>``/``cv<run>b<k>``, within the 15-character limit of interface names), and a
state file ``STATE_DIR/<run>.json`` names the owner's pid and start time. Teardown deletes the
namespaces (their veths, bridge and nftables tables go with them). Three ways it happens:

- :class:`HostNetwork` leaving its ``with`` block, by return or exception;
- its reaper: a small process, started detached, that blocks reading a pipe whose only write
  end the owner holds. When the owner dies, even by SIGKILL, the kernel closes that end, the
  reaper reads EOF, kills what still runs in the run's namespaces and deletes them;
- :func:`cleanup_leftovers` (run at every ``HostNetwork`` start): removes any run whose owner
  is dead, e.g. when the reaper was itself killed.

Needs root (CAP_NET_ADMIN, and ``ip netns`` mounts under /run/netns); without it
:class:`HostNetwork` raises :class:`NetnsError` with a one-line message that says so.
"""

from __future__ import annotations

import json
import os
import re
import secrets
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

PREFIX = "cgvf"
"""Every namespace of a run is named ``cgvf-<run id>-...``; cleanup only ever touches those."""
STATE_DIR = Path("/run/cgvf-netns")
_RUN_ID_RE = re.compile(r"^[0-9a-f]{6}$")
_NS_RE = re.compile(rf"^{PREFIX}-([0-9a-f]{{6}})-(h\d+|br)$")
MAX_HOSTS = 64
_COMMAND_TIMEOUT_S = 20.0
TUNED_RTO_MIN_MS = 5
"""``rto_min`` of the tuned route between hosts [ms] (Linux's default minimum is 200 ms)."""
LINK_TRANSPORTS = ("tls", "quic")
"""Transports the routers can peer over between hosts; both are mutually authenticated with the
run's CA (``transport/link/tls`` configures the TLS of either)."""


class NetnsError(RuntimeError):
    """The host namespaces could not be created (or the caller may not create them)."""


# ---------------------------------------------------------------------------------------------
# The plan: names, addresses, commands (pure)


@dataclass(frozen=True)
class HostPlan:
    """Names and addresses of one run's namespaces; pure, nothing is created here.

    Parameters
    ----------
    run_id : str
        Six lowercase hex digits.
    hosts : int
        Number of host namespaces K, 1 <= K <= :data:`MAX_HOSTS`.
    """

    run_id: str
    hosts: int
    tcp_tuned: bool = True
    """Tune TCP on the route between hosts as a deployment over a lossy LAN would
    (:meth:`tuning_commands`); False keeps Linux's defaults (for measuring the difference)."""

    def __post_init__(self) -> None:
        if not isinstance(self.run_id, str) or not _RUN_ID_RE.match(self.run_id):
            raise ValueError(f"run_id: must be six lowercase hex digits, got {self.run_id!r}")
        if (
            isinstance(self.hosts, bool)
            or not isinstance(self.hosts, int)
            or not 1 <= self.hosts <= MAX_HOSTS
        ):
            raise ValueError(f"hosts: must be an integer in [1, {MAX_HOSTS}], got {self.hosts!r}")

    @property
    def octet(self) -> int:
        """Second octet of the run's 127.x.0.0/24, in [16, 254]: runs differ, and never 127.0.x.x
        (the machine's own loopback services live there)."""
        return 16 + int(self.run_id, 16) % 239

    @property
    def bridge_ns(self) -> str:
        return f"{PREFIX}-{self.run_id}-br"

    def host_ns(self, k: int) -> str:
        return f"{PREFIX}-{self.run_id}-h{self._check(k)}"

    def host_veth(self, k: int) -> str:
        return f"cv{self.run_id}h{self._check(k)}"

    def bridge_veth(self, k: int) -> str:
        return f"cv{self.run_id}b{self._check(k)}"

    def address(self, k: int) -> str:
        """Host k's address (on its veth), in 127.0.0.0/8."""
        return f"127.{self.octet}.0.{self._check(k) + 1}"

    @property
    def namespaces(self) -> list[str]:
        return [self.host_ns(k) for k in range(self.hosts)] + [self.bridge_ns]

    def exec_prefix(self, k: int) -> list[str]:
        """argv prefix that runs a command inside host k (``ip netns exec`` execs in place, so the
        pid, and a ``PR_SET_PDEATHSIG`` set before it, carry over to the command)."""
        return ["ip", "netns", "exec", self.host_ns(k)]

    def setup_commands(self) -> list[list[str]]:
        """The ``ip``/``sysctl`` commands that build the network, in order."""
        br = self.bridge_ns
        cmds: list[list[str]] = [["ip", "netns", "add", ns] for ns in self.namespaces]
        for ns in self.namespaces:
            # No IPv6: a veth would otherwise send link-local neighbour discovery, traffic to
            # addresses outside 127.0.0.0/8. Set before the veths exist, so "default" covers them.
            cmds.append(
                [
                    "ip",
                    "netns",
                    "exec",
                    ns,
                    "sysctl",
                    "-q",
                    "-w",
                    "net.ipv6.conf.all.disable_ipv6=1",
                    "net.ipv6.conf.default.disable_ipv6=1",
                ]
            )
        cmds += [
            ["ip", "-n", br, "link", "set", "lo", "up"],
            ["ip", "-n", br, "link", "add", "br0", "type", "bridge"],
            ["ip", "-n", br, "link", "set", "br0", "up"],
        ]
        for k in range(self.hosts):
            ns, veth, peer = self.host_ns(k), self.host_veth(k), self.bridge_veth(k)
            cmds += [
                # Both ends are created inside namespaces: nothing of a run is in the root namespace.
                ["ip", "link", "add", veth, "netns", ns, "type", "veth", "peer", "name", peer, "netns", br],
                ["ip", "-n", br, "link", "set", peer, "master", "br0"],
                ["ip", "-n", br, "link", "set", peer, "up"],
                ["ip", "netns", "exec", ns, "sysctl", "-q", "-w",
                 "net.ipv4.conf.all.route_localnet=1", f"net.ipv4.conf.{veth}.route_localnet=1"],
                ["ip", "-n", ns, "link", "set", "lo", "up"],
                ["ip", "-n", ns, "addr", "add", f"{self.address(k)}/24", "dev", veth],
                ["ip", "-n", ns, "link", "set", veth, "up"],
            ]  # fmt: skip
        if self.tcp_tuned:
            cmds += self.tuning_commands()
        return cmds

    def tuning_commands(self) -> list[list[str]]:
        """Per host: the route to the other hosts with ``rto_min`` :data:`TUNED_RTO_MIN_MS` and
        ``quickack``, and linear retransmission timeouts for thin streams.

        Why: a lost segment of TCP between routers holds every later message on the connection
        (head-of-line blocking) until its retransmission arrives, and Linux waits at least
        ``rto_min`` (200 ms by default, whatever the round trip) before retransmitting when too few
        segments follow it for fast retransmit, as with a 25 Hz state stream; ``quickack`` stops the
        receiver delaying its ACKs (up to 40 ms), which the sender's loss detection waits on. Both
        are per-route attributes, so only traffic between hosts changes. ``tcp_thin_linear_timeouts``
        keeps the timeout from doubling on the first losses of the same segment of a stream with few
        packets in flight. The sysctl is per namespace, like the route: nothing outside the run changes.
        """
        cmds: list[list[str]] = []
        for k in range(self.hosts):
            ns, veth = self.host_ns(k), self.host_veth(k)
            cmds += [
                ["ip", "-n", ns, "route", "replace", f"127.{self.octet}.0.0/24", "dev", veth,
                 "proto", "kernel", "scope", "link", "src", self.address(k),
                 "rto_min", f"{TUNED_RTO_MIN_MS}ms", "quickack", "1"],
                ["ip", "netns", "exec", ns, "sysctl", "-q", "-w", "net.ipv4.tcp_thin_linear_timeouts=1"],
            ]  # fmt: skip
        return cmds

    def _check(self, k: int) -> int:
        if isinstance(k, bool) or not isinstance(k, int) or not 0 <= k < self.hosts:
            raise ValueError(f"host: must be an integer in [0, {self.hosts - 1}], got {k!r}")
        return k


def loss_ruleset(loss: float) -> str:
    """nftables script for the bridge namespace: drop a fraction ``loss`` of forwarded frames.

    ``loss`` is rounded to the rule's resolution of 1/1000.
    """
    per_mille = loss_per_mille(loss)
    return (
        f"table bridge {PREFIX}_loss {{\n"
        "  chain forward_loss {\n"
        "    type filter hook forward priority 0; policy accept;\n"
        f"    numgen random mod 1000 < {per_mille} counter drop\n"
        "  }\n"
        "}\n"
    )


def loss_per_mille(loss: float) -> int:
    if isinstance(loss, bool) or not isinstance(loss, (int, float)) or not 0.0 <= loss <= 1.0:
        raise ValueError(f"host_loss: must be a probability in [0, 1], got {loss!r}")
    return round(loss * 1000)


@dataclass(frozen=True)
class Placement:
    """Which host namespace each process of a run lives in."""

    hosts: int
    agents: dict[int, int]
    target: int
    recorder: int

    def host_of(self, name: str) -> int:
        """Host of a launcher child by its name (``agent-<id>``, ``target``, ``recorder``, ...)."""
        if name.startswith("agent-"):
            return self.agents[int(name.removeprefix("agent-"))]
        if name == "recorder":
            return self.recorder
        return self.target  # target, and in mavlink mode the simhost and the bridge next to it

    def endpoint_host(self, endpoint: int | str) -> int:
        """Host of a link-model endpoint (a robot id, or ``"target"``)."""
        return self.target if endpoint == "target" else self.agents[int(endpoint)]


def plan_hosts(robot_ids: Sequence[int], hosts: int) -> Placement:
    """Agents round-robin over the hosts in id order; the target on host 0, the recorder on the
    last host, so that both the target's broadcast and the recorder's view cross the network
    whenever K > 1 (the recorder then sees what a ground station on another machine would)."""
    if isinstance(hosts, bool) or not isinstance(hosts, int) or not 1 <= hosts <= MAX_HOSTS:
        raise ValueError(f"hosts: must be an integer in [1, {MAX_HOSTS}], got {hosts!r}")
    ids = sorted(int(i) for i in robot_ids)
    return Placement(hosts, {rid: n % hosts for n, rid in enumerate(ids)}, target=0, recorder=hosts - 1)


def cross_host_link_overrides(
    placement: Placement, senders: Sequence[int | str], receivers: Sequence[int | str], delay_s: float
) -> list[dict[str, object]]:
    """``[[link.override]]`` tables giving every link between different hosts the in-app delay
    ``delay_s`` (the kernel here has no netem: delay between hosts is the link model's)."""
    if not delay_s >= 0:
        raise ValueError(f"host_delay_s: must be >= 0 s, got {delay_s!r}")
    return [
        {"from": s, "to": r, "delay_s": float(delay_s)}
        for s in senders
        for r in receivers
        if s != r and placement.endpoint_host(s) != placement.endpoint_host(r)
    ]


# ---------------------------------------------------------------------------------------------
# Running commands, owners, cleanup


def _run(argv: Sequence[str], check: bool = True, input_text: str | None = None) -> str:
    try:
        done = subprocess.run(
            list(argv), capture_output=True, text=True, timeout=_COMMAND_TIMEOUT_S, input=input_text
        )
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise NetnsError(f"{' '.join(argv)}: {exc}") from exc
    if check and done.returncode != 0:
        detail = (done.stderr.strip() or done.stdout.strip()).splitlines()
        raise NetnsError(f"{' '.join(argv)}: {detail[0] if detail else f'exit {done.returncode}'}")
    return done.stdout


def _process_start_ticks(pid: int) -> int | None:
    """Start time of ``pid`` (clock ticks since boot), None if no such process: with the pid it
    names a process uniquely, so a recycled pid is not mistaken for a live owner."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            stat = f.read()
    except OSError:
        return None
    fields = stat[stat.rfind(b")") + 2 :].split()
    if fields[0] in (b"Z", b"X"):
        return None
    return int(fields[19])


def _owner_alive(state: dict[str, object]) -> bool:
    pid, start = state.get("owner_pid"), state.get("owner_start_ticks")
    return isinstance(pid, int) and _process_start_ticks(pid) == start


def list_namespaces() -> list[str]:
    """Names of every network namespace ``ip netns`` knows."""
    out = _run(["ip", "netns", "list"], check=False)
    return [line.split()[0] for line in out.splitlines() if line.strip()]


def run_namespaces(run_id: str | None = None) -> dict[str, list[str]]:
    """This project's namespaces, by run id (all runs, or just ``run_id``)."""
    runs: dict[str, list[str]] = {}
    for name in list_namespaces():
        match = _NS_RE.match(name)
        if match and (run_id is None or match.group(1) == run_id):
            runs.setdefault(match.group(1), []).append(name)
    return runs


def _kill_namespace_processes(namespace: str) -> None:
    for line in _run(["ip", "netns", "pids", namespace], check=False).split():
        try:
            os.kill(int(line), signal.SIGKILL)
        except (ValueError, ProcessLookupError, PermissionError):
            pass


def remove_run(run_id: str) -> list[str]:
    """Kill whatever runs in ``run_id``'s namespaces, delete them and its state file; returns the
    namespaces deleted. Deleting a namespace destroys its veths, bridge and nftables tables."""
    names = run_namespaces(run_id).get(run_id, [])
    # Hosts first: their veths' peers leave the bridge namespace with them.
    names.sort(key=lambda n: n.endswith("-br"))
    for name in names:
        _kill_namespace_processes(name)
    for name in names:
        _run(["ip", "netns", "del", name], check=False)
    # The control socket, the lock file Zenoh keeps next to it (left when the router is killed
    # -9), and the state file last: while it exists the run is still known to cleanup.
    for path in sorted(STATE_DIR.glob(f"{run_id}-*")):
        if path.is_dir():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)
    (STATE_DIR / f"{run_id}.json").unlink(missing_ok=True)
    return names


def _read_state(run_id: str) -> dict[str, object] | None:
    try:
        data = json.loads((STATE_DIR / f"{run_id}.json").read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def cleanup_leftovers() -> list[str]:
    """Remove every run whose owner is dead (or unknown); returns the run ids removed.

    A run writes its state file before it creates its first namespace, so a namespace without a
    state file is a leftover, never a run being built.
    """
    removed = []
    run_ids = set(run_namespaces())
    if STATE_DIR.is_dir():
        run_ids |= {p.name[:6] for p in STATE_DIR.iterdir() if _RUN_ID_RE.match(p.name[:6])}
    for run_id in sorted(run_ids):
        state = _read_state(run_id)
        if state is not None and _owner_alive(state):
            continue
        remove_run(run_id)
        removed.append(run_id)
    return removed


def require_root(what: str = "cgvf up --hosts") -> None:
    """Raise :class:`NetnsError` unless this process can create network namespaces."""
    if os.geteuid() != 0:
        raise NetnsError(f"{what}: needs root (it creates network namespaces, veths and nftables tables)")
    for tool in ("ip",):
        if shutil.which(tool) is None:
            raise NetnsError(f"{what}: the {tool!r} command (iproute2) is not installed")


# ---------------------------------------------------------------------------------------------
# The context manager


class HostNetwork:
    """K host namespaces and a bridge namespace for one run, removed on exit whatever happens.

    Parameters
    ----------
    hosts : int
        Number of host namespaces.
    loss : float
        Fraction of frames between hosts the kernel drops (nftables), in [0, 1]; 0 adds no rule.
    run_id : str, optional
        Six hex digits; random by default.
    reaper : bool
        Start the reaper process that tears the run down if this process dies (default True).
    tcp_tuned : bool
        Tune TCP on the routes between hosts (:meth:`HostPlan.tuning_commands`; default True).
    transport : str
        What the routers peer over, one of :data:`LINK_TRANSPORTS`: ``"tls"`` (TLS over TCP,
        default) or ``"quic"`` (TLS 1.3 over UDP, with QUIC's own loss recovery); mutual TLS with
        the run's CA either way.

    Examples
    --------
    >>> with HostNetwork(hosts=2, loss=0.05) as net:                      # doctest: +SKIP
    ...     subprocess.run([*net.exec_prefix(0), "python", "server.py", net.address(0)])
    """

    def __init__(self, hosts: int, loss: float = 0.0, run_id: str | None = None, reaper: bool = True,
                 tcp_tuned: bool = True, transport: str = "tls") -> None:
        if transport not in LINK_TRANSPORTS:
            raise ValueError(
                f"host_transport: must be one of {', '.join(LINK_TRANSPORTS)}, got {transport!r}"
            )
        self.transport = transport
        self.plan = HostPlan(run_id or secrets.token_hex(3), hosts, tcp_tuned=tcp_tuned)
        self.loss = loss
        loss_per_mille(loss)  # validates
        self._reaper_enabled = reaper
        self.reaper: subprocess.Popen[bytes] | None = None
        self._reaper_write_fd: int | None = None
        self._open = False

    # conveniences that forward to the plan
    @property
    def run_id(self) -> str:
        return self.plan.run_id

    @property
    def hosts(self) -> int:
        return self.plan.hosts

    def address(self, k: int) -> str:
        return self.plan.address(k)

    def exec_prefix(self, k: int) -> list[str]:
        return self.plan.exec_prefix(k)

    @property
    def control_socket(self) -> Path:
        """Host 0's client socket: the machine's own namespace (the launcher) joins through it."""
        return self.client_socket(0)

    def client_socket(self, k: int) -> Path:
        """The Unix socket host k's router serves its own clients on. Only the run's user can
        reach it (``STATE_DIR`` is mode 0700), and no other host can: clients never cross the
        network, only routers do, over mutual TLS."""
        return STATE_DIR / f"{self.run_id}-h{self.plan._check(k)}.sock"

    def router_endpoint(self, k: int, port: int = 7447) -> str:
        """Where host k's router listens for the other hosts' routers (mutual TLS, over TCP or QUIC)."""
        return f"{self.transport}/{self.address(k)}:{port}"

    def router_config_file(self, k: int) -> Path:
        """Host k's router's Zenoh config (its TLS identity and the run's CA), written by :meth:`open`."""
        return self.tls_dir / f"router-{self.plan._check(k)}.json5"

    @property
    def tls_dir(self) -> Path:
        return STATE_DIR / f"{self.run_id}-tls"

    def __enter__(self) -> HostNetwork:
        self.open()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def open(self) -> None:
        """Create the namespaces (after removing leftovers of dead runs); idempotent."""
        if self._open:
            return
        require_root()
        if self.loss > 0 and shutil.which("nft") is None:
            raise NetnsError(
                "cgvf up --host-loss: the 'nft' command is not installed (apt-get install nftables)"
            )
        cleanup_leftovers()
        STATE_DIR.mkdir(mode=0o700, parents=True, exist_ok=True)
        state = {
            "owner_pid": os.getpid(),
            "owner_start_ticks": _process_start_ticks(os.getpid()),
            "hosts": self.hosts,
            "namespaces": self.plan.namespaces,
        }
        (STATE_DIR / f"{self.run_id}.json").write_text(json.dumps(state))
        self._open = True
        try:
            if self._reaper_enabled:
                self._start_reaper()
            for argv in self.plan.setup_commands():
                _run(argv)
            if self.loss > 0:
                self.set_loss(self.loss)
            self._write_router_tls()
        except BaseException:
            self.close()
            raise

    def set_loss(self, loss: float) -> None:
        """Replace the kernel loss between hosts (0 removes the rule)."""
        per_mille = loss_per_mille(loss)
        br = self.plan.bridge_ns
        _run(["ip", "netns", "exec", br, "nft", "delete", "table", "bridge", f"{PREFIX}_loss"], check=False)
        if per_mille > 0:
            _run(["ip", "netns", "exec", br, "nft", "-f", "-"], input_text=loss_ruleset(loss))
        self.loss = loss

    def loss_counter(self) -> int:
        """Frames dropped so far by the loss rule (0 without one)."""
        out = _run(
            ["ip", "netns", "exec", self.plan.bridge_ns, "nft", "list", "table", "bridge", f"{PREFIX}_loss"],
            check=False,
        )
        match = re.search(r"counter packets (\d+)", out)
        return int(match.group(1)) if match else 0

    def close(self) -> None:
        """Delete the run's namespaces (and so its veths, bridge, tables); stop the reaper."""
        if not self._open:
            return
        self._open = False
        remove_run(self.run_id)
        if self._reaper_write_fd is not None:
            os.close(self._reaper_write_fd)  # EOF: the reaper finds nothing left and exits
            self._reaper_write_fd = None
        if self.reaper is not None:
            try:
                self.reaper.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                self.reaper.kill()
                self.reaper.wait()

    def _write_router_tls(self) -> None:
        """A CA for this run only and one certificate per host's router (its address as IP SAN),
        so the routers authenticate each other (mutual TLS) and nothing without the run's
        certificates joins them. Files are mode 0600 in a 0700 directory; the CA's key is deleted
        once the certificates are signed. Generated with the ``openssl`` command."""
        if shutil.which("openssl") is None:
            raise NetnsError("cgvf up --hosts: the 'openssl' command is not installed (router certificates)")
        d = self.tls_dir
        d.mkdir(mode=0o700)
        old_umask = os.umask(0o077)
        try:
            ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes"]
            _run(
                [
                    "openssl",
                    "req",
                    "-x509",
                    *ec,
                    "-keyout",
                    str(d / "ca.key"),
                    "-out",
                    str(d / "ca.pem"),
                    "-days",
                    "2",
                    "-subj",
                    f"/CN=cgvf-run-{self.run_id}-ca",
                ]
            )
            for k in range(self.hosts):
                key, csr, cert, ext = (d / f"router-{k}.{x}" for x in ("key", "csr", "pem", "ext"))
                _run(
                    [
                        "openssl",
                        "req",
                        *ec,
                        "-keyout",
                        str(key),
                        "-out",
                        str(csr),
                        "-subj",
                        f"/CN=cgvf-run-{self.run_id}-router-{k}",
                    ]
                )
                ext.write_text(
                    f"subjectAltName=IP:{self.address(k)}\nbasicConstraints=CA:FALSE\n"
                    "extendedKeyUsage=serverAuth,clientAuth\n"
                )
                _run(
                    [
                        "openssl",
                        "x509",
                        "-req",
                        "-in",
                        str(csr),
                        "-CA",
                        str(d / "ca.pem"),
                        "-CAkey",
                        str(d / "ca.key"),
                        "-CAcreateserial",
                        "-out",
                        str(cert),
                        "-days",
                        "2",
                        "-extfile",
                        str(ext),
                    ]
                )
                tls = {
                    "root_ca_certificate": str(d / "ca.pem"),
                    "listen_private_key": str(key),
                    "listen_certificate": str(cert),
                    "connect_private_key": str(key),
                    "connect_certificate": str(cert),
                    "enable_mtls": True,
                    "verify_name_on_connect": True,
                }
                config = {"mode": "router", "transport": {"link": {"tls": tls}}}
                self.router_config_file(k).write_text(json.dumps(config, indent=2))
            (d / "ca.key").unlink()
        finally:
            os.umask(old_umask)

    def _start_reaper(self) -> None:
        read_fd, write_fd = os.pipe()
        try:
            # Detached (own session, no death signal): it must outlive us to clean up after us.
            # close_fds (Popen's default) keeps the write end out of every other child we start.
            self.reaper = subprocess.Popen(
                [sys.executable, str(Path(__file__).resolve()), "reap", self.run_id],
                stdin=read_fd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                start_new_session=True,
            )  # fmt: skip
        finally:
            os.close(read_fd)
        os.set_inheritable(write_fd, False)
        self._reaper_write_fd = write_fd


def _reap(run_id: str) -> int:
    """The reaper's body: wait for the owner's pipe to close, then remove the run if still there."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a Ctrl-C is the owner's to handle
    while sys.stdin.buffer.read(4096):
        pass
    if not _RUN_ID_RE.match(run_id):
        return 2
    # The owner's children die by their death signal; give them a moment, then remove the rest.
    time.sleep(0.2)
    if run_namespaces(run_id) or (STATE_DIR / f"{run_id}.json").exists():
        remove_run(run_id)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python lab/netns.py reap RUN`` (the reaper) or ``python lab/netns.py cleanup``."""
    args = list(sys.argv[1:] if argv is None else argv)
    if args[:1] == ["reap"] and len(args) == 2:
        return _reap(args[1])
    if args == ["cleanup"]:
        try:
            require_root("cleanup")
        except NetnsError as exc:
            print(exc, file=sys.stderr)
            return 2
        for run_id in cleanup_leftovers():
            print(f"removed leftover run {run_id}")
        return 0
    print("usage: netns.py cleanup | reap RUN_ID", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
