"""`cgvf inspect` on synthetic tlogs written by the bridge's TlogWriter (rates, gaps, names, acks)."""

from __future__ import annotations

import argparse
import csv
import io
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from bridge.inspect import (
    CLEAR_HOME,
    InspectError,
    analyse,
    find_tlogs,
    follow,
    main,
    read_tlog,
    render_table,
)
from bridge.tlog import TlogWriter


def write_tlog(path: Path, gap_at: int | None = 50, count: int = 100) -> None:
    bridge = mavlink.MAVLink(None, srcSystem=255, srcComponent=191)
    vehicle = mavlink.MAVLink(None, srcSystem=4, srcComponent=1)
    t = 1.8e9
    with TlogWriter(path, flush_every=1) as tlog:
        tlog.write(mavlink.MAVLink_heartbeat_message(2, 12, 129, 6 << 16, 4, 3).pack(vehicle), t)
        for command, result in (
            (400, mavlink.MAV_RESULT_TEMPORARILY_REJECTED),
            (400, mavlink.MAV_RESULT_TEMPORARILY_REJECTED),
            (400, mavlink.MAV_RESULT_ACCEPTED),
        ):
            tlog.write(mavlink.MAVLink_command_ack_message(command, result).pack(vehicle), t)
        tlog.write(mavlink.MAVLink_statustext_message(4, b"Setpoint rejected: frame 8").pack(vehicle), t)
        for k in range(count):
            t += 0.5 if k == gap_at else 0.05
            msg = mavlink.MAVLink_set_position_target_local_ned_message(
                0, 4, 1, mavlink.MAV_FRAME_LOCAL_NED, 0x0DC7, 0, 0, 0, 1.0, 2.0, -0.5, 0, 0, 0, 0, 0
            )
            tlog.write(msg.pack(bridge), t)


def test_report_from_tlog(tmp_path: Path) -> None:
    path = tmp_path / "vehicle_3.tlog"
    write_tlog(path)
    r = analyse(path, expected_rate_hz=20.0)
    assert r.vehicle == "3" and r.system_id == 4 and r.autopilot == "px4" and r.mode == "OFFBOARD" and r.armed
    assert r.setpoints == 100
    assert r.rate_hz == pytest.approx(99 / (98 * 0.05 + 0.5), rel=1e-4)
    assert r.max_gap_ms == pytest.approx(500, abs=1) and r.gaps == 1
    assert r.frames == {"MAV_FRAME_LOCAL_NED"}
    assert r.type_masks == {"0x0DC7 velocity-only (X|Y|Z|AX|AY|AZ|YAW|YAW_RATE ignored)"}
    assert r.vel_ned_m_s == (1.0, 2.0, -0.5) and r.vel_enu_m_s == (2.0, 1.0, 0.5)
    assert r.acks_text() == "COMPONENT_ARM_DISARM:TEMPORARILY_REJECTED x2, COMPONENT_ARM_DISARM:ACCEPTED"
    assert "Setpoint rejected: frame 8" in r.rejected
    assert r.rejected.count("COMPONENT_ARM_DISARM:TEMPORARILY_REJECTED") == 2


def test_no_gaps_when_steady(tmp_path: Path) -> None:
    path = tmp_path / "vehicle_0.tlog"
    write_tlog(path, gap_at=None)
    r = analyse(path)
    assert r.gaps == 0 and r.rate_hz == pytest.approx(20.0, rel=1e-4)  # microsecond stamps


def test_tlog_is_what_pymavlink_reads(tmp_path: Path) -> None:
    path = tmp_path / "vehicle_1.tlog"
    write_tlog(path, count=10)
    ours = [(round(t, 3), m.get_type()) for t, m in read_tlog(path)]
    log = mavutil.mavlink_connection(str(path))
    theirs = []
    try:
        while (m := log.recv_match()) is not None:
            theirs.append((round(m._timestamp, 3), m.get_type()))
    finally:
        log.close()
    assert ours == theirs and len(ours) == 15


def test_truncated_live_tlog_is_read_up_to_the_tail(tmp_path: Path) -> None:
    path = tmp_path / "vehicle_2.tlog"
    write_tlog(path, count=10)
    data = path.read_bytes()
    path.write_bytes(data[:-7])
    assert analyse(path).setpoints == 9


def test_csv_and_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    write_tlog(tmp_path / "vehicle_5.tlog")
    write_tlog(tmp_path / "vehicle_10.tlog")
    assert [p.name for p in find_tlogs([tmp_path])] == ["vehicle_5.tlog", "vehicle_10.tlog"]
    assert main([str(tmp_path), "--csv"]) == 0
    rows = list(csv.DictReader(io.StringIO(capsys.readouterr().out)))
    assert [r["vehicle"] for r in rows] == ["5", "10"] and rows[0]["setpoints"] == "100"
    assert main([str(tmp_path / "missing")]) == 2
    assert "neither a tlog nor a directory" in capsys.readouterr().err


