"""The simhost sends the frames a vehicle has due together in one datagram (bounded in size)."""

from __future__ import annotations

from simhost.host import MAX_DATAGRAM_BYTES, batch_frames


def test_frames_are_joined_in_order_up_to_the_datagram_size() -> None:
    frames = [bytes([k]) * (40 + 7 * k) for k in range(60)]
    datagrams = batch_frames(frames)
    assert b"".join(datagrams) == b"".join(frames)
    assert len(datagrams) > 1 and all(len(d) <= MAX_DATAGRAM_BYTES for d in datagrams)
    # whole frames only: every datagram starts where a frame starts
    starts, at = set(), 0
    for frame in frames:
        starts.add(at)
        at += len(frame)
    at = 0
    for d in datagrams:
        assert at in starts
        at += len(d)


def test_one_frame_or_an_oversized_frame_goes_alone() -> None:
    assert batch_frames([b"a" * 10]) == [b"a" * 10]
    big = b"b" * (MAX_DATAGRAM_BYTES + 1)
    assert batch_frames([b"x", big, b"y"]) == [b"x", big, b"y"]
    assert batch_frames([]) == []
