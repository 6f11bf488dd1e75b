"""``cgvf inspect``: what the swarm sends its vehicles over MAVLink, per vehicle, from the bridge's tlogs.

For each ``vehicle_<id>.tlog`` (or any tlog given): the SET_POSITION_TARGET_LOCAL_NED stream's
count, rate and gaps, its coordinate frame and type_mask decoded into names, the latest velocity
in NED and in the swarm's ENU, the start-up sequence's commands with their COMMAND_ACK results,
and anything rejected (refused acks, warnings the autopilot sent as STATUSTEXT). A terminal
table that fits the terminal (``--wide`` for every column in full), or ``--csv`` for scripts, one
number per field. ``--follow S`` re-reads the growing tlogs every S seconds while a swarm runs (the
bridge flushes them continuously), redrawing in place on a terminal, and stops when the run ends:
the run directory's metrics.json appears or the tlogs stop growing.

The ENU column uses ``bridge.frames.enu_ned_swap``, the code base's one ENU <-> NED function.
"""

from __future__ import annotations

import argparse
import csv
import io
import re
import shutil
import struct
import sys
import time
from collections.abc import Callable, Iterator, Sequence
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
"""The table's columns (all of them with ``--wide``)."""

DROP_ORDER = ("acks", "vel_ned_m_s", "sysid", "frame", "autopilot", "max_gap_ms", "armed", "type_mask")
"""Columns a narrow terminal loses first; ``rejected`` is shortened last, because it says what went wrong."""

LAST_COLUMN_MIN = 30
"""Characters of ``rejected`` kept before another column is dropped to make room."""

CSV_COLUMNS = (
    "vehicle", "sysid", "autopilot", "mode", "armed", "setpoints", "rate_hz", "max_gap_ms", "gaps",
    "frame", "type_mask", "vx", "vy", "vz", "vx_enu", "vy_enu", "vz_enu", "acks", "rejected",
)  # fmt: skip
"""CSV header: one number per field. ``vx, vy, vz`` are the setpoint's own fields (NED, m/s, as in
SET_POSITION_TARGET_LOCAL_NED); ``vx_enu, vy_enu, vz_enu`` the same velocity in the swarm's ENU [m/s].
A value that does not exist yet (no setpoint, no heartbeat) is an empty field."""


class InspectError(ValueError):
    """A user error (no such path, no tlogs): reported in one line, exit status 2."""


def _vec(v: tuple[float, float, float] | None) -> str:
    return "-" if v is None else "(" + ", ".join(f"{c + 0.0:+.2f}" for c in v) + ")"  # no "-0.00"


def _frame_short(name: str) -> str:
    return name.removeprefix("MAV_FRAME_")


def rows(reports: Sequence[VehicleReport], *, wide: bool = True) -> list[list[str]]:
    """One row of strings per vehicle, in :data:`COLUMNS` order; ``wide=False`` abbreviates names.

    Abbreviated: the frame without ``MAV_FRAME_``, the type_mask as its hex value only.
    """
    out = []
    for r in reports:
        rejected = "; ".join(sorted(set(r.rejected))) if r.rejected else "-"
        frames = sorted(r.frames) if wide else sorted(_frame_short(f) for f in r.frames)
        masks = sorted(r.type_masks) if wide else sorted({m.split(" ")[0] for m in r.type_masks})
        out.append([
            r.vehicle, str(r.system_id or "-"), r.autopilot, r.mode,
            "-" if r.armed is None else str(r.armed).lower(),
            str(r.setpoints), f"{r.rate_hz:.1f}", f"{r.max_gap_ms:.0f}", str(r.gaps),
            "|".join(frames) or "-", "|".join(masks) or "-",
            _vec(r.vel_ned_m_s), _vec(r.vel_enu_m_s), r.acks_text() or "-", rejected,
        ])  # fmt: skip
    return out


def _shorten(cell: str, width: int) -> str:
    return cell if len(cell) <= width else cell[: max(width - 1, 0)] + "\N{HORIZONTAL ELLIPSIS}"


def _layout(table: list[list[str]]) -> str:
    widths = [max(len(row[i]) for row in table) for i in range(len(table[0]))]
    return "\n".join(
        "  ".join(cell.ljust(w) for cell, w in zip(row, widths, strict=True)).rstrip() for row in table
    )


