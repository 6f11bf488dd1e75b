"""The compiled receive shortcut (``swarm/_wire.c``'s ``take``) against its Python reference
(``swarm.messages._take_robot_states_py``).

Both take a batch of samples while each is a plain RobotState and stop at the first that is not,
having changed nothing for it. Over random streams mixing every kind of sample a receiver meets
(well formed, repeated, reordered, jumped, forged, malformed, from the future, its own, not
tuples, bytearrays, keys never checked) the two return the same index and leave the same
``heard``, ``items`` and sequence guard after every call. ``test_agent_receive`` holds the whole
receive path, whichever of the two runs, to the checked path.
"""

from __future__ import annotations

import math
import os
import random
import shutil
import struct
import sysconfig
from typing import Any

import pytest

from swarm import messages as wire

COMPILED = wire._WIRE
needs_wire = pytest.mark.skipif(COMPILED is None, reason="swarm._wire is not built here")
SWARM = "take"
OWN = 0


def test_the_receive_shortcut_is_built_where_a_compiler_is() -> None:
    # as cgvf._core (test_networked_core): a silent fallback would leave every agent on the slower path
    compiler = (sysconfig.get_config_var("CC") or "cc").split()[0]
    if shutil.which(compiler) is None:
        pytest.skip(f"no C compiler ({compiler}) here: the Python path runs")
    if os.environ.get("CGVF_CORE") == "python":
        assert COMPILED is None
        return
    assert COMPILED is not None, "swarm._wire did not build: run `make venv` and read pip's output"


def _compiled_take(
    samples: Any, start: int, guard: wire.SequenceGuard, future: float, t_receive: float,
    arrived_after: float | None, heard: list[Any], items: list[Any],
) -> int:
    assert COMPILED is not None
    return int(COMPILED.take(
        samples, start, wire._KEYS_SEEN, wire.RobotState.KIND, guard._last, guard._candidate, guard.window, OWN,
        future, t_receive, arrived_after, heard, items, wire.VERSION, wire.RobotState.TYPE, wire.MAX_ROBOT_ID,
    ))  # fmt: skip


def _python_take(
    samples: Any, start: int, guard: wire.SequenceGuard, future: float, t_receive: float,
    arrived_after: float | None, heard: list[Any], items: list[Any],
) -> int:
    return wire._take_robot_states_py(samples, start, guard, OWN, future, t_receive, arrived_after, heard, items)


def _state(robot: int, seq: int, t_send: float, rng: random.Random) -> bytes:
    omega = (rng.uniform(-3, 3), rng.uniform(-3, 3))
    return wire.RobotState(robot, seq, t_send, omega, (rng.uniform(-1, 1), 0.25), rng.uniform(0.05, 2.0)).to_bytes()


def _batch(rng: random.Random, seq: dict[int, int], t: float) -> list[Any]:
    batch: list[Any] = []
    for _ in range(rng.randint(0, 14)):
        robot = rng.randrange(9)  # 0 is the receiver itself; 8's key is never checked first
        roll = rng.random()
        if roll < 0.65:
            step = rng.choice((1, 1, 1, 2, 7, wire.SEQ_WINDOW, wire.SEQ_WINDOW + 1))  # the window's edge, in and out
            seq[robot] = (seq[robot] + step) % 2**32
        elif roll < 0.75:
            seq[robot] = max(seq[robot] - rng.randint(0, 3), 0)  # repeated or reordered
        elif roll < 0.8:
            seq[robot] = rng.choice((2**32 - 1, 2**32 - 2))  # just below the wrap
        else:
            s = rng.choice((seq[robot] + 10_000, rng.randrange(2**32)))  # a jump: a candidate run
            batch.append((_state(robot, s % 2**32, t, rng), wire.keys.omega(SWARM, robot)))
            continue
        t_send = t - rng.uniform(0.0, 0.05)
        if rng.random() < 0.04:
            t_send = t + rng.choice((0.5, 2.0, 50.0))  # from the future, within the tolerance or not
        payload: Any = _state(robot, seq[robot], t_send, rng)
        key: Any = wire.keys.omega(SWARM, robot)
        fault = rng.random()
        if fault < 0.02:
            payload = payload[:-1]
        elif fault < 0.04:
            payload = b"CX" + payload[2:]
        elif fault < 0.05:
            payload = payload[:2] + bytes([wire.VERSION + 1]) + payload[3:]
        elif fault < 0.06:
            payload = payload[:3] + bytes([wire.TargetState.TYPE]) + payload[4:]
        elif fault < 0.08:
            at = rng.choice((12, 20, 28, 36, 44, 52))  # one of the six floats
            payload = payload[:at] + struct.pack("<d", rng.choice((math.inf, -math.inf, math.nan))) + payload[at + 8 :]
        elif fault < 0.09:
            payload = payload[:4] + struct.pack("<I", 2**31) + payload[8:]  # an id past MAX_ROBOT_ID
        elif fault < 0.11:
            key = wire.keys.omega(SWARM, (robot + 1) % 8)  # forged: on another robot's key
        elif fault < 0.12:
            payload = bytearray(payload)  # taken as bytes are
        elif fault < 0.125:
            payload = memoryview(payload)  # left to the checked path
        elif fault < 0.13:
            key = _Key(key)  # a str subclass: the same
        sample: Any = (payload, key)
        if fault > 0.99:
            sample = [payload, key]  # not a tuple
        elif fault > 0.98:
            sample = (payload, key, None)
        batch.append(sample)
    return batch


