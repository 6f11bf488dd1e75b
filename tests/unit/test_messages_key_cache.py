"""The key check remembers keys it accepted: it must still reject every wrong pairing after that."""

from __future__ import annotations

import pytest

from swarm import messages as wire


def _state(robot_id: int) -> bytes:
    return wire.RobotState(robot_id, 1, 0.0, (0.0, 0.0), (0.0, 0.0), 1.0).to_bytes()


def test_a_key_accepted_once_still_rejects_another_sender_or_kind() -> None:
    key = wire.keys.omega("cache", 3)
    for _ in range(3):  # accepted, then served from what was seen
        assert wire.RobotState.from_bytes(_state(3), key).robot_id == 3
    with pytest.raises(wire.MessageError) as error:
        wire.RobotState.from_bytes(_state(4), key)
    assert error.value.reason == "id_mismatch"
    target = wire.TargetState(1, 0.0, (0.0, 0.0), (0.0, 0.0)).to_bytes()
    wire.TargetState.from_bytes(target, wire.keys.target("cache"))
    with pytest.raises(wire.MessageError) as error:
        wire.TargetState.from_bytes(target, key)
    assert error.value.reason == "type"


def test_the_memory_of_keys_is_bounded(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(wire, "_KEYS_SEEN_MAX", 4)
    wire._KEYS_SEEN.clear()
    for robot_id in range(10):
        wire.RobotState.from_bytes(_state(robot_id), wire.keys.omega("cache", robot_id))
    assert 0 < len(wire._KEYS_SEEN) <= 4
