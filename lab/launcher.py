"""``cgvf up SCENARIO --out DIR``: the whole swarm on one machine, one OS process per role.

Order of events, and why:

1. The scenario is resolved (CLI flags override it) and written to ``DIR/scenario.toml``;
   every child reads that file, so all of them run the same resolved scenario.
2. The meeting point, ``cgvf router --listen tcp/127.0.0.1:<free port>``, starts first; the
   launcher waits until the port accepts connections, so no client races it. It admits only
   this run's processes: per-run credentials and access rules are written to ``DIR/zenoh/``
   (swarm/zenoh_security.py, docs/SECURITY.md) and each child gets the path of its own config.
3. The recorder, the target, the N agents (and in ``mavlink`` mode the simhost and one bridge
   process for all vehicles, with a fresh signing key) start, each through its console script,
   never imported (docs/ARCHITECTURE.md), with no epoch: the start barrier (``swarm.barrier``)
   fixes it once every agent, the recorder and every vehicle (armed, GUIDED/OFFBOARD, holding)
   is ready, and the target announces it. Meanwhile the launcher shows ``waiting for ...`` with
   what is missing, and gives up after ``--start-timeout-s`` with one line naming it. With
   ``--start-delay`` the old way is kept: ``epoch = now + start_delay`` is passed to every child
   and no barrier is held (tests, back-compat). Children are started before the launcher opens
   its own Zenoh session: the preexec hook of ``swarm.procs`` then forks a process without
   Zenoh's threads.
4. During the run the launcher subscribes to Diagnostics (it keeps only the latest payload per
   robot in the callback) and prints the live progress line. A child that dies mid-run is
   started again with the run's epoch, at most ``--restart-limit`` times each: an agent (it
   rejoins, Agent._join), the router (same endpoint and security file; the clients reconnect),
   the target (it announces the same epoch) and the bridge (the vehicles hold meanwhile). Every
   death is named in the end-of-run summary and in ``metrics.json`` (``launcher.deaths``). The
   simhost dying ends the run (exit 1, what the recorder got is kept); so does a child beyond its
   limit, unless it is an agent and ``--tolerate-deaths`` (fault tests). docs/FAULTS.md.
5. At the end (agents and target stop themselves at ``--duration``) the recorder writes the
   run directory, everything else is stopped (SIGINT, SIGTERM, SIGKILL by escalation), and
   ``cgvf report DIR`` runs; its table is printed.

Exit codes (the same as ``cgvf sim``): 0 every objective met; 1 an objective failed or the
barrier r was breached, a process failed, the start barrier was not met, the run directory
could not be written, or it misses robots never recorded (it is still written and reported,
for diagnosis); 2 bad input; 130 interrupted (Ctrl-C / SIGTERM). ``--exit-zero`` turns the
objective verdict into 0 whenever the run completed (scripts that only want the run directory).
When missed deadlines, late starts, stalls or vehicles that never flew pass their thresholds
(``swarm.verdicts``), one prominent line says so and ``metrics.json`` holds them under
``run_health``, since they explain a failed objective.

Files: ``DIR/logs/<name>.log`` per process, ``DIR/launch.json`` (router endpoint, epoch,
swarm id, pids) so tools and tests can join the running swarm.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from swarm.keyfile import write_signing_key_file
from swarm.procs import ProcessGroup

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
EXIT_OBJECTIVES = EXIT_FAILED
"""An objective failed: the same code as ``cgvf sim`` (swarm.verdicts)."""
DEFAULT_START_TIMEOUT_S = 120.0
START_TIMEOUT_PER_PROCESS_S = 2.0
"""Without ``--start-timeout-s`` the barrier waits max(DEFAULT_START_TIMEOUT_S, this x the number of
children): N Pythons importing and opening their sessions at once on a few cores take time in
proportion to N (bench/README.md "Scale" has launch -> epoch measured)."""
DEFAULT_RESTART_LIMIT = 3
RESTARTABLE = ("router", "target", "bridge")
"""Besides every agent: the processes restarted when they die mid-run. The recorder is not (it
holds the run's data), nor the simhost (it is the vehicles' world: the run ends, docs/FAULTS.md)."""
RECORDER_INCOMPLETE = 4
"""cgvf-recorder's exit status for a run directory written without some robot (recorder.cli)."""


@dataclass(frozen=True)
class UpConfig:
    """Everything ``cgvf up`` was asked for (from the CLI)."""

    scenario_path: Path
    out_dir: Path
    case: str | None = None
    duration_s: float | None = None
    vehicles: str | None = None
    overrides: dict[str, Any] = field(default_factory=dict)
    tolerate_deaths: bool = False
    exit_zero: bool = False
    start_delay_s: float | None = None
    start_timeout_s: float | None = None
    """None: scaled with the number of children (:func:`start_timeout_for`)."""
    report: bool = True
    figures: bool = True
    """The report's figures too (``cgvf report`` without ``--no-figures``)."""
    progress: bool = True
    hosts: int = 0
    """K > 0: split the run over K network namespaces (``--hosts``; lab/netns.py)."""
    host_loss: float = 0.0
    """Kernel loss on the links between hosts (nftables), a probability."""
    host_delay_s: float = 0.0
    """The in-app link model's delay on links between hosts [s] (the kernel here has no netem)."""
    host_transport: str = "tls"
    """What the routers peer over between hosts: ``tls`` (over TCP) or ``quic``; mutual TLS either way."""
    host_tcp_tuned: bool = True
    """Tune TCP on the routes between hosts (``rto_min``, ``quickack``; lab/netns.py); False: Linux's."""
    agent_clock_offsets_s: dict[int, float] = field(default_factory=dict)
    """Tests: robot id -> offset of that agent's clock [s] (``cgvf-agent --clock-offset-s``)."""
    view: bool = False
    zenoh_tls: bool = False
    restart_limit: int = DEFAULT_RESTART_LIMIT
    """Restarts per process after an unexpected death mid-run (``--restart-limit``); 0: none."""
    overwrite: bool = False
    """Replace a run already in ``out_dir`` (``--overwrite``); otherwise such a directory is refused."""


RUN_ENTRIES = (
    "scenario.toml", "trajectory.npz", "metrics.json", "figures", "segments", "logs", "launch.json",
    ".launch.json.tmp", "tlogs", "zenoh", "mavlink-signing.key",
)
"""What ``cgvf up`` and the processes it starts write in the run directory. A directory holding any
of them holds a run: the recorder would resume its segment log (as after a restart of the
recorder within a run) and mix two runs, so ``cgvf up`` refuses it unless told to replace it."""


def previous_run_entries(out_dir: Path) -> list[str]:
    """The run entries (:data:`RUN_ENTRIES`) already in ``out_dir``."""
    return [name for name in RUN_ENTRIES if (out_dir / name).exists() or (out_dir / name).is_symlink()]


