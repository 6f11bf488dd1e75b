"""``cgvf inspect``: what the swarm sends its vehicles over MAVLink, per vehicle, from the bridge's tlogs.

For each ``vehicle_<id>.tlog`` (or any tlog given): the SET_POSITION_TARGET_LOCAL_NED stream's
count, rate and gaps, its coordinate frame and type_mask decoded into names, the latest velocity
in NED and in the swarm's ENU, the start-up sequence's commands with their COMMAND_ACK results,
and anything rejected (refused acks, warnings the autopilot sent as STATUSTEXT). A terminal
table, or ``--csv`` for scripts. ``--follow S`` re-reads the growing tlogs every S seconds while
a swarm runs (the bridge flushes them continuously), which is how it attaches to a live swarm.

The ENU column uses ``bridge.frames.enu_ned_swap``, the code base's one ENU <-> NED function.
"""

from __future__ import annotations

import argparse
import csv
import io
import re
import struct
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

_STAMP = struct.Struct(">Q")
_SETPOINT = "SET_POSITION_TARGET_LOCAL_NED"


def read_tlog(path: str | Path) -> Iterator[tuple[float, Any]]:
    """Yield (unix time [s], pymavlink message) from a tlog; a truncated tail (live file) is ignored.

    Frames are delimited from their MAVLink headers, so a corrupt frame costs only itself.
    """
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    data = Path(path).read_bytes()
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    offset = 0
    while offset + 8 + 8 <= len(data):
        (usec,) = _STAMP.unpack_from(data, offset)
        start = offset + 8
        magic = data[start]
        if magic == 0xFD:
            length = 12 + data[start + 1] + (13 if data[start + 2] & 0x01 else 0)
        elif magic == 0xFE:
            length = 8 + data[start + 1]
        else:
            return  # lost framing: nothing after this can be trusted
        frame = data[start : start + length]
        if len(frame) < length:
            return
        offset = start + length
        for msg in parser.parse_buffer(frame) or []:
            if msg.get_type() != "BAD_DATA":
                yield usec * 1e-6, msg


@dataclass
class VehicleReport:
    """Everything ``cgvf inspect`` shows for one vehicle."""

    vehicle: str
    system_id: int | None = None
    autopilot: str = "?"
    mode: str = "?"
    armed: bool | None = None
    setpoints: int = 0
    rate_hz: float = float("nan")
    max_gap_ms: float = float("nan")
    gaps: int = 0
    frames: set[str] = field(default_factory=set)
    type_masks: set[str] = field(default_factory=set)
    vel_ned_m_s: tuple[float, float, float] | None = None
    vel_enu_m_s: tuple[float, float, float] | None = None
    acks: list[tuple[str, str]] = field(default_factory=list)
    rejected: list[str] = field(default_factory=list)

    def acks_text(self) -> str:
        """Start-up acks compressed: "ARM:FAILED x2, ARM:ACCEPTED"."""
        out: list[str] = []
        previous, count = None, 0
        for pair in self.acks + [("", "")]:
            if pair == previous:
                count += 1
                continue
            if previous is not None:
                out.append(f"{previous[0]}:{previous[1]}" + (f" x{count}" if count > 1 else ""))
            previous, count = pair, 1
        return ", ".join(out)


def analyse(path: str | Path, expected_rate_hz: float | None = None) -> VehicleReport:
    """Read one tlog into a :class:`VehicleReport`.

    Parameters
    ----------
    path : path
        A tlog (``vehicle_<id>.tlog`` names the vehicle).
    expected_rate_hz : float, optional
        Setpoint rate; a gap longer than two periods counts in ``gaps``. Default: inferred from
        the median interval.
    """
    from pymavlink import mavutil
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    from bridge.frames import describe_type_mask, enu_ned_swap, frame_name
    from bridge.startup import command_name, result_name

    path = Path(path)
    match = re.search(r"vehicle_(\d+)", path.stem)
    report = VehicleReport(vehicle=match.group(1) if match else path.stem)
    stamps: list[float] = []
    for t, msg in read_tlog(path):
        kind = msg.get_type()
        if kind == _SETPOINT:
            stamps.append(t)
            report.frames.add(frame_name(msg.coordinate_frame))
            report.type_masks.add(f"0x{msg.type_mask:04X} {describe_type_mask(msg.type_mask)}")
            vel_ned = np.array([msg.vx, msg.vy, msg.vz])
            report.vel_ned_m_s = tuple(float(v) for v in vel_ned)  # type: ignore[assignment]
            report.vel_enu_m_s = tuple(float(v) for v in enu_ned_swap(vel_ned))  # type: ignore[assignment]
        elif kind == "HEARTBEAT" and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID:
            report.system_id = msg.get_srcSystem()
            report.autopilot = {
                mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA: "ardupilot",
                mavlink.MAV_AUTOPILOT_PX4: "px4",
            }.get(msg.autopilot, str(msg.autopilot))
            report.mode = mavutil.mode_string_v10(msg)
            report.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        elif kind == "COMMAND_ACK":
            pair = (command_name(msg.command), result_name(msg.result))
            report.acks.append(pair)
            if msg.result != mavlink.MAV_RESULT_ACCEPTED:
                report.rejected.append(f"{pair[0]}:{pair[1]}")
        elif kind == "STATUSTEXT" and msg.severity <= mavlink.MAV_SEVERITY_WARNING:
            report.rejected.append(str(msg.text))
    report.setpoints = len(stamps)
    if len(stamps) >= 2:
        intervals = np.diff(np.array(stamps))
        report.rate_hz = (
            (len(stamps) - 1) / float(stamps[-1] - stamps[0]) if stamps[-1] > stamps[0] else float("inf")
        )
        report.max_gap_ms = float(intervals.max() * 1000)
        period = 1.0 / expected_rate_hz if expected_rate_hz else float(np.median(intervals))
        report.gaps = int(np.sum(intervals > 2 * period))
    return report