class _Key(str):
    pass


def _primed_guards(rng: random.Random) -> tuple[wire.SequenceGuard, wire.SequenceGuard]:
    guards = (wire.SequenceGuard(), wire.SequenceGuard())
    for robot in range(1, 8):
        if rng.random() < 0.7:
            last = rng.randrange(2**32)
            for guard in guards:
                guard._last[robot] = last
        if rng.random() < 0.3:
            candidate = (rng.randrange(2**32), 1)
            for guard in guards:
                guard._candidate[robot] = candidate
    return guards


@needs_wire
@pytest.mark.parametrize("seed", range(12))
def test_compiled_take_is_the_python_take(seed: int) -> None:
    rng = random.Random(seed)
    for robot in range(8):  # robot 8's key is left unchecked
        key = wire.keys.omega(SWARM, robot)
        wire.RobotState.from_bytes(_state(robot, 1, 0.0, rng), key)
    c_guard, py_guard = _primed_guards(rng)
    seq = {robot: rng.randrange(2**32) for robot in range(9)}
    calls = stops = 0
    for k in range(300):
        t = 0.02 * k
        batch = _batch(rng, seq, t)
        future = max(t, 0.0) + wire.FUTURE_TOLERANCE_S
        arrived_after = None if rng.random() < 0.5 else t - rng.uniform(0.0, 0.04)
        c_heard: list[Any] = []
        c_items: list[Any] = []
        py_heard: list[Any] = []
        py_items: list[Any] = []
        i = 0
        while i <= len(batch):
            c_i = _compiled_take(batch, i, c_guard, future, t, arrived_after, c_heard, c_items)
            py_i = _python_take(batch, i, py_guard, future, t, arrived_after, py_heard, py_items)
            calls += 1
            assert c_i == py_i, (k, i, batch[i:])
            assert c_heard == py_heard and c_items == py_items
            assert c_guard._last == py_guard._last, {r: (c_guard._last.get(r), py_guard._last.get(r)) for r in range(9)}
            assert c_guard._candidate == py_guard._candidate, (c_guard._candidate, py_guard._candidate)
            if c_i >= len(batch):
                break
            stops += 1
            sample = batch[c_i]
            assert c_i >= i
            # as the agent does: the checked path judges the one that stopped the run
            if type(sample) is tuple and len(sample) == 2:
                try:
                    msg = wire.RobotState.from_bytes(bytes(sample[0]), str(sample[1]))
                except wire.MessageError:
                    pass
                else:
                    assert c_guard.check(msg.robot_id, msg.seq) == py_guard.check(msg.robot_id, msg.seq)
            i = c_i + 1
        for row in c_heard:
            assert type(row[0]) is int and row[0] != OWN
    # the streams reach both ends: long runs taken, and many stops
    assert stops > 300 and calls > 600