def clear_previous_run(out_dir: Path) -> None:
    """Remove the run entries in ``out_dir``; files of other names stay."""
    for name in previous_run_entries(out_dir):
        path = out_dir / name
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        else:
            path.unlink()


@dataclass(frozen=True)
class ChildSpec:
    """One process to start: its name, argv and whether it finishes on its own."""

    name: str
    argv: list[str]
    finishes: bool
    nice: int = 0


def script(name: str) -> str:
    """Path of a console script of this installation (next to the running interpreter)."""
    return str(Path(sys.executable).with_name(name))


CHILD_TIMEOUT_MARGIN_S = 30.0
"""Children wait this much longer than the launcher for the barrier: its message says what was missing."""

AGENT_NICE_WITH_VEHICLES = 5
"""Niceness of the agents in ``mavlink`` mode. The simhost stands for physics and the bridge for
the vehicles' companion computers: on one machine they must not queue behind 22 controllers.
At nice 5 an agent's CPU weight is a third of theirs (Linux CFS; its autogroup's too, which is
what counts where the kernel groups by session: ``swarm.procs``), so a saturated machine slows
the controllers -- which miss deadlines, counted, and coast -- before the simulated world.
Not 10: with a CPU-bound process beside the paper's MAVLink case, agents at a ninth of the
others' weight fell behind the target; at their weight, the bridge starved (bench/README.md,
"Autogroups")."""


def start_timeout_for(children: int, given_s: float | None = None) -> float:
    """How long the start barrier is waited for [s]: ``given_s`` (``--start-timeout-s``) when given,
    else ``max(DEFAULT_START_TIMEOUT_S, START_TIMEOUT_PER_PROCESS_S * children)``."""
    if given_s is not None:
        return float(given_s)
    return max(DEFAULT_START_TIMEOUT_S, START_TIMEOUT_PER_PROCESS_S * children)


def plan(
    scenario: Any,
    scenario_file: Path,
    out_dir: Path,
    connect: str,
    epoch_s: float | None,
    duration_s: float,
    signing_key_file: Path | None = None,
    mavlink_base_port: int | None = None,
    start_timeout_s: float = DEFAULT_START_TIMEOUT_S,
) -> list[ChildSpec]:
    """The children of a run, in start order (pure: no process is started here).

    ``epoch_s`` None: no ``--epoch``, the children meet at the start barrier; they give up
    a little after ``start_timeout_s``, so the launcher's own message comes first.
    In ``mavlink`` mode vehicle i of the simhost listens on UDP ``mavlink_base_port + i`` and
    the bridge talks to it there; both get the path of the run's signing key file when there is
    one (never the key: a command line is readable by every local user).
    """
    swarm = scenario.swarm.id
    timing = (
        ["--epoch", repr(epoch_s)]
        if epoch_s is not None
        else ["--start-timeout-s", repr(start_timeout_s + CHILD_TIMEOUT_MARGIN_S)]
    )
    common = ["--scenario", str(scenario_file), "--swarm", swarm, *timing, "--connect", connect]
    vehicles = scenario.swarm.vehicles
    specs = [
        ChildSpec(
            "recorder",
            [script("cgvf-recorder"), *common, "--out", str(out_dir), "--duration-s", repr(duration_s)],
            finishes=True,
        ),
        ChildSpec(
            "target", [script("cgvf-target"), *common, "--duration-s", repr(duration_s)], finishes=True
        ),
    ]
    ids = list(scenario.robots.ids)
    if vehicles == "mavlink":
        id_list = ",".join(str(i) for i in ids)
        keyarg = ["--signing-key-file", str(signing_key_file)] if signing_key_file is not None else []
        port = ["--base-port", str(mavlink_base_port)] if mavlink_base_port is not None else []
        if scenario.mavlink.real_vehicles:
            # Vehicles named by URL (SITL or real autopilots): the bridge reads them from the
            # scenario, and there is no simhost to start or to give a port to.
            port = []
        else:
            specs.append(
                ChildSpec(
                    "simhost",
                    [
                        script("cgvf-simhost"), "--scenario", str(scenario_file), "--ids", id_list,
                        *port, *keyarg,
                    ],
                    finishes=False,
                )
            )  # fmt: skip
        specs.append(
            ChildSpec(
                "bridge",
                [
                    script("cgvf-bridge"), *common, "--ids", id_list, *port,
                    "--tlog-dir", str(out_dir / "tlogs"), *keyarg,
                ],
                finishes=False,
            )
        )  # fmt: skip
    for i in ids:
        specs.append(
            ChildSpec(
                f"agent-{i}",
                [
                    script("cgvf-agent"),
                    *common,
                    "--id",
                    str(i),
                    "--duration-s",
                    repr(duration_s),
                    "--vehicles",
                    vehicles,
                ],
                finishes=True,
                # Ideal vehicles: the agents at the user's priority, however many; at nice 5 the
                # 50-robot case ran half as many of its steps (bench/README.md, "Autogroups").
                nice=AGENT_NICE_WITH_VEHICLES if vehicles == "mavlink" else 0,
            )
        )
    return specs


def prepare_zenoh_security(out_dir: Path, scenario: Any, endpoint: str, tls: bool) -> Any:
    """Fresh credentials and access rules of this run under ``out_dir/zenoh`` (a RunSecurity).

    An earlier run's ``zenoh/`` in the same directory is removed first: its passwords are retired.
    """
    import shutil

    from swarm.zenoh_security import swarm_members, write_run_security

    shutil.rmtree(out_dir / "zenoh", ignore_errors=True)
    members = swarm_members(scenario.swarm.id, scenario.robots.ids, scenario.swarm.vehicles == "mavlink")
    return write_run_security(out_dir, scenario.swarm.id, members, [endpoint], tls=tls)


def with_zenoh_configs(specs: Sequence[ChildSpec], security: Any) -> list[ChildSpec]:
    """``specs`` with ``--zenoh-config <its own config>`` added to every child that speaks Zenoh."""
    configs = security.member_configs
    return [replace(s, argv=[*s.argv, "--zenoh-config", str(configs[s.name])]) if s.name in configs else s
            for s in specs]


def free_udp_block(count: int, host: str = "127.0.0.1", attempts: int = 50) -> int:
    """A base port b with UDP b .. b + count - 1 all free a moment ago (for the simhost's vehicles)."""
    for _ in range(attempts):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            probe.bind((host, 0))
            base = int(probe.getsockname()[1])
        if base + count > 65535:
            continue
        sockets = []
        try:
            for port in range(base, base + count):
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                sockets.append(sock)
                sock.bind((host, port))
            return base
        except OSError:
            continue
        finally:
            for sock in sockets:
                sock.close()
    raise RuntimeError(f"no block of {count} free UDP ports found on {host}")