def render_table(reports: Sequence[VehicleReport], width: int | None = None) -> str:
    """A plain-text table, one line per vehicle, no line longer than ``width`` characters.

    ``width=None`` shows every column in full (``--wide``). Otherwise names are abbreviated,
    the columns of :data:`DROP_ORDER` are left out one by one until the table fits with the
    last column cut to :data:`LAST_COLUMN_MIN`, then the last column is shortened (an ellipsis)
    to the room left; a last line names the hidden columns.
    """
    if width is None:
        return _layout([list(COLUMNS)] + rows(reports))
    names = list(COLUMNS)
    body = rows(reports, wide=False)
    hidden: list[str] = []

    def table() -> list[list[str]]:
        keep = [i for i, name in enumerate(names) if name not in hidden]
        return [[row[i] for i in keep] for row in [names] + body]

    def fits() -> bool:  # judged with the last column cut to LAST_COLUMN_MIN, as it will be if need be
        shown = [row[:-1] + [_shorten(row[-1], LAST_COLUMN_MIN)] for row in table()]
        return max(map(len, _layout(shown).splitlines())) <= width

    for name in DROP_ORDER:
        if fits():
            break
        hidden.append(name)
    shown = table()
    lead = max(len(line) for line in _layout([row[:-1] for row in shown]).splitlines())
    room = width - lead - 2  # what the last column may take after its separator
    if room >= 4:
        for row in shown[1:]:
            row[-1] = _shorten(row[-1], room)
    lines = [_shorten(line, width) for line in _layout(shown).splitlines()]
    if hidden:
        lines.append(_shorten(f"(--wide shows all; hidden: {', '.join(hidden)})", width))
    return "\n".join(lines)


def _number(value: float) -> str:
    return "" if value != value else repr(float(value))  # NaN -> empty


def csv_rows(reports: Sequence[VehicleReport]) -> list[list[str]]:
    """One row per vehicle, in :data:`CSV_COLUMNS` order, every number in a field of its own."""
    out = []
    for r in reports:
        ned = r.vel_ned_m_s or (float("nan"),) * 3
        enu = r.vel_enu_m_s or (float("nan"),) * 3
        out.append([
            r.vehicle, "" if r.system_id is None else str(r.system_id), r.autopilot, r.mode,
            "" if r.armed is None else str(r.armed).lower(),
            str(r.setpoints), _number(r.rate_hz), _number(r.max_gap_ms), str(r.gaps),
            "|".join(sorted(r.frames)), "|".join(sorted(m.split(" ")[0] for m in r.type_masks)),
            *(_number(v + 0.0) for v in ned), *(_number(v + 0.0) for v in enu),
            r.acks_text(), "; ".join(sorted(set(r.rejected))),
        ])  # fmt: skip
    return out