@needs_wire
def test_compiled_take_values() -> None:
    rng = random.Random(7)
    key = wire.keys.omega(SWARM, 3)
    payload = wire.RobotState(3, 41, 1.5, (0.25, -1.0), (0.1, 0.2), 0.75).to_bytes()
    wire.RobotState.from_bytes(payload, key)
    own = wire.RobotState(OWN, 5, 1.5, (0.0, 0.0), (0.0, 0.0), 0.5).to_bytes()
    wire.RobotState.from_bytes(own, wire.keys.omega(SWARM, OWN))
    guard = wire.SequenceGuard()
    guard._last[3] = 40
    guard._candidate[3] = (9000, 1)
    heard: list[Any] = []
    items: list[Any] = []
    samples = [(own, wire.keys.omega(SWARM, OWN)), (payload, key), (payload, key)]
    # the own state is judged by the guard but not heard; the repeat stops the run
    assert _compiled_take(samples, 0, guard, 2.0, 1.6, 1.55, heard, items) == 2
    assert heard == [(3, 1.55, 1.5)]
    assert items == [(3, 1.5, (0.25, -1.0), 0.75)]
    assert guard._last == {3: 41, OWN: 5} and guard._candidate == {}
    assert _compiled_take(samples, 3, guard, 2.0, 1.6, None, heard, items) == 3
    # arrival: never before it was sent, never after it was received
    heard.clear()
    guard._last[3] = 40
    _compiled_take(samples, 1, guard, 2.0, 1.6, 1.0, heard, items)
    assert heard == [(3, 1.5, 1.5)]
    heard.clear()
    guard._last[3] = 40
    _compiled_take(samples, 1, guard, 2.0, 1.45, 1.48, heard, items)
    assert heard == [(3, 1.45, 1.5)]
    # from the future: stops, nothing changed
    guard._last[3] = 40
    assert _compiled_take(samples, 1, guard, 1.4, 1.6, None, heard, items) == 1
    assert guard._last[3] == 40
    # an id past MAX_ROBOT_ID stops the run even on a key checked for it (the checked path never
    # records one; the bound is the compiled code's own, so it is tried here directly)
    far = 2**31
    wire._KEYS_SEEN.add((key, wire.RobotState.KIND, far))
    try:
        forged = payload[:4] + struct.pack("<I", far) + payload[8:]
        assert _compiled_take([(forged, key)], 0, guard, 2.0, 1.6, None, heard, items) == 0
        assert far not in guard._last
    finally:
        wire._KEYS_SEEN.discard((key, wire.RobotState.KIND, far))
    # a start past the end takes nothing and says the end; one before the start is the start
    for start in (len(samples) + 5, -3):
        c_guard, py_guard = wire.SequenceGuard(), wire.SequenceGuard()
        got = [
            take(samples, start, g, 2.0, 1.6, None, [], [])
            for take, g in ((_compiled_take, c_guard), (_python_take, py_guard))
        ]
        assert got[0] == got[1] == (len(samples) if start > 0 else 2), (start, got)
        assert c_guard._last == py_guard._last
    # bad arguments are errors, not crashes
    with pytest.raises(TypeError):
        COMPILED.take(samples, 0)  # type: ignore[union-attr]
    with pytest.raises(TypeError):
        _compiled_take(42, 0, guard, 2.0, 1.6, None, heard, items)
    with pytest.raises(TypeError):
        _compiled_take(samples, 0, guard, 2.0, 1.6, "soon", heard, items)  # type: ignore[arg-type]
    del rng


def test_take_robot_states_holds_the_guard_lock_and_uses_the_chosen_path(monkeypatch: pytest.MonkeyPatch) -> None:
    key = wire.keys.omega(SWARM, 2)
    payload = wire.RobotState(2, 1, 0.0, (0.0, 0.0), (0.0, 0.0), 0.5).to_bytes()
    wire.RobotState.from_bytes(payload, key)
    guard = wire.SequenceGuard()
    calls: list[bool] = []
    reference = wire._take_robot_states_py

    def python_take(*args: Any) -> int:
        calls.append(guard._lock.locked())
        return reference(*args)

    monkeypatch.setattr(wire, "_WIRE", None)
    monkeypatch.setattr(wire, "_take_robot_states_py", python_take)
    heard: list[Any] = []
    items: list[Any] = []
    assert wire.take_robot_states([(payload, key)], 0, guard, OWN, 1.0, 0.1, None, heard, items) == 1
    assert calls == [True] and heard == [(2, 0.1, 0.0)] and not guard._lock.locked()