def test_table_fits_the_terminal_and_wide_shows_all(tmp_path: Path) -> None:
    write_tlog(tmp_path / "vehicle_0.tlog")
    reports = [analyse(p) for p in find_tlogs([tmp_path])]
    wide = render_table(reports)
    assert max(map(len, wide.splitlines())) > 200  # the whole story, as before
    assert "velocity-only (X|Y|Z|AX|AY|AZ|YAW|YAW_RATE ignored)" in wide
    for width in (80, 100, 132):
        narrow = render_table(reports, width)
        lines = narrow.splitlines()
        assert max(map(len, lines)) <= width, narrow
        header = lines[0].split()
        assert header[0] == "vehicle" and "rate_hz" in header and "gaps" in header and "rejected" in header
        assert "--wide shows all" in lines[-1]
    assert "0x0DC7" in render_table(reports, 132)  # abbreviated to the hex value, not dropped


def test_csv_has_numeric_velocity_columns(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    write_tlog(tmp_path / "vehicle_3.tlog")
    assert main([str(tmp_path), "--csv"]) == 0
    text = capsys.readouterr().out
    assert '"(' not in text
    (row,) = csv.DictReader(io.StringIO(text))
    assert [float(row[k]) for k in ("vx", "vy", "vz")] == [1.0, 2.0, -0.5]  # NED, the message's fields
    assert [float(row[k]) for k in ("vx_enu", "vy_enu", "vz_enu")] == [2.0, 1.0, 0.5]
    assert float(row["rate_hz"]) > 0 and int(row["sysid"]) == 4 and row["type_mask"] == "0x0DC7"


def _follow_args(paths: list[Path], **kw: object) -> argparse.Namespace:
    base = {"paths": [str(p) for p in paths], "csv": False, "wide": False, "rate_hz": None, "follow": 0.5}
    return argparse.Namespace(**{**base, "idle_s": 10.0, **kw})


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_follow_redraws_on_a_tty_and_stops_when_metrics_appear(tmp_path: Path) -> None:
    tlog = tmp_path / "tlogs" / "vehicle_0.tlog"
    tlog.parent.mkdir()
    write_tlog(tlog, count=10)
    sleeps: list[float] = []

    def sleep(s: float) -> None:  # the run goes on for three refreshes, then the recorder finishes
        sleeps.append(s)
        write_tlog(tlog, count=10 + 10 * len(sleeps))
        if len(sleeps) == 3:
            (tmp_path / "metrics.json").write_text("{}")

    out = _Tty()
    assert follow(_follow_args([tmp_path]), out, sleep=sleep) == 0
    text = out.getvalue()
    assert len(sleeps) == 3 and text.count(CLEAR_HOME) == 4 and text.startswith(CLEAR_HOME)
    assert "stopped following: the run ended" in text


def test_follow_appends_when_not_a_tty_and_stops_when_tlogs_stop_growing(tmp_path: Path) -> None:
    write_tlog(tmp_path / "vehicle_0.tlog", count=10)
    now = [0.0]

    def sleep(s: float) -> None:
        now[0] += s

    out = io.StringIO()
    args = _follow_args([tmp_path], follow=1.0, idle_s=3.0)
    assert follow(args, out, clock=lambda: now[0], sleep=sleep) == 0
    text = out.getvalue()
    assert CLEAR_HOME not in text and text.count("vehicle ") == 4  # t = 0, 1, 2, 3 s
    assert "have not grown for 3 s" in text


def test_user_errors_are_one_line_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from lab.cli import main as cgvf

    assert cgvf(["inspect", str(tmp_path / "nothere")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "neither a tlog nor a directory" in err and "Traceback" not in err
    (tmp_path / "scenario.toml").write_text("")
    assert cgvf(["inspect", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no .tlog files" in err
    assert cgvf(["inspect", str(tmp_path), "--follow", "0"]) == 2
    assert "--follow" in capsys.readouterr().err


def test_follow_waits_for_the_first_tlog_of_a_starting_run(tmp_path: Path) -> None:
    (tmp_path / "tlogs").mkdir()
    now = [0.0]

    def sleep(s: float) -> None:
        now[0] += s
        if now[0] == 2.0:  # the bridge starts writing
            write_tlog(tmp_path / "tlogs" / "vehicle_0.tlog", count=10)
        if now[0] == 4.0:
            (tmp_path / "metrics.json").write_text("{}")

    out = io.StringIO()
    args = _follow_args([tmp_path], follow=1.0, idle_s=5.0)
    assert follow(args, out, clock=lambda: now[0], sleep=sleep) == 0
    text = out.getvalue()
    assert text.startswith("waiting for tlogs") and "stopped following: the run ended" in text
    (tmp_path / "empty").mkdir()
    never = [0.0]

    def tick(s: float) -> None:
        never[0] += s

    with pytest.raises(InspectError, match="no .tlog files"):  # never any tlog: gives up after --idle-s
        follow(
            _follow_args([tmp_path / "empty"], follow=1.0, idle_s=3.0),
            out,
            clock=lambda: never[0],
            sleep=tick,
        )
    assert never[0] == 3.0
    with pytest.raises(InspectError, match="neither a tlog nor a directory"):  # a typo fails at once
        follow(_follow_args([tmp_path / "nothere"], follow=1.0), out, sleep=tick)
