"""How the launcher takes Ctrl-C: never in the middle of a Zenoh call, never swallowed.

CI once saw ``cgvf up`` ignore a Ctrl-C that arrived while it was opening its progress
session; these tests pin the two properties that rule that class of failure out, and the
stack-dump signal that makes such a hang diagnosable.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from lab.launcher import _Interrupted, _InterruptGate
from swarm.procs import STACK_DUMP_SIGNAL


@pytest.fixture
def gate():
    gate = _InterruptGate()
    previous = signal.signal(signal.SIGINT, gate.handler)
    yield gate
    signal.signal(signal.SIGINT, previous)


def test_a_signal_outside_a_deferred_block_raises_at_once(gate: _InterruptGate) -> None:
    with pytest.raises(_Interrupted):
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(1.0)  # the handler interrupts the sleep


def test_a_signal_inside_a_deferred_block_is_raised_at_its_end(gate: _InterruptGate) -> None:
    finished_inside = False
    with pytest.raises(_Interrupted):
        with gate.deferred():
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)
            finished_inside = True  # the block ran to its end
    assert finished_inside
    assert gate.pending


def test_nested_deferred_blocks_raise_only_at_the_outermost_end(gate: _InterruptGate) -> None:
    steps = []
    with pytest.raises(_Interrupted):
        with gate.deferred():
            with gate.deferred():
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.05)
            steps.append("after inner")
    assert steps == ["after inner"]


def test_no_signal_means_no_exception(gate: _InterruptGate) -> None:
    with gate.deferred():
        pass
    assert not gate.pending


def test_an_except_exception_cannot_swallow_the_interrupt() -> None:
    # library code around a callback often catches Exception; a Ctrl-C must get through it
    assert not issubclass(_Interrupted, Exception)


def test_the_stack_dump_signal_prints_every_thread_and_the_process_goes_on(tmp_path) -> None:
    code = textwrap.dedent(
        """
        import sys, threading, time
        from swarm.procs import enable_stack_dumps
        enable_stack_dumps()
        def parked_worker():
            time.sleep(30)
        threading.Thread(target=parked_worker, daemon=True).start()
        print("ready", flush=True)
        for line in sys.stdin:
            print("still serving", flush=True)
            break
        """
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert proc.stdout.readline().strip() == "ready"
        proc.send_signal(STACK_DUMP_SIGNAL)
        time.sleep(0.5)
        out, err = proc.communicate("go on\n", timeout=10)
    finally:
        proc.kill()
    assert "still serving" in out
    assert "parked_worker" in err and "most recent call first" in err
