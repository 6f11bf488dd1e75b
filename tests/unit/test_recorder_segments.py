"""The recorder's segment log (recorder.segments): torn records, restarts, bounded memory, replay."""

from __future__ import annotations

import gc
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from recorder.recorder import Recording, recorder_metrics, resample
from recorder.segments import LIFE, Record, SegmentReader, SegmentWriter, encode, log_path, mark_closed
from swarm.messages import Diagnostics, TargetState, keys
from swarm.rundir import is_partial

SWARM = "test"


def _diag(robot_id: int, seq: int, t: float) -> bytes:
    return Diagnostics(
        robot_id=robot_id, seq=seq, t_s=t, x=(t, 2 * t, 0.0), omega=(1.5 * t + robot_id, 0.2),
        omega_hat=(t, 0.0), omega_rate=(1.0, -1.0), phi=(0.0, 0.0, 0.0), eta=(0.0, 0.0),
        u=(1.0, 0.0, 0.0), min_neighbour_distance=0.5, neighbour_ids=(),
    ).to_bytes()  # fmt: skip


def _feed(rec: Recording, times: np.ndarray, seq0: int = 0, robots: tuple[int, ...] = (0, 1)) -> None:
    for k, t in enumerate(times):
        for i in robots:
            rec.on_diagnostics(_diag(i, seq0 + k, float(t)), keys.diag(SWARM, i))
        rec.on_target(TargetState(seq0 + k, float(t), (t, -t), (1.0, -1.0)).to_bytes(), keys.target(SWARM))


def _payloads(path: Path) -> list[Record]:
    return [r for r in SegmentReader(path) if r.stream != LIFE]


def test_records_round_trip_with_their_stream_life_time_and_key(tmp_path: Path) -> None:
    log = SegmentWriter(tmp_path)
    log.append("diag", "cgvf/x/diag/3", b"\x00\x01payload", 1.25)
    log.append("target", "cgvf/x/target", b"", -0.5)
    log.close()
    assert _payloads(log.path) == [
        Record("diag", 0, 1.25, "cgvf/x/diag/3", b"\x00\x01payload"),
        Record("target", 0, -0.5, "cgvf/x/target", b""),
    ]