def wait_for_port(host: str, port: int, timeout_s: float, alive: Callable[[], bool] = lambda: True) -> bool:
    """Poll until ``host:port`` accepts a TCP connection; False on timeout or if ``alive()`` fails."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and alive():
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return True
        except OSError:
            time.sleep(0.05)
    return False


class _Progress:
    """The launcher's view of the running swarm, fed by its own Zenoh callbacks."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.latest_diag: dict[int, bytes] = {}
        self.diag_count = 0
        self.latest_stats: dict[str, bytes] = {}
        self.alive_agents: set[str] = set()
        self.ready: Any = None
        """swarm.barrier.ReadyWatcher while the start barrier is held."""
        self.epoch: Any = None
        """swarm.barrier.EpochFollower while the start barrier is held."""

    def on_diag(self, sample: Any) -> None:
        # Keep only the newest payload; decoding happens at the progress rate, not 50 Hz x N.
        payload = bytes(sample.payload.to_bytes())
        with self.lock:
            self.latest_diag[hash(str(sample.key_expr))] = payload
            self.diag_count += 1

    def on_stats(self, sample: Any) -> None:
        payload = bytes(sample.payload.to_bytes())
        with self.lock:
            self.latest_stats[str(sample.key_expr)] = payload

    def on_alive(self, sample: Any) -> None:
        import zenoh

        key = str(sample.key_expr)
        with self.lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive_agents.add(key)
            else:
                self.alive_agents.discard(key)

    def snapshot(self) -> dict[str, Any]:
        """Aggregate figures of the latest Diagnostics of every robot heard."""
        from swarm.messages import Diagnostics, MessageError, ProcessStats

        with self.lock:
            payloads = dict(self.latest_diag)
            stats = dict(self.latest_stats)
            count = self.diag_count
            alive = len(self.alive_agents)
        sent = 0
        for key, payload in stats.items():
            try:
                sent += ProcessStats.from_bytes(payload, key).messages_tx
            except MessageError:
                continue
        diags = []
        for payload in payloads.values():
            try:
                diags.append(Diagnostics.from_bytes(payload))
            except MessageError:
                continue
        if not diags:
            return {"diag_count": count, "messages_sent": sent, "alive": alive, "robots": 0}
        return {
            "diag_count": count,
            "messages_sent": sent,
            "alive": alive,
            "robots": len(diags),
            "t_s": max(d.t_s for d in diags),
            "max_abs_phi": max(max(abs(v) for v in d.phi) for d in diags),
            "min_pair_distance": min(d.min_neighbour_distance for d in diags),
            "drops": sum(d.link_dropped for d in diags),
            "rejected": sum(d.rx_rejected for d in diags),
            "missed_deadlines": sum(d.missed_deadlines for d in diags),
        }


def _progress_text(snap: dict[str, Any], rate_hz: float, duration_s: float, t_swarm: float) -> str:
    if snap.get("robots", 0) == 0:
        return f"t {t_swarm:6.1f} s  waiting: {snap['alive']} agents alive, no diagnostics yet"
    return (
        f"t {snap['t_s']:6.1f}/{duration_s:g} s  robots {snap['robots']}  "
        f"max|phi| {snap['max_abs_phi']:.2e}  "
        f"min pair {snap['min_pair_distance']:.3f}  msgs/s {rate_hz:6.0f}  drops {snap['drops']}  "
        f"rejected {snap['rejected']}  missed {snap['missed_deadlines']}"
    )


def _tail(path: Path, lines: int = 5) -> str:
    try:
        text = path.read_text(errors="replace").splitlines()
    except OSError:
        return ""
    return "\n".join("    " + line for line in text[-lines:])


class _Interrupted(BaseException):
    """SIGINT or SIGTERM to the launcher.

    A BaseException, like KeyboardInterrupt, so that no ``except Exception`` on the way
    (ours, or a library's around a callback) can swallow a Ctrl-C.
    """


class _InterruptGate:
    """The launcher's SIGINT/SIGTERM handler: raise :class:`_Interrupted`, except inside
    :meth:`deferred` blocks, where the signal is remembered and raised at the block's end.

    Zenoh calls (open, declare, close) run inside ``deferred``: an exception raised in the
    middle of one could leave a session half made and unclosed, and a zenoh-python session
    left open with callback subscribers hangs the interpreter's exit (zenoh 1.10).
    """

    def __init__(self) -> None:
        self.pending = False
        self._depth = 0

    def handler(self, signum: int, frame: Any) -> None:
        if self._depth:
            self.pending = True
            return
        raise _Interrupted()

    @contextlib.contextmanager
    def deferred(self) -> Iterator[None]:
        self._depth += 1
        try:
            yield
        finally:
            self._depth -= 1
        if not self._depth and self.pending:
            raise _Interrupted()


