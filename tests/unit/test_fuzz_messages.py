"""Fuzz every wire decoder of ``swarm/messages.py`` (issue 8, "Tests that must exist": fuzz).

Random, truncated, extended, oversized, bit-flipped, NaN/inf-laden, wrong version/type/id and
key-mismatched payloads go into every message class's ``from_bytes``, into :func:`decode` and into
:func:`decode_or_count`. The contract under test: ``from_bytes`` raises only :class:`MessageError`
(with a reason from :data:`REASONS`), ``decode_or_count`` never raises and counts each rejection
once under its reason, and no single forged sequence number locks a sender out of a
:class:`SequenceGuard`.

Hypothesis runs derandomized (the same examples on every run, so CI is reproducible) with a small
``max_examples`` per test, keeping each test within a few seconds.
"""

from __future__ import annotations

import math
import struct
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from swarm import messages as m
from swarm.messages import (
    MESSAGE_TYPES,
    REASONS,
    Diagnostics,
    MessageError,
    RejectCounter,
    SequenceGuard,
    decode,
    decode_or_count,
)

FUZZ = settings(
    derandomize=True,
    deadline=None,
    max_examples=300,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
CLASSES = sorted(MESSAGE_TYPES.values(), key=lambda cls: cls.TYPE)
CLASS_IDS = [cls.__name__ for cls in CLASSES]
SPECIALS = (math.nan, math.inf, -math.inf, -0.0, 5e-324, 1.7976931348623157e308)
ONE_MEGABYTE = 1 << 20

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
any_float = st.floats(width=64) | st.sampled_from(SPECIALS)
u32 = st.integers(0, 2**32 - 1)
robot_ids = st.integers(0, m.MAX_ROBOT_ID)


def fixed_message(cls: type[Any]) -> st.SearchStrategy[Any]:
    """A valid instance of a fixed-layout message class, built from its ``_LAYOUT``."""
    parts: dict[str, st.SearchStrategy[Any]] = {}
    for name, code, count in cls._LAYOUT:
        if count:
            parts[name] = st.tuples(*([finite] * count))
        elif name == "robot_id":
            parts[name] = robot_ids
        elif code == "I":
            parts[name] = u32
        else:
            parts[name] = finite.map(abs) if name in ("cpu_s", "rss_bytes") else finite
    return st.builds(cls, **parts)


@st.composite
def diagnostics(draw: st.DrawFn) -> Diagnostics:
    n = draw(st.integers(1, 6))
    k = draw(st.integers(0, 5))

    def vec(count: int) -> tuple[float, ...]:
        return draw(st.tuples(*([finite] * count)))

    return Diagnostics(
        robot_id=draw(robot_ids),
        seq=draw(u32),
        t_s=draw(finite),
        x=vec(n),
        omega=vec(2),
        omega_hat=vec(2),
        omega_rate=vec(2),
        phi=vec(n),
        eta=vec(2),
        u=vec(n),
        min_neighbour_distance=draw(finite.map(abs)),
        neighbour_ids=tuple(draw(st.lists(robot_ids, min_size=k, max_size=k))),
        missed_deadlines=draw(u32),
        link_dropped=draw(u32),
        link_delayed=draw(u32),
        rx_rejected=draw(u32),
        t_compute_s=draw(finite.map(abs)),
    )


def valid(cls: type[Any]) -> st.SearchStrategy[Any]:
    return diagnostics() if cls is Diagnostics else fixed_message(cls)


def key_of(msg: Any) -> str:
    return msg.key("fuzz")


@st.composite
def mutated(draw: st.DrawFn, cls: type[Any]) -> bytes:
    """A valid encoding of ``cls`` damaged in one of the ways an attacker or a bad link would."""
    buf = bytearray(draw(valid(cls)).to_bytes())
    how = draw(st.sampled_from(("flip", "truncate", "extend", "splice_float", "header", "overwrite")))
    if how == "flip":
        for _ in range(draw(st.integers(1, 8))):
            i = draw(st.integers(0, len(buf) - 1))
            buf[i] ^= 1 << draw(st.integers(0, 7))
    elif how == "truncate":
        buf = buf[: draw(st.integers(0, len(buf) - 1))]
    elif how == "extend":
        buf += draw(st.binary(min_size=1, max_size=64))
    elif how == "splice_float":
        # NaN/inf (or any double) over any 8 aligned-or-not bytes past the header
        offset = draw(st.integers(4, max(4, len(buf) - 8)))
        buf[offset : offset + 8] = struct.pack("<d", draw(any_float))
    elif how == "header":
        buf[2] = draw(st.integers(0, 255))  # version
        buf[3] = draw(st.integers(0, 255))  # type
    else:
        offset = draw(st.integers(0, len(buf) - 1))
        chunk = draw(st.binary(min_size=1, max_size=16))
        buf[offset : offset + len(chunk)] = chunk
    return bytes(buf)


random_keys = st.one_of(
    st.none(),
    st.text(max_size=40),
    st.sampled_from(CLASSES).flatmap(lambda cls: valid(cls).map(key_of)),
    st.builds(
        lambda kind, last: f"cgvf/fuzz/{kind}/{last}",
        st.sampled_from(("omega", "target", "estimate", "cmd", "pose", "diag", "stats", "epoch", "x")),
        st.one_of(st.integers(-5, 2**40).map(str), st.text(max_size=12)),
    ),
)


def check_rejection(error: MessageError) -> None:
    assert error.reason in REASONS
    assert "\n" not in str(error)


def from_bytes_only_message_error(cls: type[Any], buf: bytes | bytearray | memoryview, key: object) -> None:
    try:
        cls.from_bytes(buf, key)
    except MessageError as error:
        check_rejection(error)


@pytest.mark.parametrize("cls", CLASSES, ids=CLASS_IDS)
@FUZZ
@given(buf=st.binary(max_size=600), key=random_keys)
def test_random_bytes_raise_only_message_error(cls: type[Any], buf: bytes, key: object) -> None:
    from_bytes_only_message_error(cls, buf, key)
    from_bytes_only_message_error(cls, bytearray(buf), key)
    from_bytes_only_message_error(cls, memoryview(buf), key)


@pytest.mark.parametrize("cls", CLASSES, ids=CLASS_IDS)
@FUZZ
@given(data=st.data(), key=random_keys)
def test_mutated_encodings_raise_only_message_error(cls: type[Any], data: st.DataObject, key: object) -> None:
    buf = data.draw(mutated(cls))
    from_bytes_only_message_error(cls, buf, key)
    for other in CLASSES:  # the same bytes offered as every other type (a key kind mix-up)
        from_bytes_only_message_error(other, buf, key)


@pytest.mark.parametrize("cls", CLASSES, ids=CLASS_IDS)
@FUZZ
@given(data=st.data())
def test_valid_header_with_random_body_raises_only_message_error(cls: type[Any], data: st.DataObject) -> None:
    """Right magic, version and type but random fields and length: past the cheap header checks."""
    size = len(data.draw(valid(cls)).to_bytes())
    body = data.draw(st.binary(min_size=0, max_size=size + 16))
    from_bytes_only_message_error(cls, m.MAGIC + bytes((m.VERSION, cls.TYPE)) + body, None)


@pytest.mark.parametrize("cls", CLASSES, ids=CLASS_IDS)
@FUZZ
@given(data=st.data(), value=st.sampled_from(SPECIALS[:3]))
def test_non_finite_in_any_float_is_rejected(cls: type[Any], data: st.DataObject, value: float) -> None:
    msg = data.draw(valid(cls))
    buf = bytearray(msg.to_bytes())
    float_offsets = _float_offsets(cls, msg)
    offset = data.draw(st.sampled_from(float_offsets))
    buf[offset : offset + 8] = struct.pack("<d", value)
    if cls is Diagnostics and offset == _min_distance_offset(msg) and value == math.inf:
        # +inf is the distance to no neighbour at all: a valid report, read back as such
        assert cls.from_bytes(bytes(buf), key_of(msg)).min_neighbour_distance == math.inf
        return
    with pytest.raises(MessageError) as caught:
        cls.from_bytes(bytes(buf), key_of(msg))
    # min_neighbour_distance = -inf is a "range" error (it must be >= 0), every other one non_finite
    assert caught.value.reason in ("non_finite", "range")


def _min_distance_offset(msg: Any) -> int:
    """Diagnostics: the offset of min_neighbour_distance, the float after the 3 n + 8 of the vectors."""
    return struct.calcsize("<2sBBIIdII") + 8 * (3 * len(msg.x) + 8)


def _float_offsets(cls: type[Any], msg: Any) -> list[int]:
    if cls is Diagnostics:
        head = struct.calcsize("<2sBBIIdII")
        n, k = len(msg.x), len(msg.neighbour_ids)
        floats = [head - 16] + [head + 8 * i for i in range(3 * n + 9)]  # t_s, then the vectors
        return floats + [head + 8 * (3 * n + 9) + 4 * k + 16]  # t_compute_s
    offsets, at = [], 4
    for _, code, count in cls._LAYOUT:
        for _ in range(max(count, 1)):
            if code == "d":
                offsets.append(at)
            at += struct.calcsize(code)
    return offsets


@pytest.mark.parametrize("cls", CLASSES, ids=CLASS_IDS)
@FUZZ
@given(data=st.data())
def test_a_key_for_another_sender_or_kind_is_rejected(cls: type[Any], data: st.DataObject) -> None:
    msg = data.draw(valid(cls))
    buf = msg.to_bytes()
    robot_id = getattr(msg, "robot_id", None)
    kind = data.draw(st.sampled_from(sorted({c.KIND for c in CLASSES} | {"alive", "x"})))
    other_id = data.draw(robot_ids)
    key = f"cgvf/fuzz/{kind}" if robot_id is None and kind == msg.KIND else f"cgvf/fuzz/{kind}/{other_id}"
    if kind == msg.KIND and (robot_id is None or other_id == robot_id):
        assert cls.from_bytes(buf, key) == msg
        return
    with pytest.raises(MessageError) as caught:
        cls.from_bytes(buf, key)
    assert caught.value.reason in ("type", "id_mismatch")


@pytest.mark.parametrize("cls", CLASSES, ids=CLASS_IDS)
@settings(FUZZ, max_examples=5)
@given(fill=st.sampled_from((b"\0", b"\xff", b"CG\x01")))
def test_a_megabyte_payload_is_rejected_by_length(cls: type[Any], fill: bytes) -> None:
    head = m.MAGIC + bytes((m.VERSION, cls.TYPE))
    buf = (head + fill * ONE_MEGABYTE)[:ONE_MEGABYTE]
    with pytest.raises(MessageError) as caught:
        cls.from_bytes(buf, None)
    assert caught.value.reason in ("length", "range")


@FUZZ
@given(buf=st.binary(max_size=400) | st.sampled_from(CLASSES).flatmap(mutated), key=random_keys)
def test_decode_raises_only_message_error(buf: bytes, key: object) -> None:
    try:
        msg = decode(buf, key)
    except MessageError as error:
        check_rejection(error)
    else:
        assert type(msg) in CLASSES


@settings(FUZZ, max_examples=120)
@given(
    inputs=st.lists(
        st.tuples(
            st.sampled_from(CLASSES),
            st.binary(max_size=300)
            | st.sampled_from(CLASSES).flatmap(mutated)
            | st.sampled_from(CLASSES).flatmap(lambda c: valid(c).map(lambda msg: msg.to_bytes())),
            random_keys,
            st.none() | finite,
        ),
        max_size=30,
    ),
    use_guard=st.booleans(),
)
def test_decode_or_count_never_raises_and_counts_every_rejection_once(
    inputs: list[tuple[type[Any], bytes, object, float | None]], use_guard: bool
) -> None:
    rejects = RejectCounter()
    guard = SequenceGuard() if use_guard else None
    returned_none = 0
    for cls, buf, key, now in inputs:
        msg = decode_or_count(cls, buf, key, rejects, guard, now)
        if msg is None:
            returned_none += 1
        else:
            assert isinstance(msg, cls)
    assert rejects.total == returned_none
    assert set(rejects.as_dict()) <= set(REASONS)


@FUZZ
@given(
    seq=u32,
    t_send=finite,
    now=st.floats(-1e6, 1e6),
)
def test_decode_or_count_rejects_the_future_before_the_guard_sees_it(
    seq: int, t_send: float, now: float
) -> None:
    rejects, guard = RejectCounter(), SequenceGuard()
    msg = m.RobotState(
        robot_id=0,
        seq=seq,
        t_send=t_send,
        omega_rad=(0.0, 0.0),
        omega_rate_rad_s=(0.0, 0.0),
        speed_bound_rad_s=1.0,
    )
    got = decode_or_count(m.RobotState, msg.to_bytes(), "cgvf/fuzz/omega/0", rejects, guard, now)
    if t_send > max(now, 0.0) + m.FUTURE_TOLERANCE_S:  # stamps up to t = 0 pass before the epoch
        assert got is None and rejects.as_dict() == {"from_future": 1}
        assert guard.last(0) is None  # the guard never moved
    else:
        assert got == msg and rejects.total == 0


# --------------------------------------------------------------------------- SequenceGuard


@st.composite
def stream_with_one_forgery(draw: st.DrawFn, lossy: bool) -> tuple[list[int], int, int]:
    """(the real sender's numbers, the forged number, the index it is inserted before)."""
    start = draw(u32)
    count = draw(st.integers(2, 400))
    gaps = st.integers(1, 3) if lossy else st.just(1)
    real, seq = [], start
    for _ in range(count):
        real.append(seq)
        seq = (seq + draw(gaps)) % 2**32
    near = st.integers(-2 * m.SEQ_WINDOW, 2 * m.SEQ_WINDOW).map(lambda d: (real[0] + d) % 2**32)
    forged = draw(st.one_of(u32, near, st.sampled_from((0, 1, 2**31, 2**32 - 1))))
    at = draw(st.integers(0, count - 1))
    return real, forged, at


def feed(guard: SequenceGuard, real: list[int], forged: int, at: int) -> list[bool]:
    """Feed the stream with ``forged`` before ``real[at]``; the real numbers' verdicts."""
    verdicts = []
    for i, seq in enumerate(real):
        if i == at:
            guard.check("victim", forged)
        guard.check("bystander", seq)
        verdicts.append(guard.check("victim", seq) is None)
    return verdicts


@FUZZ
@given(case=stream_with_one_forgery(lossy=False))
def test_one_forged_number_costs_a_consecutive_stream_at_most_the_reorder_window(
    case: tuple[list[int], int, int],
) -> None:
    real, forged, at = case
    guard = SequenceGuard()
    verdicts = feed(guard, real, forged, at)
    assert all(verdicts[:at]), "the stream before the forgery is accepted"
    lost = verdicts[at:].count(False)
    assert lost <= m.REORDER_WINDOW + 1
    first_lost_or_end = at + verdicts[at:].index(False) if lost else len(real)
    # the loss is one contiguous stretch right after the forgery; from then on, every message counts
    assert all(verdicts[first_lost_or_end + lost :])


@FUZZ
@given(case=stream_with_one_forgery(lossy=True))
def test_one_forged_number_never_locks_out_a_lossy_stream(case: tuple[list[int], int, int]) -> None:
    """With losses a resync run of consecutive numbers may never come; the stream is still taken
    again once it passes the forged number, i.e. within ``SEQ_WINDOW`` sequence numbers."""
    real, forged, at = case
    guard = SequenceGuard()
    verdicts = feed(guard, real, forged, at)
    assert all(verdicts[:at])
    rejected = [i for i, ok in enumerate(verdicts) if not ok]
    if rejected:
        last_rejected = rejected[-1]
        assert (real[last_rejected] - real[at]) % 2**32 <= m.SEQ_WINDOW + m.REORDER_WINDOW
        assert all(verdicts[last_rejected + 1 :])
    assert guard.last("bystander") == real[-1], "another sender is never touched"


@FUZZ
@given(numbers=st.lists(u32, max_size=200))
def test_any_sequence_of_numbers_is_judged_without_error(numbers: list[int]) -> None:
    guard = SequenceGuard()
    accepted = 0
    for seq in numbers:
        reason = guard.check(("robot", seq % 3), seq)
        assert reason in (None, "seq_backwards", "seq_jump")
        accepted += reason is None
    assert guard.rejected == len(numbers) - accepted