@pytest.mark.parametrize("damage", ["cut_in_body", "cut_in_header", "bad_checksum", "garbage_after"])
def test_a_torn_last_record_is_ignored_and_a_restarted_writer_appends_readably(
    tmp_path: Path, damage: str
) -> None:
    log = SegmentWriter(tmp_path)
    for k in range(50):
        log.append("diag", "k", bytes([k]) * 40, float(k))
    log.close()
    path = log.path
    data = path.read_bytes()
    last = len(encode(Record("diag", 0, 49.0, "k", bytes([49]) * 40)))
    if damage == "cut_in_body":
        path.write_bytes(data[: -last // 2])
    elif damage == "cut_in_header":
        path.write_bytes(data[: -last + 5])
    elif damage == "bad_checksum":
        path.write_bytes(data[:-1] + bytes([data[-1] ^ 0xFF]))
    else:
        path.write_bytes(data + b"CGVR\xff\x00")
    reader = SegmentReader(path)
    intact = [r for r in reader if r.stream != LIFE]
    expected = 50 if damage == "garbage_after" else 49
    assert [r.t_receive_s for r in intact] == [float(k) for k in range(expected)]
    assert reader.torn_bytes > 0

    again = SegmentWriter(tmp_path)  # a restarted recorder
    assert again.life == 1 and again.truncated_bytes == reader.torn_bytes
    again.append("diag", "k", b"second life", 100.0)
    again.close()
    records = _payloads(path)
    assert len(records) == expected + 1
    assert records[-1] == Record("diag", 1, 100.0, "k", b"second life")
    after = SegmentReader(path)
    list(after)
    assert after.torn_bytes == 0


def test_replayed_log_resamples_exactly_like_the_in_memory_recording(tmp_path: Path) -> None:
    times = np.arange(0.0, 2.0, 0.02)
    direct, logged = Recording([0, 1]), Recording([0, 1], log=SegmentWriter(tmp_path))
    _feed(direct, times)
    _feed(logged, times)
    assert logged._log is not None
    logged._log.close()
    replayed = Recording.from_log(log_path(tmp_path), [0, 1])
    a, b = resample(direct, 0.05), resample(replayed, 0.05)
    assert sorted(a) == sorted(b)
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    samples = recorder_metrics(direct)["recorder"]["samples"]
    assert recorder_metrics(replayed)["recorder"]["samples"] == samples


def test_two_recorder_lives_cover_both_and_the_gap_between_them_is_flagged(tmp_path: Path) -> None:
    first = Recording([0, 1], log=SegmentWriter(tmp_path))
    _feed(first, np.arange(0.0, 2.0, 0.02))
    assert first._log is not None
    first._log.flush()
    first._log._file.close()  # killed: what was flushed stays, nothing more is written
    assert is_partial(tmp_path)
    second = Recording([0, 1], log=SegmentWriter(tmp_path))
    # sequence numbers went on while nobody recorded: not counted as lost by the second life
    _feed(second, np.arange(4.0, 6.0, 0.02), seq0=200)
    assert second._log is not None
    second._log.close()
    replayed = Recording.from_log(log_path(tmp_path), [0, 1])
    assert replayed.unrecorded_spans() == [(pytest.approx(1.98), pytest.approx(4.0))]
    arrays = resample(replayed, 0.05)
    t = arrays["t"]
    assert t[0] == pytest.approx(0.0) and t[-1] == pytest.approx(5.95)
    gap = (t > 1.98) & (t < 4.0)
    assert gap.any()
    np.testing.assert_array_equal(arrays["recorded"], (~gap).astype(np.uint8))
    assert not arrays["heard"][gap].any() and arrays["heard"][~gap].all()
    summary = recorder_metrics(replayed)["recorder"]
    assert summary["lives"] == 2 and summary["gaps_total"] == 0
    assert summary["unrecorded_spans_s"] == [[pytest.approx(1.98), pytest.approx(4.0)]]
    assert summary["samples"]["diagnostics"] == 2 * 2 * 100
    mark_closed(tmp_path)
    assert not is_partial(tmp_path)


def test_memory_does_not_grow_with_the_number_of_samples(tmp_path: Path) -> None:
    rec = Recording([0, 1], log=SegmentWriter(tmp_path))

    def traced_after(count: int, seq0: int) -> int:
        _feed(rec, np.arange(count) * 0.02 + seq0 * 0.02, seq0=seq0)
        gc.collect()
        return tracemalloc.get_traced_memory()[0]

    tracemalloc.start()
    try:
        baseline = traced_after(500, 0)
        grown = traced_after(20_000, 500)  # 60,000 more payloads, ~10 MB of them
    finally:
        tracemalloc.stop()
    assert grown - baseline < 256 * 1024, f"in-memory state grew by {grown - baseline} bytes"
    assert rec._log is not None
    rec._log.close()
    assert rec.sample_count() == 0  # nothing was kept: it is all in the log
    assert len(_payloads(log_path(tmp_path))) == 3 * 20_500


def test_report_rebuilds_a_partial_directory_from_its_log_and_says_so(tmp_path: Path) -> None:
    from lab.report import format_objectives, make_report
    from swarm.rundir import write_scenario
    from swarm.scenario import load_scenario

    source = tmp_path / "in.toml"
    source.write_text(
        'name = "partial"\n[robots]\ncount = 2\n[run]\nduration_s = 10.0\nmetrics_window_s = 1.0\n'
    )
    out = tmp_path / "run"
    write_scenario(out, load_scenario(source))
    rec = Recording([0, 1], log=SegmentWriter(out))
    _feed(rec, np.arange(0.0, 3.0, 0.02))
    assert rec._log is not None
    rec._log.flush()
    with log_path(out).open("ab") as handle:  # killed mid-write: half a record at the end
        handle.write(encode(Record("diag", 0, 3.0, keys.diag(SWARM, 0), _diag(0, 150, 3.0)))[:30])
    rec._log._file.close()
    metrics = make_report(out, figures=False)
    assert metrics["partial"] is True and metrics["recorded_until_s"] == pytest.approx(2.95)
    assert metrics["recorder"]["torn_bytes"] == 30
    first = format_objectives(metrics).splitlines()[0]
    assert first.startswith(
        "PARTIAL RUN: recorded up to swarm time 2.95 s of 10 s (the recorder did not finish"
    )
    assert is_partial(out)  # still partial: a restarted recorder may append and finish it


def test_a_second_writer_on_a_live_log_is_refused_and_the_first_ones_death_frees_it(tmp_path: Path) -> None:
    from recorder.segments import SegmentLogBusy, writer_alive

    first = SegmentWriter(tmp_path)
    assert writer_alive(tmp_path)
    with pytest.raises(SegmentLogBusy, match="another recorder is writing"):
        SegmentWriter(tmp_path)
    first.close()
    assert not writer_alive(tmp_path)
    second = SegmentWriter(tmp_path)
    assert second.life == 1
    second.close()
