"""swarm.procs with real processes: escalation SIGINT -> SIGTERM -> SIGKILL, and no orphan
when the parent is killed with SIGKILL (PR_SET_PDEATHSIG)."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
import uuid
from pathlib import Path

import pytest
from support import wait_for

from swarm.procs import ProcessGroup, pids_with_tag

PY = sys.executable


def _poll(predicate, timeout_s: float) -> bool:  # noqa: ANN001
    return wait_for(predicate, timeout_s, 0.05)


def _child(ignore: list[str], ready: Path) -> list[str]:
    code = textwrap.dedent(
        f"""
        import signal, time, pathlib
        for name in {ignore!r}:
            signal.signal(getattr(signal, name), signal.SIG_IGN)
        pathlib.Path({str(ready)!r}).write_text("up")
        while True:
            time.sleep(0.1)
        """
    )
    return [PY, "-c", code]


@pytest.mark.parametrize(
    ("ignore", "expected"),
    [([], "SIGINT"), (["SIGINT"], "SIGTERM"), (["SIGINT", "SIGTERM"], "SIGKILL")],
)
def test_stop_escalates_to_the_signal_that_works(tmp_path: Path, ignore, expected) -> None:
    tag = f"cgvf-test-{uuid.uuid4().hex}"
    group = ProcessGroup(tmp_path / "logs", tag)
    ready = tmp_path / "ready"
    group.start("child", _child(ignore, ready))
    assert _poll(ready.exists, 10.0), "child never started"
    outcome = group.stop(sigint_timeout_s=0.5, sigterm_timeout_s=0.5)
    assert outcome == {"child": expected}
    assert group.processes["child"].poll() is not None
    assert pids_with_tag(tag) == []


def test_children_stop_on_sigint_when_the_launcher_ignores_it(tmp_path: Path) -> None:
    # A launcher started in the background by a non-interactive shell inherits SIGINT ignored
    # (POSIX), and so would its children (an ignored signal survives exec): each must start with
    # SIGINT at its default, or the orderly stop's first signal does nothing.
    tag = f"cgvf-test-{uuid.uuid4().hex}"
    ready = tmp_path / "ready"
    code = textwrap.dedent(
        f"""
        import signal, time, pathlib, json
        from swarm.procs import ProcessGroup
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # as under `cgvf up ... &` in a script
        group = ProcessGroup(pathlib.Path({str(tmp_path / 'logs')!r}), {tag!r})
        group.start("child", {_child([], ready)!r})
        deadline = time.monotonic() + 10.0
        while not pathlib.Path({str(ready)!r}).exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        print(json.dumps(group.stop(sigint_timeout_s=3.0, sigterm_timeout_s=3.0)))
        """
    )
    done = subprocess.run([PY, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1] == '{"child": "SIGINT"}'
    assert pids_with_tag(tag) == []


def test_unexpected_deaths_names_the_process(tmp_path: Path) -> None:
    group = ProcessGroup(tmp_path / "logs", f"cgvf-test-{uuid.uuid4().hex}")
    group.start("finisher", [PY, "-c", "pass"], expected_exit=True)
    group.start("crasher", [PY, "-c", "import sys; print('boom'); sys.exit(3)"], expected_exit=True)
    assert group.wait(["finisher", "crasher"], 10.0)
    assert [p.name for p in group.unexpected_deaths()] == ["crasher"]
    assert "boom" in (tmp_path / "logs" / "crasher.log").read_text()


def test_sigkill_of_the_parent_leaves_no_orphan(tmp_path: Path) -> None:
    """A parent owning three children (one ignoring SIGINT and SIGTERM) is SIGKILLed."""
    tag = f"cgvf-test-{uuid.uuid4().hex}"
    readies = [tmp_path / f"ready{i}" for i in range(3)]
    parent_code = textwrap.dedent(
        f"""
        import time
        from pathlib import Path
        from swarm.procs import ProcessGroup
        group = ProcessGroup(Path({str(tmp_path / 'logs')!r}), {tag!r})
        ignores = [[], ["SIGINT"], ["SIGINT", "SIGTERM"]]
        for i, ready in enumerate({[str(r) for r in readies]!r}):
            code = (
                "import signal, time, pathlib\\n"
                f"for n in {{ignores[i]!r}}: signal.signal(getattr(signal, n), signal.SIG_IGN)\\n"
                f"pathlib.Path({{ready!r}}).write_text('up')\\n"
                "while True: time.sleep(0.1)\\n"
            )
            group.start(f"c{{i}}", ["{PY}", "-c", code])
        while True:
            time.sleep(0.1)
        """
    )
    parent = subprocess.Popen([PY, "-c", parent_code], start_new_session=True)
    try:
        assert _poll(lambda: all(r.exists() for r in readies), 20.0), "children never started"
        # the parent's own command line carries the tag too
        assert len(set(pids_with_tag(tag)) - {parent.pid}) == 3
        parent.send_signal(signal.SIGKILL)
        parent.wait(10.0)
        assert _poll(lambda: pids_with_tag(tag) == [], 10.0), f"orphans: {pids_with_tag(tag)}"
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait(10.0)