def render_csv(reports: Sequence[VehicleReport]) -> str:
    """CSV with a header row (:data:`CSV_COLUMNS`)."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    writer.writerows(csv_rows(reports))
    return buf.getvalue()


def find_tlogs(paths: Sequence[str | Path]) -> list[Path]:
    """Tlog files named directly, or found in directories (``DIR/*.tlog``, ``DIR/tlogs/*.tlog``).

    Raises
    ------
    InspectError
        If a path does not exist, or no tlog is found.
    """
    found: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found += sorted(p.glob("*.tlog")) + sorted(p.glob("tlogs/*.tlog"))
        elif p.is_file():
            found.append(p)
        else:
            raise InspectError(f"{str(p)!r} is neither a tlog nor a directory")
    if not found:
        raise InspectError(f"no .tlog files in {', '.join(map(str, paths))} (nor in its tlogs/)")

    def key(path: Path) -> tuple[int, str]:
        m = re.search(r"vehicle_(\d+)", path.stem)
        return (int(m.group(1)) if m else 1 << 30, path.name)

    return sorted(found, key=key)


def run_ended(paths: Sequence[str | Path]) -> bool:
    """True once a run directory among ``paths`` (or above a tlog / tlogs directory) has metrics.json.

    The recorder writes metrics.json when the run is over, so its appearance ends ``--follow``.
    """
    for p in map(Path, paths):
        base = p if p.is_dir() else p.parent
        if any((d / "metrics.json").is_file() for d in (base, base.parent)):
            return True
    return False


def _sizes(tlogs: Sequence[Path]) -> tuple[tuple[str, int], ...]:
    return tuple((str(p), p.stat().st_size if p.exists() else -1) for p in tlogs)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags of ``cgvf inspect``."""
    parser.add_argument("paths", nargs="+", help="tlog files, a tlog directory or a run directory")
    parser.add_argument("--csv", action="store_true", help="CSV on stdout (numeric columns)")
    parser.add_argument("--wide", action="store_true", help="every column in full, however wide the terminal")
    parser.add_argument("--rate-hz", type=float, metavar="HZ",
                        help="expected setpoint rate [Hz] (gaps longer than 2 periods are counted)")
    parser.add_argument(
        "--follow", type=float, metavar="S",
        help="re-read every S seconds (live swarm): redraws in place on a terminal, and stops when the "
        "run ends (metrics.json appears) or the tlogs stop growing for --idle-s",
    )  # fmt: skip
    parser.add_argument(
        "--idle-s", type=float, default=10.0,
        help="with --follow: stop after the tlogs have not grown for this long [s] (default 10)",
    )  # fmt: skip
    from swarm.cli_common import add_common_arguments

    add_common_arguments(parser)


CLEAR_HOME = "\x1b[H\x1b[2J"
"""ANSI: cursor home, clear screen (a redraw in place on a terminal)."""


def _render(args: argparse.Namespace, reports: Sequence[VehicleReport]) -> str:
    if args.csv:
        return render_csv(reports)
    width = None if getattr(args, "wide", False) else shutil.get_terminal_size((120, 24)).columns
    return render_table(reports, width) + "\n"


def follow(
    args: argparse.Namespace,
    out: Any,
    *,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
) -> int:
    """``--follow``: redraw every ``args.follow`` s until the run ends; returns the exit status."""
    tty = bool(getattr(out, "isatty", lambda: False)())
    idle_s = getattr(args, "idle_s", 10.0)
    last_sizes: tuple[tuple[str, int], ...] = ()
    grew_at = clock()
    first = True
    while True:
        try:
            tlogs = find_tlogs(args.paths)
        except InspectError:
            # a run that is starting has its directory before the bridge's first tlog: wait for it,
            # as long as --idle-s allows; a path that does not exist at all fails at once
            if clock() - grew_at >= idle_s or not all(Path(p).exists() for p in args.paths):
                raise
            if first:
                out.write(f"waiting for tlogs in {', '.join(map(str, args.paths))}\n")
                out.flush()
                first = False
            sleep(args.follow)
            continue
        sizes = _sizes(tlogs)
        if sizes != last_sizes:
            last_sizes, grew_at = sizes, clock()
        ended = run_ended(args.paths)
        idle = clock() - grew_at >= idle_s
        text = _render(args, [analyse(p, args.rate_hz) for p in tlogs])
        if tty:
            out.write(CLEAR_HOME + text)
        else:
            out.write(("" if first else "\n") + text)
        first = False
        if ended or idle:
            reason = "the run ended (metrics.json)" if ended else f"the tlogs have not grown for {idle_s:g} s"
            if not args.csv:
                out.write(f"stopped following: {reason}\n")
            out.flush()
            return 0
        out.flush()
        sleep(args.follow)  # a display refresh, not a synchronisation


def run_from_args(args: argparse.Namespace, out: Any = None) -> int:
    """Handler of ``cgvf inspect``; returns the exit status (2 and one line on stderr for a user error)."""
    from swarm.cli_common import setup_logging

    setup_logging(args, "cgvf-inspect")
    out = out or sys.stdout
    try:
        if args.follow is not None and not (args.follow > 0):
            raise InspectError(f"--follow must be > 0 s, got {args.follow:g}")
        if args.follow:
            return follow(args, out)
        reports = [analyse(p, args.rate_hz) for p in find_tlogs(args.paths)]
        out.write(_render(args, reports))
        out.flush()
        return 0
    except InspectError as exc:
        sys.stderr.write(f"cgvf inspect: error: {exc}\n")
        return 2


def register(subparsers: Any) -> None:
    """Add ``cgvf inspect`` to the ``cgvf`` CLI."""
    parser = subparsers.add_parser(
        "inspect", help="MAVLink setpoints, acks and rejections per vehicle (from the bridge's tlogs)",
        description="Read the bridge's MAVLink tlogs (files, a tlog directory or a run directory) and show, "
        "per vehicle, the setpoints sent, their rate and gaps, the acks and the rejections.",
    )
    add_arguments(parser)
    parser.set_defaults(func=run_from_args)


def main(argv: Sequence[str] | None = None) -> int:
    """Standalone entry (same as ``cgvf inspect``)."""
    from swarm.cli_common import OneLineParser

    parser = OneLineParser(prog="cgvf inspect")
    add_arguments(parser)
    return run_from_args(parser.parse_args(argv))
