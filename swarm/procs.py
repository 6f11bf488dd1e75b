"""Process-group management for the one-machine launcher.

Every child of ``cgvf up`` is started in its own session (its own process group, so a
signal to the group reaches anything it spawns) with ``PR_SET_PDEATHSIG`` set: when the
launcher dies - even by SIGKILL, when no Python code of ours runs - the kernel sends
SIGKILL to each child. That is what makes "no orphan, whatever happens to the launcher"
hold without a watchdog process.

Orderly stop (:meth:`ProcessGroup.stop`) escalates per child: SIGINT to its group, then
SIGTERM, then SIGKILL, each after a timeout.

Limitation (Linux semantics): the death signal fires when the *thread* that forked the
child exits, so children must be started from the launcher's main thread.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import faulthandler
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

PR_SET_PDEATHSIG = 1
"""prctl option number from <linux/prctl.h>."""

RUN_TAG_ENV = "CGVF_RUN_TAG"
"""Environment variable carrying the run's tag into every child.

Not configuration (no child reads it): it lets tests and operators find every process of
one run by scanning ``/proc/<pid>/environ``, even processes whose command line does not
name the run directory (the router)."""

_libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
# Resolved here, in the parent: the preexec hook runs between fork and exec, where loading
# a library is not safe.
_prctl = _libc.prctl


STACK_DUMP_SIGNAL = signal.SIGUSR1
"""``kill -USR1 <pid>`` makes any cgvf process print every thread's Python stack to its
stderr (its log under ``cgvf up``) and go on: the first thing to look at when one hangs."""


def enable_stack_dumps() -> None:
    """Install the :data:`STACK_DUMP_SIGNAL` handler (faulthandler's: it works in C, without
    the GIL, so it reports even a process deadlocked in native code)."""
    # the process's own stderr (its log under cgvf up), not a replacement such as a test's capture
    stream = sys.__stderr__
    try:
        faulthandler.register(STACK_DUMP_SIGNAL, file=stream, all_threads=True, chain=False)
    except (AttributeError, ValueError, OSError):
        pass  # no real stderr (closed, or not a file): nowhere to dump to, and nothing to break


class ProcessError(RuntimeError):
    """A managed process could not be started or died unexpectedly."""


AUTOGROUP = "/proc/self/autogroup"


def _set_autogroup_nice(niceness: int) -> None:
    """Give the child's autogroup the child's niceness (between fork and exec: raw syscalls only).

    Linux with CONFIG_SCHED_AUTOGROUP (on by default here and in Ubuntu's kernels) shares the CPU
    between autogroups first and by each process's nice value only inside one, and every
    ``setsid()`` opens a new autogroup, at nice 0. Each child starts in a session of its own, so
    its own nice value alone changed nothing: an agent at nice 10 weighed as much as the bridge
    (tests/unit/test_launcher_plan.py; bench/README.md "Autogroups"). Raising the niceness needs
    no privilege; a kernel without autogroups has no such file.
    """
    try:
        fd = os.open(AUTOGROUP, os.O_WRONLY)
    except OSError:
        return
    try:
        os.write(fd, str(niceness).encode())
    except OSError:
        pass
    finally:
        os.close(fd)


def _death_signal_hook(parent_pid: int, death_signal: int, nice: int = 0) -> Callable[[], None]:
    def hook() -> None:
        _prctl(PR_SET_PDEATHSIG, death_signal, 0, 0, 0)
        # A launcher started in the background by a non-interactive shell (``cgvf up ... &`` in a
        # script, nohup) inherits SIGINT ignored (POSIX), an ignored signal stays ignored across
        # exec, and Python then installs no KeyboardInterrupt handler: every child would ignore
        # the orderly stop's SIGINT and wait for SIGTERM. Each child starts with the default.
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        if nice:
            _set_autogroup_nice(os.nice(nice))
        # The parent may have died between fork and prctl; the death signal would then
        # never come, so check once more and leave.
        if os.getppid() != parent_pid:
            os._exit(1)

    return hook


@dataclass
class ManagedProcess:
    """One child: its name (as shown to the user), argv, log file and Popen handle."""

    name: str
    argv: list[str]
    log_path: Path
    popen: subprocess.Popen[bytes]
    expected_exit: bool = False
    started_monotonic_s: float = field(default_factory=time.monotonic)

    @property
    def pid(self) -> int:
        return self.popen.pid

    def poll(self) -> int | None:
        return self.popen.poll()


def _signal_group(pid: int, sig: int) -> None:
    try:
        os.killpg(pid, sig)
    except (ProcessLookupError, PermissionError):
        # Already gone (a zombie group leader still has a group; an empty one does not).
        pass


def pids_with_tag(tag: str) -> list[int]:
    """PIDs of live processes whose environment or command line contains ``tag``.

    Zombies are skipped: they hold no resources beyond their table entry and are reaped
    by whoever inherited them.
    """
    found: list[int] = []
    needle = tag.encode()
    own = os.getpid()
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) == own:
            continue
        base = f"/proc/{entry}"
        try:
            with open(f"{base}/stat", "rb") as f:
                stat = f.read()
            state = stat[stat.rfind(b")") + 2 : stat.rfind(b")") + 3]
            if state in (b"Z", b"X"):
                continue
            with open(f"{base}/cmdline", "rb") as f:
                cmdline = f.read()
            try:
                with open(f"{base}/environ", "rb") as f:
                    environ = f.read()
            except PermissionError:
                environ = b""
        except (FileNotFoundError, ProcessLookupError, PermissionError):
            continue
        if needle in cmdline or needle in environ:
            found.append(int(entry))
    return found


class ProcessGroup:
    """The launcher's children, started with a death signal and stopped by escalation.

    Parameters
    ----------
    log_dir : directory for ``<name>.log`` (stdout and stderr of each child).
    run_tag : value of ``CGVF_RUN_TAG`` in every child's environment.
    death_signal : signal the kernel sends a child when the launcher dies. SIGKILL because
        a launcher killed that hard is not going to collect anything; children must not
        outlive it even if they ignore or are slow to handle SIGTERM.
    """

    def __init__(self, log_dir: Path, run_tag: str, death_signal: int = signal.SIGKILL) -> None:
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.run_tag = run_tag
        self.death_signal = death_signal
        self.processes: dict[str, ManagedProcess] = {}

    def start(
        self,
        name: str,
        argv: Sequence[str],
        env: Mapping[str, str] | None = None,
        expected_exit: bool = False,
        nice: int = 0,
    ) -> ManagedProcess:
        """Start ``argv`` as child ``name``; its output goes to ``log_dir/<name>.log``.

        ``expected_exit`` marks a child that is meant to finish on its own (a process with
        ``--duration``); :meth:`unexpected_deaths` ignores its clean exits. ``nice`` is added to
        the child's niceness (>= 0: lowering it would need privileges).
        """
        if nice < 0:
            raise ProcessError(f"{name}: nice must be >= 0, got {nice}")
        if name in self.processes:
            raise ProcessError(f"process name {name!r} used twice")
        log_path = self.log_dir / f"{name}.log"
        child_env = dict(os.environ if env is None else env)
        child_env[RUN_TAG_ENV] = self.run_tag
        # Children log as they go; without this a killed child loses its last lines.
        child_env["PYTHONUNBUFFERED"] = "1"
        with open(log_path, "wb") as log:
            try:
                popen = subprocess.Popen(
                    list(argv),
                    stdin=subprocess.DEVNULL,
                    stdout=log,
                    stderr=subprocess.STDOUT,
                    env=child_env,
                    start_new_session=True,
                    preexec_fn=_death_signal_hook(os.getpid(), self.death_signal, nice),
                )
            except OSError as exc:
                raise ProcessError(f"{name}: cannot start {argv[0]!r}: {exc}") from exc
        proc = ManagedProcess(name, list(argv), log_path, popen, expected_exit)
        self.processes[name] = proc
        return proc

    def alive(self) -> list[ManagedProcess]:
        return [p for p in self.processes.values() if p.poll() is None]

    def unexpected_deaths(self) -> list[ManagedProcess]:
        """Children that exited although they should still run, or exited non-zero."""
        dead = []
        for proc in self.processes.values():
            code = proc.poll()
            if code is None:
                continue
            if code != 0 or not proc.expected_exit:
                dead.append(proc)
        return dead

    def wait(
        self,
        names: Iterable[str],
        timeout_s: float,
        poll_s: float = 0.05,
        clock: Callable[[], float] = time.monotonic,
    ) -> bool:
        """Wait until every named child has exited; True if they all did before the deadline."""
        procs = [self.processes[n] for n in names]
        deadline = clock() + timeout_s
        while True:
            if all(p.poll() is not None for p in procs):
                return True
            if clock() >= deadline:
                return False
            time.sleep(poll_s)

    def stop(
        self,
        names: Iterable[str] | None = None,
        sigint_timeout_s: float = 5.0,
        sigterm_timeout_s: float = 3.0,
    ) -> dict[str, str]:
        """Stop the named children (default: all) by escalation; returns how each ended.

        SIGINT goes to each child's whole process group so grandchildren stop too. The
        returned mapping says, per name, ``"exited"`` (already gone), ``"SIGINT"``,
        ``"SIGTERM"`` or ``"SIGKILL"`` - the signal that finally stopped it.
        """
        selected = list(self.processes) if names is None else list(names)
        procs = [self.processes[n] for n in selected]
        outcome: dict[str, str] = {p.name: "exited" for p in procs if p.poll() is not None}
        for sig, timeout_s in (
            (signal.SIGINT, sigint_timeout_s),
            (signal.SIGTERM, sigterm_timeout_s),
            (signal.SIGKILL, 5.0),
        ):
            running = [p for p in procs if p.poll() is None]
            if not running:
                break
            for p in running:
                _signal_group(p.pid, sig)
                outcome[p.name] = signal.Signals(sig).name
            self.wait([p.name for p in running], timeout_s)
        return outcome