COLUMNS = (
    "vehicle", "sysid", "autopilot", "mode", "armed", "setpoints", "rate_hz", "max_gap_ms", "gaps",
    "frame", "type_mask", "vel_ned_m_s", "vel_enu_m_s", "acks", "rejected",
)  # fmt: skip


def _vec(v: tuple[float, float, float] | None) -> str:
    return "-" if v is None else "(" + ", ".join(f"{c + 0.0:+.2f}" for c in v) + ")"  # no "-0.00"


def rows(reports: Sequence[VehicleReport]) -> list[list[str]]:
    """One row of strings per vehicle, in :data:`COLUMNS` order."""
    out = []
    for r in reports:
        rejected = "; ".join(sorted(set(r.rejected))) if r.rejected else "-"
        out.append([
            r.vehicle, str(r.system_id or "-"), r.autopilot, r.mode,
            "-" if r.armed is None else str(r.armed).lower(),
            str(r.setpoints), f"{r.rate_hz:.1f}", f"{r.max_gap_ms:.0f}", str(r.gaps),
            "|".join(sorted(r.frames)) or "-", "|".join(sorted(r.type_masks)) or "-",
            _vec(r.vel_ned_m_s), _vec(r.vel_enu_m_s), r.acks_text() or "-", rejected,
        ])  # fmt: skip
    return out


def render_table(reports: Sequence[VehicleReport]) -> str:
    """A plain-text table (one line per vehicle)."""
    table = [list(COLUMNS)] + rows(reports)
    widths = [max(len(row[i]) for row in table) for i in range(len(COLUMNS))]
    return "\n".join(
        "  ".join(cell.ljust(w) for cell, w in zip(row, widths, strict=True)).rstrip() for row in table
    )


def render_csv(reports: Sequence[VehicleReport]) -> str:
    """CSV with a header row."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(COLUMNS)
    writer.writerows(rows(reports))
    return buf.getvalue()


def find_tlogs(paths: Sequence[str | Path]) -> list[Path]:
    """Tlog files named directly, or found in directories (``DIR/*.tlog``, ``DIR/tlogs/*.tlog``)."""
    found: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found += sorted(p.glob("*.tlog")) + sorted(p.glob("tlogs/*.tlog"))
        elif p.is_file():
            found.append(p)
        else:
            raise ValueError(f"inspect: {str(p)!r} is neither a tlog nor a directory")
    if not found:
        raise ValueError(f"inspect: no .tlog files in {', '.join(map(str, paths))}")

    def key(path: Path) -> tuple[int, str]:
        m = re.search(r"vehicle_(\d+)", path.stem)
        return (int(m.group(1)) if m else 1 << 30, path.name)

    return sorted(found, key=key)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags of ``cgvf inspect``."""
    parser.add_argument("paths", nargs="+", help="tlog files, a tlog directory or a run directory")
    parser.add_argument("--csv", action="store_true", help="CSV on stdout instead of a table")
    parser.add_argument("--rate-hz", type=float, help="expected setpoint rate (gaps > 2 periods are counted)")
    parser.add_argument("--follow", type=float, metavar="S", help="re-read every S seconds (live swarm)")


def run_from_args(args: argparse.Namespace, out: Any = None) -> int:
    """Handler of ``cgvf inspect``; returns the exit status."""
    out = out or sys.stdout
    while True:
        reports = [analyse(p, args.rate_hz) for p in find_tlogs(args.paths)]
        out.write(render_csv(reports) if args.csv else render_table(reports) + "\n")
        out.flush()
        if not args.follow:
            return 0
        time.sleep(args.follow)  # a display refresh, not a synchronisation
        out.write("\n")


def register(subparsers: Any) -> None:
    """Add ``cgvf inspect`` to the ``cgvf`` CLI."""
    parser = subparsers.add_parser(
        "inspect", help="MAVLink setpoints, acks and rejections per vehicle (from the bridge's tlogs)"
    )
    add_arguments(parser)
    parser.set_defaults(func=run_from_args)


def main(argv: Sequence[str] | None = None) -> int:
    """Standalone entry (same as ``cgvf inspect``)."""
    parser = argparse.ArgumentParser(prog="cgvf inspect")
    add_arguments(parser)
    try:
        return run_from_args(parser.parse_args(argv))
    except ValueError as exc:
        sys.stderr.write(f"cgvf inspect: error: {exc}\n")
        return 2
