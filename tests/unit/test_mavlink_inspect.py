"""`cgvf inspect` on synthetic tlogs written by the bridge's TlogWriter (rates, gaps, names, acks)."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from bridge.inspect import analyse, find_tlogs, main, read_tlog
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