def _to_stderr(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def up(cfg: UpConfig, out: Callable[[str], None] = print, err: Callable[[str], None] = _to_stderr) -> int:
    """Run the swarm of ``cfg``; returns the exit code (see the module docstring). Progress and
    the report go to ``out``; a usage error (a bad scenario or flag: exit 2) goes to ``err``."""
    from swarm.scenario import ScenarioError, load_scenario, scenario_to_toml, with_explicit_initial
    from swarm.zenoh_session import child_environment, free_tcp_port

    overrides = dict(cfg.overrides)
    if cfg.duration_s is not None:
        overrides["run.duration_s"] = cfg.duration_s
    if cfg.vehicles is not None:
        overrides["swarm.vehicles"] = cfg.vehicles
    try:
        if cfg.duration_s is not None:
            # A run shorter than the metrics window is judged on all of it.
            window_s = load_scenario(cfg.scenario_path, case=cfg.case).run.metrics_window_s
            if cfg.duration_s < window_s:
                overrides["run.metrics_window_s"] = cfg.duration_s
        # the children read the initial states from the resolved file, not from robots.seed
        scenario = with_explicit_initial(load_scenario(cfg.scenario_path, case=cfg.case, overrides=overrides))
    except ScenarioError as exc:
        err(f"cgvf up: {exc}")
        return EXIT_USAGE
    out_dir = cfg.out_dir.resolve()
    previous = previous_run_entries(out_dir) if out_dir.is_dir() else []
    if previous and not cfg.overwrite:
        err(f"cgvf up: --out {cfg.out_dir} already holds a run ({', '.join(previous[:3])}); "
            "pass --overwrite to replace it, or choose another directory")
        return EXIT_USAGE
    if previous:
        clear_previous_run(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    from swarm.bytecode import ensure_bytecode

    ensure_bytecode()  # once here, not once per child (swarm.bytecode)
    scenario_file = out_dir / "scenario.toml"
    scenario_file.write_text(scenario_to_toml(scenario), encoding="utf-8")
    duration_s = scenario.run.duration_s

    hostnet, placement = None, None
    if cfg.hosts:
        try:
            hostnet, placement, scenario = _open_hosts(cfg, scenario, overrides, scenario_file, out)
        except (ValueError, RuntimeError, ScenarioError) as exc:
            err(f"cgvf up: {str(exc).splitlines()[0]}")
            return EXIT_USAGE
    group = ProcessGroup(out_dir / "logs", run_tag=str(out_dir))
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}

    gate = _InterruptGate()
    for sig in previous:
        signal.signal(sig, gate.handler)
    session = None
    viewer: ProcessGroup | None = None
    try:
        host_endpoints: list[str] = []
        security = None
        if hostnet is not None:
            # between hosts the routers authenticate each other by mutual TLS (lab.netns); each
            # host's clients reach their router on a Unix socket inside the host's namespace
            endpoint, host_endpoints = _start_host_routers(group, hostnet, out)
            if not endpoint:
                return EXIT_FAILED
        else:
            port = free_tcp_port()
            endpoint = f"{'tls' if cfg.zenoh_tls else 'tcp'}/127.0.0.1:{port}"
            security = prepare_zenoh_security(out_dir, scenario, endpoint, cfg.zenoh_tls)
            router = group.start("router", [script("cgvf"), "router", "--listen", endpoint,
                                            "--zenoh-config", str(security.router_config)])
            if not wait_for_port("127.0.0.1", port, 20.0, alive=lambda: router.poll() is None):
                out(f"cgvf up: the router did not come up on {endpoint}\n{_tail(router.log_path)}")
                return EXIT_FAILED
        mavlink = scenario.swarm.vehicles == "mavlink"
        # A fresh key per run: a vehicle of an earlier run cannot be commanded by this one.
        signing_key_file: Path | None = None
        if mavlink and scenario.mavlink.signing:
            # Mode 0600 in the run directory; a key file left by an earlier run is replaced.
            signing_key_file = out_dir / "mavlink-signing.key"
            signing_key_file.unlink(missing_ok=True)
            write_signing_key_file(signing_key_file, secrets.token_bytes(32))
        simhost = mavlink and not scenario.mavlink.real_vehicles
        if mavlink and (scenario.mavlink.real_vehicles or scenario.mavlink.dynamics != "ideal-lag"):
            from .check import check_lines

            for line in check_lines(scenario):
                if line.startswith("infeasible"):
                    out(f"cgvf up: warning: {line} (cgvf check {scenario_file})")
        base_port = free_udp_block(max(scenario.robots.ids) + 1) if simhost else None
        epoch_s = time.time() + cfg.start_delay_s if cfg.start_delay_s is not None else None
        # children besides the router: recorder, target, agents (simhost, bridge)
        start_timeout_s = start_timeout_for(len(scenario.robots.ids) + 4, cfg.start_timeout_s)
        specs = plan(
            scenario, scenario_file, out_dir, endpoint, epoch_s, duration_s, signing_key_file, base_port,
            start_timeout_s=start_timeout_s,
        )  # fmt: skip
        specs = with_clock_offsets(specs, cfg.agent_clock_offsets_s)
        if hostnet is None and not cfg.agent_clock_offsets_s:
            specs = with_shared_clock(specs)
        if hostnet is not None and placement is not None:
            specs = place_on_hosts(specs, hostnet.plan, placement, host_endpoints)
        if security is not None:
            specs = with_zenoh_configs(specs, security)
        child_env = child_environment(os.environ)  # Zenoh's threads: see swarm.zenoh_session.CHILD_RUNTIME
        launched = time.monotonic()
        for spec in specs:
            group.start(spec.name, spec.argv, env=child_env, expected_exit=spec.finishes, nice=spec.nice)
        hosts_json = _hosts_json(hostnet, placement, host_endpoints)
        observer = security.member_configs["observer"] if security is not None else None
        _write_launch(out_dir, endpoint, epoch_s, scenario.swarm.id, duration_s, group, hosts_json, observer)
        start = f"epoch in {cfg.start_delay_s:.1f} s" if cfg.start_delay_s is not None else "start barrier"
        if cfg.view:
            viewer = _start_viewer(out_dir, out)
        out(
            f"cgvf up: {len(scenario.robots.ids)} agents, {scenario.swarm.vehicles} vehicles, "
            f"router {endpoint}, {start}, {duration_s:g} s run; logs in {out_dir / 'logs'}"
        )
        with gate.deferred():
            session, progress = _open_progress_session(
                endpoint, scenario.swarm.id, epoch_s is None, observer
            )
        if epoch_s is None:
            from swarm.barrier import expected_ready

            epoch_s = _await_barrier(cfg, group, progress, expected_ready(scenario), out,
                                     start_timeout_s, launched)  # fmt: skip
            if epoch_s is None:
                return EXIT_FAILED
            _write_launch(
                out_dir, endpoint, epoch_s, scenario.swarm.id, duration_s, group, hosts_json, observer
            )
        died: list[Death] = []
        launch_args = (out_dir, endpoint, epoch_s, scenario.swarm.id, duration_s, group, hosts_json, observer)
        code, deaths = _supervise(cfg, group, specs, progress, epoch_s, duration_s, out, died,
                                  on_restart=lambda: _write_launch(*launch_args))
        if code != EXIT_OK:
            return code
        recorder = group.processes["recorder"]
        # The recorder decodes everything after the run (~0.1 ms per message): give it time.
        if not group.wait(["recorder"], timeout_s=120.0 + 1.0 * len(specs)):
            group.stop(["recorder"], sigint_timeout_s=30.0)
        group.stop()
        incomplete = recorder.poll() == RECORDER_INCOMPLETE
        if recorder.poll() != 0 and not incomplete:
            out(f"cgvf up: the recorder failed (exit {recorder.poll()}):\n{_tail(recorder.log_path)}")
            return EXIT_FAILED
        if incomplete:
            # Still reported (the figures show what happened), but the run did not complete.
            out(f"cgvf up: incomplete recording:\n{_tail(recorder.log_path, 1)}")
        out(
            f"cgvf up: run directory {out_dir}" + (f"; processes lost: {', '.join(deaths)}" if deaths else "")
        )
        if died:
            _record_deaths(out_dir, died, cfg.restart_limit)
            out("cgvf up: deaths: " + "; ".join(
                f"{d.name} at t {d.t_s:.1f} s (exit {d.exit_code}, "
                + (f"restarted as pid {d.restarted_pid})" if d.restarted_pid else "not restarted)")
                for d in died))
        if not cfg.report:
            return EXIT_OK
        report = subprocess.run(
            [script("cgvf"), "report", str(out_dir), *([] if cfg.figures else ["--no-figures"])],
            capture_output=True, text=True, timeout=600,
        )
        out(report.stdout.rstrip())
        # cgvf report exits 1 when an objective fails: a verdict, not a failed run.
        if report.returncode not in (0, 1):
            out(f"cgvf up: cgvf report failed (exit {report.returncode}): {report.stderr.strip()}")
            return EXIT_FAILED
        if incomplete:
            return EXIT_FAILED
        metrics = json.loads((out_dir / "metrics.json").read_text())
        from swarm.verdicts import health_line, run_exit_code

        health = health_line(metrics)
        if health is not None:
            out(health)
        return run_exit_code(metrics, exit_zero=cfg.exit_zero)
    except _Interrupted:
        out("\ncgvf up: interrupted; stopping every process")
        return EXIT_INTERRUPTED
    finally:
        # Stop the recorder last among the swarm so it writes what it got, the router after all.
        for sig in previous:
            signal.signal(sig, signal.SIG_IGN)
        names = [n for n in group.processes if n not in ("recorder", "router") and not n.startswith("router")]
        group.stop(names)
        if "recorder" in group.processes:
            group.stop(["recorder"], sigint_timeout_s=20.0)
        group.stop()
        if viewer is not None:
            viewer.stop()
        if session is not None:
            session.close()
        if hostnet is not None:
            hostnet.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _record_deaths(out_dir: Path, died: Sequence[Death], restart_limit: int) -> None:
    """``launcher.deaths`` of metrics.json (kept by ``cgvf report``, lab/report.py KEPT_KEYS)."""
    from swarm.rundir import read_metrics, write_metrics

    path = out_dir / "metrics.json"
    try:
        metrics = read_metrics(out_dir) if path.exists() else {}
    except (OSError, ValueError):
        return  # the recorder's verdict on its own file stands; the summary line still names them
    metrics["launcher"] = {"restart_limit": restart_limit, "deaths": [d.as_dict() for d in died]}
    write_metrics(out_dir, metrics)


def _write_launch(
    out_dir: Path,
    endpoint: str,
    epoch_s: float | None,
    swarm: str,
    duration_s: float,
    group: ProcessGroup,
    extra: dict[str, Any] | None = None,
    zenoh_config: Path | None = None,
) -> None:
    """``launch.json``; ``epoch_s`` is null until the start barrier fixed it (then rewritten)."""
    text = json.dumps(
        {
            "connect": endpoint,
            # a path, not a credential: subscribe-only rights for tools that join the run
            "zenoh_config": None if zenoh_config is None else str(zenoh_config),
            "epoch_s": epoch_s,
            "swarm": swarm,
            "duration_s": duration_s,
            "pids": {p.name: p.pid for p in group.processes.values()},
            **(extra or {}),
        },
        indent=2,
    )
    tmp = out_dir / ".launch.json.tmp"
    tmp.write_text(text)
    tmp.replace(out_dir / "launch.json")  # readers never see half a file


HOST_ROUTER_PORT = 7447
"""Every host namespace has its own port space: each host's router listens on this port."""
ROUTER_UP_TIMEOUT_S = 60.0
"""How long a host's router may take to print that it is ready: a Python process importing Zenoh
inside a namespace, on a machine that may be heavily loaded; a router that dies is noticed at once."""


def _open_hosts(cfg: UpConfig, scenario: Any, overrides: dict[str, Any], scenario_file: Path,
                out: Callable[[str], None]) -> tuple[Any, Any, Any]:
    """``--hosts``: place the processes, give links between hosts the in-app ``--host-delay``,
    rewrite the resolved scenario, create the namespaces; (network, placement, scenario)."""
    from lab import netns
    from swarm.scenario import load_scenario, scenario_to_toml, with_explicit_initial

    if not 0.0 <= cfg.host_loss <= 1.0:
        raise ValueError(f"--host-loss: must be a probability in [0, 1], got {cfg.host_loss!r}")
    if not cfg.host_delay_s >= 0:
        raise ValueError(f"--host-delay: must be >= 0 s, got {cfg.host_delay_s!r}")
    netns.require_root("--hosts")
    placement = netns.plan_hosts(scenario.robots.ids, cfg.hosts)
    if cfg.host_delay_s > 0 and cfg.hosts > 1:
        ids = list(scenario.robots.ids)
        extra = netns.cross_host_link_overrides(placement, ["target", *ids], ids, cfg.host_delay_s)
        rules = scenario.link.as_dict().get("override", [])
        with_delay = dict(overrides, **{"link.override": rules + extra})
        scenario = load_scenario(cfg.scenario_path, case=cfg.case, overrides=with_delay)
        scenario = with_explicit_initial(scenario)
        scenario_file.write_text(scenario_to_toml(scenario), encoding="utf-8")
    hostnet = netns.HostNetwork(cfg.hosts, loss=cfg.host_loss, tcp_tuned=cfg.host_tcp_tuned,
                                transport=cfg.host_transport)
    hostnet.open()
    tcp = "tuned TCP route" if cfg.host_tcp_tuned else "Linux's TCP defaults"
    out(f"cgvf up: {cfg.hosts} host namespaces (run {hostnet.run_id}), routers over {cfg.host_transport} "
        f"({tcp}), kernel loss {cfg.host_loss:g} between hosts, in-app delay {cfg.host_delay_s:g} s "
        "between hosts")
    return hostnet, placement, scenario


def _start_host_routers(
    group: ProcessGroup, hostnet: Any, out: Callable[[str], None]
) -> tuple[str, list[str]]:
    """One router per host namespace, each connecting to those started before it (a full mesh of
    mutual-TLS links over TCP between hosts, with the run's certificates). Each router serves its
    own host's clients on a Unix socket; the launcher, in the machine's own namespace, joins
    router 0 through its socket. Returns (the launcher's endpoint, each host's client endpoint);
    ("", ...) when a router did not come up (reported)."""
    plan = hostnet.plan
    tls = [hostnet.router_endpoint(k, HOST_ROUTER_PORT) for k in range(plan.hosts)]
    host_endpoints = [f"unixsock-stream/{hostnet.client_socket(k)}" for k in range(plan.hosts)]
    local = host_endpoints[0]
    for k in range(plan.hosts):
        argv = [*plan.exec_prefix(k), script("cgvf"), "router", "--zenoh-config",
                str(hostnet.router_config_file(k)), "--listen", tls[k], "--listen", host_endpoints[k]]
        for j in range(k):
            argv += ["--connect", tls[j]]
        router = group.start(f"router-{k}", argv)
        up = _wait_for_line(router.log_path, "router ready on", ROUTER_UP_TIMEOUT_S,
                            alive=lambda p=router: p.poll() is None)
        if not up:
            out(f"cgvf up: the router of host {k} did not come up on {tls[k]}\n"
                f"{_tail(router.log_path)}")
            return "", host_endpoints
    return local, host_endpoints


def _wait_for_line(path: Path, text: str, timeout_s: float, alive: Callable[[], bool]) -> bool:
    """Poll a child's log until it holds ``text``; False on timeout or if ``alive()`` fails."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and alive():
        try:
            if text in path.read_text(errors="replace"):
                return True
        except OSError:
            pass
        time.sleep(0.05)
    return False


def place_on_hosts(specs: Sequence[ChildSpec], plan: Any, placement: Any, host_endpoints: Sequence[str]
                   ) -> list[ChildSpec]:
    """The children of :func:`plan`, each run inside its host's namespace (``placement``) and
    connected to that host's router."""
    placed = []
    for spec in specs:
        k = placement.host_of(spec.name)
        argv = list(spec.argv)
        if "--connect" in argv:
            argv[argv.index("--connect") + 1] = host_endpoints[k]
        placed.append(ChildSpec(spec.name, [*plan.exec_prefix(k), *argv], spec.finishes, spec.nice))
    return placed


def with_shared_clock(specs: Sequence[ChildSpec]) -> list[ChildSpec]:
    """One machine, one clock: the agents and the bridge get ``--shared-clock`` and measure no offsets (with
    ``--hosts`` or ``--agent-clock-offset`` they do: the clocks are then meant to differ)."""
    return [
        ChildSpec(s.name, [*s.argv, "--shared-clock"], s.finishes, s.nice)
        if s.name.startswith("agent-") or s.name == "bridge" else s
        for s in specs
    ]


def with_clock_offsets(specs: Sequence[ChildSpec], offsets_s: dict[int, float]) -> list[ChildSpec]:
    """``--agent-clock-offset ID=S``: the agents named get ``--clock-offset-s S`` (tests of the
    safety rule under clocks that disagree, issue 9)."""
    return [
        ChildSpec(s.name, [*s.argv, "--clock-offset-s", repr(offsets_s[int(s.name.removeprefix("agent-"))])],
                  s.finishes, s.nice)
        if s.name.startswith("agent-") and int(s.name.removeprefix("agent-")) in offsets_s else s
        for s in specs
    ]


def _restart_limit(text: str) -> int:
    try:
        value = int(text)
        if value < 0:
            raise ValueError
    except ValueError:
        raise argparse.ArgumentTypeError(f"--restart-limit: must be an integer >= 0, got {text!r}") from None
    return value


def _clock_offset(text: str) -> tuple[int, float]:
    robot, sep, offset = text.partition("=")
    try:
        if not sep:
            raise ValueError
        return int(robot), float(offset)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--agent-clock-offset: must look like ID=SECONDS, got {text!r}") from None


def _hosts_json(hostnet: Any, placement: Any, host_endpoints: Sequence[str]) -> dict[str, Any]:
    if hostnet is None:
        return {}
    return {
        "hosts": {
            "run_id": hostnet.run_id,
            "namespaces": [hostnet.plan.host_ns(k) for k in range(hostnet.hosts)],
            "routers": [hostnet.router_endpoint(k, HOST_ROUTER_PORT) for k in range(hostnet.hosts)],
            "clients": list(host_endpoints),
            "loss": hostnet.loss,
            "transport": hostnet.transport,
            "tcp_tuned": hostnet.plan.tcp_tuned,
            "agents": {str(i): k for i, k in placement.agents.items()},
            "target": placement.target,
            "recorder": placement.recorder,
        }
    }


def _start_viewer(out_dir: Path, out: Callable[[str], None], wait_s: float = 10.0) -> ProcessGroup:
    """``--view``: ``cgvf view DIR`` (live, through DIR/launch.json) in a group of its own.

    Its own group, so the swarm's supervision neither waits for it nor fails when it does; niced,
    so it takes CPU only when the swarm leaves some. Prints the viewer's URL once it is serving.
    """
    viewer = ProcessGroup(out_dir / "logs", run_tag=str(out_dir))
    proc = viewer.start("view", [script("cgvf"), "view", str(out_dir)], nice=10)
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline and proc.poll() is None:
        with contextlib.suppress(OSError):
            for line in proc.log_path.read_text(errors="replace").splitlines():
                if line.startswith("cgvf view: open "):
                    out("cgvf up: live view: " + line.removeprefix("cgvf view: "))
                    return viewer
        time.sleep(0.2)
    out(f"cgvf up: the live view is not serving (see {proc.log_path}); the run goes on without it")
    return viewer


def _open_progress_session(
    endpoint: str, swarm: str, barrier: bool = False, config_file: Path | None = None
) -> tuple[Any, _Progress]:
    import zenoh

    from swarm.barrier import EpochFollower, ReadyWatcher
    from swarm.clock import PendingEpochClock
    from swarm.messages import keys
    from swarm.zenoh_session import zenoh_config

    progress = _Progress()
    session = zenoh.open(zenoh_config(mode="client", connect=[endpoint], config_file=config_file))
    try:
        session.declare_subscriber(keys.diag_all(swarm), progress.on_diag)
        session.declare_subscriber(keys.stats_all(swarm), progress.on_stats)
        alive = keys.alive_all(swarm, "agent")
        session.liveliness().declare_subscriber(alive, progress.on_alive, history=True)
        if barrier:
            progress.ready = ReadyWatcher(session, swarm)
            progress.epoch = EpochFollower(session, swarm, PendingEpochClock())
    except BaseException:
        session.close()  # never leave a session with callbacks open (see _InterruptGate)
        raise
    return session, progress


def _await_barrier(
    cfg: UpConfig,
    group: ProcessGroup,
    progress: _Progress,
    expected: set[tuple[str, int]],
    out: Callable[[str], None],
    start_timeout_s: float | None = None,
    launched: float | None = None,
) -> float | None:
    """Show what the start barrier waits for (how many of the expected are ready, who is missing)
    until the target announces the epoch; ``launched`` (time.monotonic() when the children were
    started) is the origin of the times the closing line gives.

    Returns the epoch, or None (after saying why) when a child died or ``start_timeout_s`` passed.
    """
    from .progress import ProgressLine

    assert progress.ready is not None and progress.epoch is not None
    clock = progress.epoch.clock
    line = ProgressLine(stream=None if cfg.progress else io.StringIO(), log_interval_s=2.0)
    started = time.monotonic()
    origin = started if launched is None else launched
    timeout_s = start_timeout_for(len(expected), start_timeout_s if start_timeout_s is not None
                                  else cfg.start_timeout_s)  # fmt: skip
    while not clock.known:
        for proc in group.unexpected_deaths():
            line.finish()
            out(
                f"cgvf up: {proc.name} (pid {proc.pid}) died unexpectedly before the start, "
                f"exit {proc.poll()}; see {proc.log_path}\n{_tail(proc.log_path)}"
            )
            return None
        waited = time.monotonic() - started
        missing = progress.ready.describe(expected)
        if waited > timeout_s:
            line.finish()
            out(f"cgvf up: start barrier not met after {timeout_s:g} s: waiting for {missing}")
            return None
        waiting = missing if missing != "nothing" else "the epoch"
        ready = len(expected) - len(progress.ready.missing(expected))
        line.update(f"{ready}/{len(expected)} ready, waiting for {waiting} ({waited:.0f} s)")
        time.sleep(0.1)
    line.finish()
    assert clock.epoch is not None
    out(
        f"cgvf up: start barrier met after {time.monotonic() - started:.1f} s, "
        f"{time.monotonic() - origin:.1f} s after launch"
        f" ({startup_text(progress.ready.ready_times(expected), origin, len(expected))}); "
        f"epoch in {clock.epoch - time.time():.1f} s"
    )
    return clock.epoch


def startup_text(ready_at: Sequence[float], origin: float, expected: int) -> str:
    """``launch -> ready: first 3.1 s, half 9.0 s, all 101 14.2 s`` from the times
    (time.monotonic()) the launcher first saw the ready tokens; ``origin``: when the children
    started. Tokens already there when the launcher's own session came up count from then."""
    times = sorted(t - origin for t in ready_at)
    if not times:
        return "launch -> ready: none seen"
    half = times[(len(times) - 1) // 2]
    last = f"all {expected}" if len(times) == expected else f"{len(times)} of {expected}"
    return f"launch -> ready: first {times[0]:.1f} s, half {half:.1f} s, {last} {times[-1]:.1f} s"


def restart_argv(argv: Sequence[str], epoch_s: float) -> list[str]:
    """``argv`` of a child started again mid-run: ``--epoch`` of the run instead of the start
    barrier's ``--start-timeout-s`` (the barrier is over; a restarted target must announce the run's
    epoch, not a new one, and an agent started late joins, Agent._join)."""
    argv = list(argv)
    waits = [flag for flag in ("--start-timeout-s", "--start-timeout") if flag in argv]
    if waits:
        at = argv.index(waits[0])
        argv[at: at + 2] = ["--epoch", repr(epoch_s)]
    elif "--epoch" in argv:
        argv[argv.index("--epoch") + 1] = repr(epoch_s)
    return argv


@dataclass
class Death:
    """A child that died mid-run, as metrics.json's ``launcher.deaths`` records it."""

    name: str
    pid: int
    exit_code: int | None
    t_s: float
    """Swarm time of the death as the launcher saw it [s] (within its 0.2 s polling period)."""
    restarted_pid: int | None = None

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "pid": self.pid, "exit_code": self.exit_code,
                "t_s": round(self.t_s, 3), "restarted_pid": self.restarted_pid}


def _restart(group: ProcessGroup, proc: Any, argv: list[str], env: dict[str, str], restarts: int,
             nice: int) -> Any:
    """Start ``proc``'s command again under its name; its old log is kept as ``<name>.log.<n>``."""
    with contextlib.suppress(OSError):
        proc.log_path.replace(proc.log_path.with_name(f"{proc.log_path.name}.{restarts}"))
    del group.processes[proc.name]
    return group.start(proc.name, argv, env=env, expected_exit=proc.expected_exit, nice=nice)


def _supervise(
    cfg: UpConfig,
    group: ProcessGroup,
    specs: Sequence[ChildSpec],
    progress: _Progress,
    epoch_s: float,
    duration_s: float,
    out: Callable[[str], None],
    deaths: list[Death] | None = None,
    on_restart: Callable[[], None] = lambda: None,
) -> tuple[int, list[str]]:
    """Watch the run until the finishing children are done; (exit code, names of processes lost).

    A child that dies mid-run is started again with the run's epoch (:func:`restart_argv`) while
    it has restarts left (``cfg.restart_limit`` each): every agent, the router (same endpoint, same
    security file: the clients reconnect by themselves, swarm.zenoh_session.CLIENT_RETRY), the
    target and the bridge. The simhost ends the run. Every death is appended to ``deaths``.
    """
    from swarm.zenoh_session import child_environment

    from .progress import ProgressLine

    deaths = [] if deaths is None else deaths
    env = child_environment(os.environ)
    nice = {s.name: s.nice for s in specs}
    finishing = [s.name for s in specs if s.finishes and s.name != "recorder"]
    deadline = epoch_s + duration_s + 30.0 + 0.2 * len(specs)
    line = ProgressLine(stream=None if cfg.progress else io.StringIO(), log_interval_s=2.0)
    reported: set[str] = set()
    restarts: dict[str, int] = {}
    last_count, last_wall = 0, time.monotonic()
    rate_hz = 0.0
    while True:
        for proc in group.unexpected_deaths():
            if proc.name in reported:
                continue
            death = Death(proc.name, proc.pid, proc.poll(), time.time() - epoch_s)
            deaths.append(death)
            why = f"{proc.name} (pid {proc.pid}) died unexpectedly with exit {proc.poll()}"
            restartable = proc.name.startswith("agent-") or proc.name in RESTARTABLE
            in_run = time.time() < epoch_s + duration_s
            if restartable and in_run and restarts.get(proc.name, 0) < cfg.restart_limit:
                restarts[proc.name] = restarts.get(proc.name, 0) + 1
                line.finish()
                new = _restart(group, proc, restart_argv(proc.argv, epoch_s), env, restarts[proc.name],
                               nice.get(proc.name, 0))
                death.restarted_pid = new.pid
                out(f"cgvf up: {why} at t {death.t_s:.1f} s; restarted as pid {new.pid} "
                    f"(restart {restarts[proc.name]} of {cfg.restart_limit})")
                on_restart()
                continue
            reported.add(proc.name)
            line.finish()
            if cfg.tolerate_deaths and proc.name.startswith("agent-"):
                out(f"cgvf up: {why}; tolerated, the run goes on")
            elif proc.name == "simhost":
                out(f"cgvf up: {why}: the simhost is the vehicles' world, the run cannot go on; "
                    f"ending it and keeping what was recorded; see {proc.log_path}\n{_tail(proc.log_path)}")
                return EXIT_FAILED, sorted(reported)
            else:
                out(f"cgvf up: {why}; see {proc.log_path}\n{_tail(proc.log_path)}")
                return EXIT_FAILED, sorted(reported)
        if all(group.processes[n].poll() is not None for n in finishing):
            line.finish()
            return EXIT_OK, sorted(reported)
        if time.time() > deadline:
            line.finish()
            late = [n for n in finishing if group.processes[n].poll() is None]
            out(
                f"cgvf up: {', '.join(late)} still running "
                f"{deadline - epoch_s - duration_s:.0f} s after the end"
            )
            return EXIT_FAILED, sorted(reported)
        snap = progress.snapshot()
        now = time.monotonic()
        if now - last_wall >= 1.0:
            # every message the agents published (their ProcessStats), not only Diagnostics
            rate_hz = (snap["messages_sent"] - last_count) / (now - last_wall)
            last_count, last_wall = snap["messages_sent"], now
        line.update(_progress_text(snap, rate_hz, duration_s, time.time() - epoch_s))
        time.sleep(0.2)


def _parse_overrides(args: argparse.Namespace) -> dict[str, Any]:
    overrides: dict[str, Any] = {}
    for flag, key in (
        ("link_loss", "link.loss"),
        ("link_delay", "link.delay_s"),
        ("link_jitter", "link.jitter_s"),
        ("link_seed", "link.seed"),
        ("control_rate", "swarm.control_rate_hz"),
        ("publish_rate", "swarm.publish_rate_hz"),
    ):
        value = getattr(args, flag)
        if value is not None:
            overrides[key] = value
    if args.link_reorder:
        overrides["link.reorder"] = True
    if args.allow_hooks:
        overrides["surface.allow_hook"] = True
    return overrides


def add_up_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``cgvf up`` (shared with the sweep, which passes them through).

    A renamed flag keeps its old destination (``duration``, ``link_delay``, ...), which
    :func:`config_from_args` and :func:`_parse_overrides` read.
    """
    from swarm.cli_common import add_common_arguments, add_flag, add_scenario_arguments

    add_scenario_arguments(parser, positional=True, swarm=False)
    parser.add_argument("--out", type=Path, required=True, metavar="DIR", help="run directory to write")
    add_flag(parser, "--duration-s", aliases=("--duration",), dest="duration", type=float, default=None,
             metavar="S", help="swarm time to run [s] (default: the scenario's run.duration_s)")
    parser.add_argument("--vehicles", choices=("ideal", "mavlink"), default=None,
                        help="ideal: agents integrate their own commands; mavlink: a simhost and a bridge "
                             "fly them as vehicles (default: the scenario's swarm.vehicles)")
    parser.add_argument("--link-loss", type=float, default=None, metavar="P",
                        help="loss probability on every link")
    add_flag(parser, "--link-delay-s", aliases=("--link-delay",), dest="link_delay", type=float, default=None,
             metavar="S", help="delay on every link [s]")
    add_flag(parser, "--link-jitter-s", aliases=("--link-jitter",), dest="link_jitter", type=float,
             default=None, metavar="S", help="jitter on every link [s]")
    parser.add_argument("--link-seed", type=int, default=None, metavar="N", help="seed of the link model")
    parser.add_argument("--link-reorder", action="store_true", help="late messages may overtake")
    add_flag(parser, "--control-rate-hz", aliases=("--control-rate",), dest="control_rate", type=float,
             default=None, metavar="HZ", help="agents' control rate [Hz]")
    add_flag(parser, "--publish-rate-hz", aliases=("--publish-rate",), dest="publish_rate", type=float,
             default=None, metavar="HZ", help="agents' publish rate [Hz]")
    parser.add_argument(
        "--tolerate-deaths", action="store_true", help="an agent dying is reported, not fatal (fault tests)"
    )
    parser.add_argument(
        "--restart-limit", type=_restart_limit, default=DEFAULT_RESTART_LIMIT, metavar="N",
        help=f"restart a process (an agent, the router, the target, the bridge) that dies mid-run at most "
             f"N times (default {DEFAULT_RESTART_LIMIT}; 0: never)",
    )
    parser.add_argument(
        "--exit-zero",
        action="store_true",
        help="exit 0 whenever the run completed, even when an objective failed",
    )
    add_flag(parser, "--start-delay-s", aliases=("--start-delay",), dest="start_delay", type=float,
             default=None, metavar="S",
             help="fix the epoch this long after launch [s] instead of holding the start barrier")
    add_flag(parser, "--start-timeout-s", aliases=("--start-timeout",), type=float,
             default=None, metavar="S",
             help=f"give up when the start barrier is not met within this long [s] "
                  f"(default {DEFAULT_START_TIMEOUT_S:g}, or {START_TIMEOUT_PER_PROCESS_S:g} s per "
                  "process when that is more)")
    parser.add_argument("--no-report", action="store_true", help="do not run cgvf report at the end")
    parser.add_argument("--no-figures", action="store_true",
                        help="the report without its figures: metrics.json and the objectives table")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace a run already in --out (without it such a directory is refused)")
    parser.add_argument("--no-progress", action="store_true", help="no live progress line")
    parser.add_argument(
        "--view", action="store_true", help="also start cgvf view (3-D in a browser; the view extra)"
    )
    parser.add_argument(
        "--allow-hooks", action="store_true", help="run a surface.hook (Python code named by the scenario)"
    )
    parser.add_argument("--hosts", type=int, default=0, metavar="K",
                        help="split the run over K network namespaces with peered routers (root)")
    parser.add_argument("--host-loss", type=float, default=0.0, metavar="P",
                        help="kernel (nftables) loss between hosts, with --hosts")
    add_flag(parser, "--host-delay-s", aliases=("--host-delay",), dest="host_delay", type=float, default=0.0,
             metavar="S", help="in-app link model delay between hosts [s], with --hosts (no netem here)")
    parser.add_argument("--host-transport", choices=("tls", "quic"), default="tls",
                        help="what the routers peer over between hosts, mutual TLS either way (default tls)")
    parser.add_argument("--host-tcp-defaults", action="store_true",
                        help="keep Linux's TCP defaults on the routes between hosts (rto_min 200 ms, "
                             "delayed ACKs) instead of the tuned route (docs/NETWORKED.md)")
    parser.add_argument("--agent-clock-offset", type=_clock_offset, action="append", default=[],
                        metavar="ID=S", help="tests: offset robot ID's clock by S seconds (repeatable)")
    parser.add_argument(
        "--zenoh-tls", action="store_true",
        help="mutual TLS between the router and every process (per-run CA, made with openssl)",
    )
    add_common_arguments(parser)


def config_from_args(args: argparse.Namespace) -> UpConfig:
    return UpConfig(
        scenario_path=args.scenario,
        out_dir=args.out,
        case=args.case,
        duration_s=args.duration,
        vehicles=args.vehicles,
        overrides=_parse_overrides(args),
        tolerate_deaths=args.tolerate_deaths,
        exit_zero=args.exit_zero,
        start_delay_s=args.start_delay,
        start_timeout_s=args.start_timeout_s,
        report=not args.no_report,
        figures=not args.no_figures,
        progress=not args.no_progress,
        hosts=args.hosts,
        host_loss=args.host_loss,
        host_delay_s=args.host_delay,
        host_transport=args.host_transport,
        host_tcp_tuned=not args.host_tcp_defaults,
        agent_clock_offsets_s=dict(args.agent_clock_offset),
        view=getattr(args, "view", False),
        zenoh_tls=args.zenoh_tls,
        restart_limit=args.restart_limit,
        overwrite=args.overwrite,
    )


def _run_from_args(args: argparse.Namespace) -> int:
    from swarm.cli_common import setup_logging

    setup_logging(args, "cgvf-up")
    from swarm.zenoh_session import init_zenoh_logging

    init_zenoh_logging()  # Zenoh's own warnings and errors into this process's log
    return up(config_from_args(args), out=lambda text: print(text, flush=True))


def register(subparsers: Any) -> None:
    """Add ``cgvf up`` to the ``cgvf`` command line (lab/cli.py's SUBCOMMANDS table)."""
    from swarm.cli_common import plain_text

    parser = subparsers.add_parser(
        "up", help="run the whole swarm on this machine", description=plain_text(__doc__.split("\n\n")[0])
    )
    add_up_arguments(parser)
    parser.set_defaults(func=_run_from_args)


def main(argv: Sequence[str] | None = None) -> int:
    from swarm.cli_common import OneLineParser

    parser = OneLineParser(prog="cgvf up")
    add_up_arguments(parser)
    return _run_from_args(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
