"""Wire messages: round trips for every message and a rejection test for each reason code."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from swarm import messages as m
from swarm.messages import (
    Diagnostics,
    EpochAnnouncement,
    EstimateState,
    MessageError,
    ProcessStats,
    RejectCounter,
    RobotState,
    SequenceGuard,
    TargetState,
    VehiclePose,
    VelocityCommand,
    decode,
    decode_or_count,
    keys,
    parse_robot_id,
)

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
ids = st.integers(0, m.MAX_ROBOT_ID)
seqs = st.integers(0, 2**32 - 1)
u32 = st.integers(0, 2**32 - 1)


def vec(k: int) -> st.SearchStrategy[tuple[float, ...]]:
    return st.tuples(*([finite] * k))


robot_states = st.builds(RobotState, ids, seqs, finite, vec(2), vec(2), st.floats(0, 1e3))
target_states = st.builds(TargetState, seqs, finite, vec(2), vec(2))
estimates = st.builds(EstimateState, ids, seqs, finite, vec(2))
commands = st.builds(VelocityCommand, ids, seqs, finite, vec(3))
poses = st.builds(VehiclePose, ids, seqs, finite, vec(3), vec(3))
stats = st.builds(ProcessStats, ids, seqs, finite, u32, u32, u32, u32, u32, u32, finite, finite, u32)
epochs = st.builds(EpochAnnouncement, seqs, finite, finite)
clock_readings = st.builds(m.ClockReading, ids, seqs, finite, finite)


@st.composite
def diagnostics(draw: st.DrawFn) -> Diagnostics:
    n = draw(st.integers(1, 6))
    return Diagnostics(
        robot_id=draw(ids), seq=draw(seqs), t_s=draw(finite), x=draw(vec(n)), omega=draw(vec(2)),
        omega_hat=draw(vec(2)), omega_rate=draw(vec(2)), phi=draw(vec(n)), eta=draw(vec(2)), u=draw(vec(n)),
        min_neighbour_distance=draw(st.one_of(st.just(math.inf), st.floats(0, 1e6))),
        neighbour_ids=tuple(draw(st.lists(ids, max_size=30))),
        missed_deadlines=draw(u32), link_dropped=draw(u32), link_delayed=draw(u32), rx_rejected=draw(u32),
        t_compute_s=draw(st.floats(0, 10)),
    )


all_messages = st.one_of(
    robot_states, target_states, estimates, commands, poses, stats, epochs, clock_readings, diagnostics()
)


@given(all_messages)
def test_round_trip_every_message(msg: m.Message) -> None:
    buf = msg.to_bytes()
    assert buf[:2] == b"CG" and buf[2] == m.VERSION and buf[3] == msg.TYPE
    key = msg.key("demo")
    again = type(msg).from_bytes(buf, key)
    assert again == msg
    assert decode(buf, key) == msg


@given(robot_states)
def test_robot_state_is_compact(msg: RobotState) -> None:
    assert len(msg.to_bytes()) == 4 + 4 + 4 + 8 * 6  # header, id, seq, then t, omega, rate, speed bound


def test_numpy_inputs_are_accepted_and_stored_as_tuples() -> None:
    msg = RobotState(np.int64(3), np.uint32(7), np.float64(1.5), np.array([0.1, 0.2]), np.array([1.0, -1.0]))
    assert msg.omega_rad == (0.1, 0.2) and isinstance(msg.robot_id, int)
    assert RobotState.from_bytes(msg.to_bytes()) == msg


def _sample_diag(**overrides: object) -> Diagnostics:
    fields = dict(robot_id=2, seq=5, t_s=1.0, x=(1.0, 2.0, 3.0), omega=(0.0, 1.0), omega_hat=(0.0, 0.0),
                  omega_rate=(1.0, 1.0), phi=(0.0, 0.0, 0.0), eta=(0.0, 0.0), u=(1.0, 1.0, 1.0),
                  min_neighbour_distance=0.5, neighbour_ids=(1, 4))
    fields.update(overrides)
    return Diagnostics(**fields)  # type: ignore[arg-type]


def _reason(cls: type, buf: bytes, key: str | None = None) -> str:
    with pytest.raises(MessageError) as info:
        cls.from_bytes(buf, key)
    return info.value.reason


GOOD = RobotState(3, 1, 0.5, (1.0, 2.0), (3.0, 4.0))


def test_reject_short() -> None:
    assert _reason(RobotState, b"CG") == "short"
    assert _reason(Diagnostics, _sample_diag().to_bytes()[:10]) == "short"


def test_reject_magic() -> None:
    assert _reason(RobotState, b"XX" + GOOD.to_bytes()[2:]) == "magic"


def test_reject_version() -> None:
    buf = bytearray(GOOD.to_bytes())
    buf[2] = 2
    assert _reason(RobotState, bytes(buf)) == "version"


def test_reject_type() -> None:
    assert _reason(RobotState, TargetState(1, 0.0, (0, 0), (0, 0)).to_bytes()) == "type"
    unknown = bytearray(GOOD.to_bytes())
    unknown[3] = 99
    with pytest.raises(MessageError) as info:
        decode(bytes(unknown))
    assert info.value.reason == "type"
    # the right bytes on the wrong kind of key are also a type error
    assert _reason(RobotState, GOOD.to_bytes(), "cgvf/demo/diag/3") == "type"


def test_reject_length() -> None:
    assert _reason(RobotState, GOOD.to_bytes() + b"\0") == "length"
    assert _reason(RobotState, GOOD.to_bytes()[:-1]) == "length"
    diag = _sample_diag().to_bytes()
    assert _reason(Diagnostics, diag[:-4]) == "length"
    # a count prefix that claims more neighbours than the payload holds
    lying = bytearray(diag)
    struct.pack_into("<I", lying, 4 + 4 + 4 + 8 + 4, 3)
    assert _reason(Diagnostics, bytes(lying)) == "length"


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_reject_non_finite(value: float) -> None:
    assert _reason(RobotState, RobotState(3, 1, 0.5, (value, 0.0), (0.0, 0.0)).to_bytes()) == "non_finite"
    assert _reason(RobotState, RobotState(3, 1, value, (0.0, 0.0), (0.0, 0.0)).to_bytes()) == "non_finite"
    assert _reason(VehiclePose, VehiclePose(1, 1, 0.0, (0, 0, 0), (0, value, 0)).to_bytes()) == "non_finite"
    assert _reason(Diagnostics, _sample_diag(phi=(0.0, value, 0.0)).to_bytes()) == "non_finite"


def test_min_neighbour_distance_may_be_inf_but_not_nan() -> None:
    assert Diagnostics.from_bytes(_sample_diag(min_neighbour_distance=math.inf).to_bytes())
    assert _reason(Diagnostics, _sample_diag(min_neighbour_distance=math.nan).to_bytes()) == "non_finite"


def test_reject_id_mismatch() -> None:
    assert _reason(RobotState, GOOD.to_bytes(), keys.omega("demo", 4)) == "id_mismatch"
    assert _reason(RobotState, GOOD.to_bytes(), "cgvf/demo/omega/abc") == "id_mismatch"
    assert _reason(Diagnostics, _sample_diag().to_bytes(), keys.diag("demo", 9)) == "id_mismatch"
    assert RobotState.from_bytes(GOOD.to_bytes(), keys.omega("demo", 3)) == GOOD


def test_reject_range() -> None:
    too_big_id = bytearray(GOOD.to_bytes())
    struct.pack_into("<I", too_big_id, 4, 2**31)
    assert _reason(RobotState, bytes(too_big_id)) == "range"
    negative_neighbour = bytearray(_sample_diag().to_bytes())
    struct.pack_into("<i", negative_neighbour, Diagnostics.wire_size(3, 2) - 24 - 8, -1)
    assert _reason(Diagnostics, bytes(negative_neighbour)) == "range"
    zero_dimension = bytearray(_sample_diag().to_bytes())
    struct.pack_into("<I", zero_dimension, 4 + 4 + 4 + 8, 0)
    assert _reason(Diagnostics, bytes(zero_dimension)) == "range"


def test_seq_backwards_and_duplicates_are_rejected_until_reset() -> None:
    guard = SequenceGuard()
    assert guard.accept(3, 10)
    assert not guard.accept(3, 10)
    assert not guard.accept(3, 9)
    assert guard.accept(4, 0)  # per sender
    assert guard.accept(3, 12)  # gaps are fine (loss)
    assert not guard.accept(3, 0)  # a restart is not guessed ...
    guard.reset(3)
    assert guard.accept(3, 0)  # ... only allowed after an explicit reset
    assert guard.rejected == 3
    with pytest.raises(MessageError) as info:
        guard.require(3, 0)
    assert info.value.reason == "seq_backwards"


def test_one_forged_number_cannot_lock_a_sender_out() -> None:
    """seq 2^32-1 once used to make every later real message seq_backwards for the rest of the run."""
    guard = SequenceGuard()
    for seq in range(10):
        assert guard.accept(0, seq)
    assert guard.check(0, 2**32 - 1) == "seq_backwards"  # 10 behind, modulo 2^32
    assert guard.check(0, 2**31) == "seq_jump"  # far ahead: not believed from one message
    assert guard.check(0, 2**31 + 1) == "seq_jump"
    assert guard.accept(0, 10) and guard.accept(0, 11)
    assert guard.last(0) == 11 and guard.resyncs == 0


def test_a_restarted_sender_is_resynchronised_and_counted() -> None:
    guard = SequenceGuard()
    for seq in range(1000, 1010):
        assert guard.accept(7, seq)
    assert guard.check(7, 0) == "seq_jump" and guard.check(7, 1) == "seq_jump"
    assert guard.accept(7, 2)  # the third consecutive number: it restarted
    assert guard.resyncs == 1 and guard.last(7) == 2
    assert guard.accept(7, 3)


def test_sequence_numbers_wrap_around_uint32() -> None:
    guard = SequenceGuard()
    assert guard.accept(1, 2**32 - 2) and guard.accept(1, 2**32 - 1)
    assert guard.accept(1, 0) and guard.accept(1, 1)
    assert guard.check(1, 2**32 - 1) == "seq_backwards"


def test_a_message_from_the_future_is_rejected_before_it_touches_the_guard() -> None:
    rejects = RejectCounter()
    guard = SequenceGuard()
    key = keys.omega("demo", 3)
    forged = RobotState(3, 2**32 - 1, 1e9, (0.0, 0.0), (0.0, 0.0))
    assert decode_or_count(RobotState, forged.to_bytes(), key, rejects, guard, now=10.0) is None
    assert rejects.as_dict().get("from_future") == 1 and guard.last(3) is None
    fine = RobotState(3, 5, 10.5, (0.0, 0.0), (0.0, 0.0))  # within the clock tolerance
    assert decode_or_count(RobotState, fine.to_bytes(), key, rejects, guard, now=10.0) == fine


def test_decode_or_count_counts_each_reason_and_never_raises() -> None:
    rejects = RejectCounter()
    guard = SequenceGuard()
    key = keys.omega("demo", 3)
    assert decode_or_count(RobotState, GOOD.to_bytes(), key, rejects, guard) == GOOD
    assert decode_or_count(RobotState, GOOD.to_bytes(), key, rejects, guard) is None  # duplicate
    assert decode_or_count(RobotState, b"junk", key, rejects, guard) is None
    assert decode_or_count(RobotState, GOOD.to_bytes(), keys.omega("demo", 5), rejects, guard) is None
    assert rejects.as_dict() == {"seq_backwards": 1, "magic": 1, "id_mismatch": 1}
    assert rejects.total == 3 and rejects["short"] == 0


def test_sender_side_errors_name_the_field() -> None:
    with pytest.raises(ValueError, match=r"RobotState.omega_rad: must have 2 values"):
        RobotState(1, 1, 0.0, (1.0,), (0.0, 0.0))
    with pytest.raises(ValueError, match=r"RobotState.robot_id"):
        RobotState(-1, 1, 0.0, (1.0, 0.0), (0.0, 0.0))
    with pytest.raises(ValueError, match=r"Diagnostics.phi: must have 3 values"):
        _sample_diag(phi=(0.0, 0.0))
    with pytest.raises(ValueError, match=r"swarm.id"):
        keys.omega("a/b", 1)


def test_keys() -> None:
    assert keys.omega("demo", 3) == "cgvf/demo/omega/3"
    assert keys.omega_all("demo") == "cgvf/demo/omega/*"
    assert keys.target("demo") == "cgvf/demo/target"
    assert keys.estimate("demo", 1) == "cgvf/demo/estimate/1"
    assert keys.cmd("demo", 1) == "cgvf/demo/cmd/1"
    assert keys.pose("demo", 1) == "cgvf/demo/pose/1"
    assert keys.diag("demo", 1) == "cgvf/demo/diag/1"
    assert keys.alive("demo", "agent", 7) == "cgvf/demo/alive/agent/7"
    assert keys.alive_all("demo") == "cgvf/demo/alive/**"
    assert parse_robot_id("cgvf/demo/omega/17") == 17
    with pytest.raises(ValueError, match="robot id"):
        parse_robot_id("cgvf/demo/omega/-1")


def test_buffers_other_than_bytes_decode() -> None:
    buf = GOOD.to_bytes()
    assert RobotState.from_bytes(bytearray(buf)) == GOOD
    assert RobotState.from_bytes(memoryview(buf)) == GOOD
    diag = _sample_diag()
    assert Diagnostics.from_bytes(memoryview(diag.to_bytes())) == diag


def test_process_stats_key_carries_the_role() -> None:
    stats = ProcessStats(robot_id=4, seq=1, t_s=2.0, messages_rx=10)
    key = stats.key("demo", "agent")
    assert key == "cgvf/demo/stats/agent/4"
    assert ProcessStats.from_bytes(stats.to_bytes(), key) == stats
    assert _reason(ProcessStats, stats.to_bytes(), "cgvf/demo/stats/agent/5") == "id_mismatch"


def test_clock_reading_key_is_the_agents_clock_queryable() -> None:
    reading = m.ClockReading(robot_id=4, seq=1, t_query_s=1.0, t_reply_s=1.3)
    assert reading.key("demo") == keys.clock("demo", 4) == "cgvf/demo/clock/4"
    assert m.ClockReading.from_bytes(reading.to_bytes(), "cgvf/demo/clock/4") == reading
    with pytest.raises(MessageError):
        m.ClockReading.from_bytes(reading.to_bytes(), "cgvf/demo/clock/5")


def test_epoch_announcement_and_barrier_keys() -> None:
    msg = EpochAnnouncement(seq=1, epoch_s=1.8e9, announced_s=1.8e9 - 2.0)
    assert msg.key("demo") == keys.epoch("demo") == "cgvf/demo/epoch"
    assert EpochAnnouncement.from_bytes(msg.to_bytes(), keys.epoch("demo")) == msg
    bad = msg.to_bytes()[:-8] + struct.pack("<d", math.nan)
    assert _reason(EpochAnnouncement, bad) == "non_finite"
    assert keys.ready("demo", "vehicle", 2) == "cgvf/demo/ready/vehicle/2"
    assert m.parse_role_id(keys.ready("demo", "agent", 17)) == ("agent", 17)
    assert keys.startup("demo", 2, "takeoff") == "cgvf/demo/startup/vehicle/2/takeoff"
    with pytest.raises(ValueError, match="phase"):
        keys.startup("demo", 2, "take/off")
