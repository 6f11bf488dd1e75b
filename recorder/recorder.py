"""The swarm's recorder: every Diagnostics, TargetState and RobotState sample, into a run dir.

A :class:`Recording` is fed raw Zenoh payloads from the subscriber callbacks and turned at
the end into the arrays of ``docs/ARCHITECTURE.md`` ("Run directory") by :func:`resample`,
so ``cgvf report`` treats a multi-process run exactly like ``cgvf sim``.

Resampling: each robot's samples are interpolated linearly (between that robot's own
samples) onto a common grid ``t_k = k * sample_dt_s`` covering the span every robot was
heard; the target's Omega* likewise from its TargetState samples.

The run is recorded from t = 0 (the epoch), whenever each robot was first heard: given the
robots' initial states (:class:`InitialStates`, from the scenario), a robot is held before its
first Diagnostics where the late-start convention of the agents puts it -- its Omega at t = 0
moving with the target's drift, its position x0 (a vehicle that has not started does not move).
Its Omega at t = 0 is the one it announced before the epoch (a RobotState stamped t = 0) when
heard, else the scenario's; ``heard`` (T, N) in the arrays is 0 while a robot is held, and
metrics.json's ``recorder.initial_source`` says which initial state each robot was held at. Only an
announcement that arrives before the robot's first Diagnostics is a starting point: a RobotState
stamped t = 0 later (a restarted agent announcing again) says nothing about t = 0 of this run.
The target's Omega*(t) = Omega*(0) + t dOmega*/dt is known in closed form (``target/target.py``),
so the grid is not cut short by a target heard late or stopping early: outside the span of its
TargetState samples Omega* is filled in from the scenario (``recorder.judged.target_filled_s``).

Which span and which robots are judged (metrics.json ``recorder.judged``; the report prints it):

- a robot whose records stop more than ``lost_after_s`` before most robots' (the median of
  their last Diagnostics) is lost: left out of the arrays and named (``robots_lost``), so a robot
  that died, or starved agents that stopped reporting, do not cut everyone's span short;
- the grid runs from 0 (without initial states: from the latest first record) to the earliest
  last record of the robots kept: the common span of the acting robots, so a dead robot kept
  (it stopped within ``lost_after_s`` of the others) is judged only up to its last record;
- between the last record of a process and the first of its restarted successor (a robot's
  Diagnostics' sequence numbers start again) the robot is not judged: a dead process avoids
  nobody, and nobody avoids it once its token is gone. Its rows there are interpolated across,
  ``heard`` is 0, and the interpolated pair distances of the barrier verdict leave it out. A
  robot that is merely slow to report (a starved agent coasting) stays judged: the others still
  believed it and avoided it.

Two minimum pair distances are kept, because neither alone is the truth:

- ``min_pair_distance_interpolated[k]``: the smallest ||Omega_i - Omega_j|| over all pairs at
  grid instant k, from the interpolated Omegas (what an outside observer would see);
- ``min_reported_neighbour_distance[k]``: the smallest ``min_neighbour_distance`` any agent
  reported in (t_{k-1}, t_k] (what the robots themselves computed from the neighbours' values
  they held, at their control steps, between grid instants too);
- ``min_pair_distance[k]``, the array ``cgvf report`` judges the barrier on, is the smaller of
  the two: a breach seen by either counts.

Zenoh callbacks only store the raw payload; decoding and validation (~0.1 ms per Diagnostics in
Python) happen after the run, so the recorder does not take CPU from the agents it is measuring.
A recorder process gives its :class:`Recording` a :class:`recorder.segments.SegmentWriter`: the
payloads then go to the run directory's segment log as they arrive (bounded memory, on disk
within a second, readable after ``kill -9``) and :meth:`Recording.from_log` replays the log into
a fresh Recording at the end (or in ``cgvf report`` for a partial run). Without a writer (tests)
the payloads queue in memory until :meth:`Recording.drain`.

A log written by several recorder lives (a restarted recorder appends) is replayed life by life:
sequence checks start afresh in each life, and the swarm time between one life's last
Diagnostics and the next life's first is an unrecorded span: ``recorded`` (T,) in the arrays is
0 there, ``heard`` is 0 for every robot, and metrics.json's ``recorder.unrecorded_spans_s`` lists
the spans. Values there are interpolated across the gap and must not be read as measurements.

Sequence gaps are counted per robot and per stream (a Diagnostics seq jumping from 7 to 10
is 2 lost); on loopback with no link model there must be none. This assumes each stream's
sequence numbers are consecutive (one counter per published key); a sender that shares one
counter across several keys shows the other keys' numbers as gaps.
"""

from __future__ import annotations

import sys
import threading
from array import array
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.distance import pdist

from cgvf.types import FloatArray
from swarm.messages import (
    Diagnostics,
    ProcessStats,
    RejectCounter,
    RobotState,
    SequenceGuard,
    TargetState,
    decode_or_count,
)

from .segments import LIFE, SegmentReader, SegmentWriter

DIAG_VECTORS = ("x", "omega", "omega_hat", "omega_rate", "eta", "u", "phi")
"""Diagnostics fields resampled into trajectory.npz (phi is recomputed by the report)."""


@dataclass(frozen=True)
class InitialStates:
    """What the recorder knows before it hears a robot: the scenario's initial states.

    ``x0`` (N, n) [m] and ``omega0`` (N, 2) [rad] in the order of ``robot_ids``; ``drift_rad_s``
    (2,) is dOmega*/dt, with which a robot that has not started moves by convention.
    """

    robot_ids: tuple[int, ...]
    x0: FloatArray
    omega0: FloatArray
    drift_rad_s: FloatArray
    target_omega0: FloatArray


class RecordingError(RuntimeError):
    """The recording cannot become a run directory (e.g. a robot was never heard)."""


@dataclass
class _Stream:
    """Per-sender bookkeeping of one message stream: last seq, gaps and accepted count."""

    last_seq: dict[int, int] = field(default_factory=dict)
    gaps: dict[int, int] = field(default_factory=dict)
    accepted: dict[int, int] = field(default_factory=dict)

    def note(self, sender: int, seq: int) -> None:
        last = self.last_seq.get(sender)
        if last is not None and seq > last + 1:
            self.gaps[sender] = self.gaps.get(sender, 0) + (seq - last - 1)
        self.last_seq[sender] = seq
        self.accepted[sender] = self.accepted.get(sender, 0) + 1


class Recording:
    """Thread-safe store of every accepted sample, fed by Zenoh callbacks.

    Parameters
    ----------
    expected_ids : robot ids the run should contain; robots never heard are reported and make
        :func:`resample` fail, since the run directory needs every robot.
    log : where the callbacks write each payload (a recorder process); None keeps them in
        memory until :meth:`drain`.
    """

    def __init__(self, expected_ids: list[int], log: SegmentWriter | None = None) -> None:
        self.expected_ids = sorted(expected_ids)
        self._log = log
        self._life = 0
        self.life_spans: dict[int, list[float]] = {}
        """Per recorder life: [first, last] Diagnostics t_s accepted in it [s]."""
        self.torn_bytes = 0
        """Bytes at the end of a replayed log that were no intact record (a write cut short)."""
        self.rejects = RejectCounter()
        self._guards = {name: SequenceGuard() for name in ("diag", "target", "omega", "stats")}
        self._streams = {name: _Stream() for name in ("diag", "target", "omega")}
        self._lock = threading.Lock()
        # Compact storage: one flat float64 array per robot (2n + 10 values per sample), so a
        # 100-robot, 50 Hz, 60 s run holds ~40 MB, not the ~400 MB of message objects.
        self._rows: dict[int, array] = {}
        self._n: int | None = None
        self._latest: dict[int, Diagnostics] = {}
        self.targets: list[TargetState] = []
        self.latencies_s = array("d")
        self.stats: dict[int, ProcessStats] = {}
        self.announced_omega0: dict[int, tuple[float, float]] = {}
        """Each robot's Omega at t = 0 as it announced it before the epoch."""
        self.late_announcements = 0
        """RobotStates stamped t = 0 that came after their robot's first Diagnostics (ignored)."""
        self.restarts: dict[int, list[tuple[float, float]]] = {}
        """Per robot: (last t_s of a process, first t_s of its restarted successor) [s]."""
        self._last_diag_t: dict[int, float] = {}
        # Callbacks only append (payload, key, receive time); decoding and validating a
        # Diagnostics costs ~0.1 ms in Python, which at 100 robots x 50 Hz would take half a
        # core from the agents during the run. It happens in drain(), after the run or when
        # the recorder has time, in arrival order (so sequence checks see what arrived when).
        self._pending: list[tuple[str, bytes, str, float]] = []
        self._drain_lock = threading.Lock()

    def drain(self) -> int:
        """Decode and store every payload received so far; returns how many were processed."""
        with self._drain_lock:
            with self._lock:
                pending, self._pending = self._pending, []
            for stream, payload, key, t_receive_s in pending:
                if stream == "diag":
                    self._ingest_diagnostics(payload, key)
                elif stream == "omega":
                    self._ingest_robot_state(payload, key, t_receive_s)
                elif stream == "target":
                    self._ingest_target(payload, key)
                else:
                    self._ingest_stats(payload, key)
        return len(pending)

    @classmethod
    def from_log(cls, path: Any, expected_ids: list[int]) -> Recording:
        """A Recording of everything in the segment log at ``path``, life by life."""
        recording = cls(expected_ids)
        reader = SegmentReader(path)
        for record in reader:
            if record.stream == LIFE:
                recording._start_life(record.life)
            else:
                recording._queue(record.stream, record.payload, record.key, record.t_receive_s)
                if len(recording._pending) >= 4096:  # bounded batches of decoding
                    recording.drain()
        recording.drain()
        recording.torn_bytes = reader.torn_bytes
        return recording

    def _start_life(self, life: int) -> None:
        """A new recorder process: its sequence checks start afresh, as that process's did."""
        self.drain()
        with self._lock:
            self._life = life
            self._guards = {name: SequenceGuard() for name in self._guards}
            for stream in self._streams.values():
                stream.last_seq.clear()

    def unrecorded_spans(self) -> list[tuple[float, float]]:
        """Swarm-time spans [s] between one recorder life's last Diagnostics and the next's first."""
        self.drain()
        with self._lock:
            spans = sorted(tuple(span) for span in self.life_spans.values())
        return [(end, start) for (_, end), (start, _) in zip(spans, spans[1:], strict=False) if start > end]

    def _queue(self, stream: str, payload: bytes, key: object, t_receive_s: float = 0.0) -> None:
        if self._log is not None:
            # straight to the log's buffer: nothing kept in memory per sample
            self._log.append(stream, str(key), bytes(payload), t_receive_s)
            return
        with self._lock:
            # keys repeat (one per robot and stream): interning stores each once
            self._pending.append((stream, bytes(payload), sys.intern(str(key)), t_receive_s))

    def on_diagnostics(self, payload: bytes, key: object) -> None:
        """Callback body for ``cgvf/<swarm>/diag/*``; never raises on bad input."""
        self._queue("diag", payload, key)

    def on_target(self, payload: bytes, key: object) -> None:
        """Callback body for ``cgvf/<swarm>/target``."""
        self._queue("target", payload, key)

    def on_robot_state(self, payload: bytes, key: object, t_receive_s: float) -> None:
        """Callback body for ``cgvf/<swarm>/omega/*``: counts gaps and the delivery latency.

        ``t_receive_s`` is swarm time at reception; latency = t_receive_s - t_send, meaningful
        on one machine (one clock).
        """
        self._queue("omega", payload, key, t_receive_s)

    def on_stats(self, payload: bytes, key: object) -> None:
        """Callback body for ``cgvf/<swarm>/stats/**``: keeps each agent's latest counters."""
        self._queue("stats", payload, key)

    def _decode(self, cls: Any, stream: str, payload: bytes, key: object) -> Any:
        return decode_or_count(cls, payload, key, self.rejects, self._guards[stream])

    def _ingest_diagnostics(self, payload: bytes, key: object) -> None:
        msg = self._decode(Diagnostics, "diag", payload, key)
        if msg is None:
            return
        with self._lock:
            if self._n is None:
                self._n = msg.n
            elif msg.n != self._n:
                self.rejects.count("range")  # a robot on another surface is not this run's
                return
            last_seq = self._streams["diag"].last_seq.get(msg.robot_id)
            if last_seq is not None and msg.seq < last_seq:
                # the guard accepted a fresh run of numbers: a restarted process (swarm.messages)
                previous_t = self._last_diag_t.get(msg.robot_id, msg.t_s)
                self.restarts.setdefault(msg.robot_id, []).append((previous_t, msg.t_s))
            self._last_diag_t[msg.robot_id] = msg.t_s
            self._streams["diag"].note(msg.robot_id, msg.seq)
            span = self.life_spans.setdefault(self._life, [msg.t_s, msg.t_s])
            span[0], span[1] = min(span[0], msg.t_s), max(span[1], msg.t_s)
            rows = self._rows.setdefault(msg.robot_id, array("d"))
            rows.append(msg.t_s)
            for name in DIAG_VECTORS:
                rows.extend(getattr(msg, name))
            rows.append(msg.min_neighbour_distance)
            self._latest[msg.robot_id] = msg

    def _ingest_target(self, payload: bytes, key: object) -> None:
        msg = self._decode(TargetState, "target", payload, key)
        if msg is None:
            return
        with self._lock:
            self._streams["target"].note(-1, msg.seq)
            self.targets.append(msg)

    def _ingest_robot_state(self, payload: bytes, key: object, t_receive_s: float) -> None:
        msg = self._decode(RobotState, "omega", payload, key)
        if msg is None:
            return
        with self._lock:
            self._streams["omega"].note(msg.robot_id, msg.seq)
            if msg.t_send > 0.0:  # announcements before the epoch are stamped t = 0 in advance
                self.latencies_s.append(t_receive_s - msg.t_send)
            elif msg.t_send == 0.0:
                if msg.robot_id in self._rows:  # after its first Diagnostics: not this run's start
                    self.late_announcements += 1
                else:
                    self.announced_omega0[msg.robot_id] = msg.omega_rad

    def _ingest_stats(self, payload: bytes, key: object) -> None:
        if "/stats/agent/" not in str(key):
            return
        msg = self._decode(ProcessStats, "stats", payload, key)
        if msg is None:
            return
        with self._lock:
            self.stats[msg.robot_id] = msg

    def sample_count(self) -> int:
        self.drain()
        with self._lock:
            return sum(self._streams["diag"].accepted.values())

    def latest(self) -> dict[int, Diagnostics]:
        """The latest Diagnostics of every robot heard."""
        self.drain()
        with self._lock:
            return dict(self._latest)

    def columns(self) -> dict[int, dict[str, FloatArray]]:
        """Every robot's samples as columns sorted by time: t (S,), min_neighbour_distance (S,),
        and each of :data:`DIAG_VECTORS` as (S, width)."""
        self.drain()
        with self._lock:
            snapshot = {i: np.array(rows) for i, rows in self._rows.items()}
            n = self._n
        if n is None:
            return {}
        widths = {"x": n, "omega": 2, "omega_hat": 2, "omega_rate": 2, "eta": 2, "u": n, "phi": n}
        width = 2 + sum(widths.values())
        out: dict[int, dict[str, FloatArray]] = {}
        for i, flat in snapshot.items():
            table = flat.reshape(-1, width)
            table = table[np.argsort(table[:, 0], kind="stable")]
            cols: dict[str, FloatArray] = {"t": table[:, 0], "min_neighbour_distance": table[:, -1]}
            start = 1
            for name in DIAG_VECTORS:
                cols[name] = table[:, start : start + widths[name]]
                start += widths[name]
            out[i] = cols
        return out

    def summary(self) -> dict[str, Any]:
        """metrics.json's "recorder" section: samples, gaps per robot, rejects by reason, latency."""
        self.drain()
        with self._lock:
            diag, omega, target = self._streams["diag"], self._streams["omega"], self._streams["target"]
            latencies = np.asarray(self.latencies_s)
            heard = sorted(self._rows)
            summary: dict[str, Any] = {
                "samples": {
                    "diagnostics": int(sum(diag.accepted.values())),
                    "robot_state": int(sum(omega.accepted.values())),
                    "target_state": int(sum(target.accepted.values())),
                },
                "gaps_per_robot": {str(i): int(diag.gaps.get(i, 0)) for i in heard},
                "robot_state_gaps_per_robot": {
                    str(i): int(omega.gaps.get(i, 0)) for i in sorted(omega.accepted)
                },
                "target_gaps": int(target.gaps.get(-1, 0)),
                "gaps_total": int(sum(diag.gaps.values())),
                "rejected": self.rejects.as_dict(),
                "robots_heard": heard,
                "robots_missing": [i for i in self.expected_ids if i not in self._rows],
                "min_pair_distance": (
                    "min of min_pair_distance_interpolated (Omegas interpolated to the grid) and "
                    "min_reported_neighbour_distance (agents' own reports between grid instants)"
                ),
            }
            if latencies.size:
                summary["robot_state_latency_s"] = {
                    "p50": float(np.percentile(latencies, 50)),
                    "p99": float(np.percentile(latencies, 99)),
                    "max": float(latencies.max()),
                }
        return summary

    def link_summary(self) -> dict[str, Any]:
        """metrics.json's "links" section: the agents' cumulative link-model and loop counters.

        Taken from each robot's latest Diagnostics (counters are cumulative since it started);
        ``received`` (messages the agents received before the link model) from ProcessStats when
        agents publish them, else absent.
        """
        latest = self.latest()
        with self._lock:
            stats = dict(self.stats)
        per_robot = {
            str(i): {
                "dropped": d.link_dropped,
                "delayed": d.link_delayed,
                "rx_rejected": d.rx_rejected,
                "missed_deadlines": d.missed_deadlines,
            }
            for i, d in sorted(latest.items())
        }
        links: dict[str, Any] = {
            key: int(sum(v[key] for v in per_robot.values()))
            for key in ("dropped", "delayed", "rx_rejected", "missed_deadlines")
        }
        if stats:
            links["received"] = int(sum(s.messages_rx for s in stats.values()))
            # peers' clocks beyond swarm.max_clock_offset_s, as the agents warned (swarm.clock_sync)
            links["clock_warnings"] = int(sum(s.clock_warnings for s in stats.values()))
        links["per_robot"] = per_robot
        return links


def _interp_rows(t_grid: FloatArray, t_samples: FloatArray, values: FloatArray) -> FloatArray:
    """Linear interpolation of each column of ``values`` (S, m) onto ``t_grid`` (T,) -> (T, m)."""
    return np.stack([np.interp(t_grid, t_samples, values[:, j]) for j in range(values.shape[1])], axis=1)


def lost_robots(recording: Recording, lost_after_s: float = 2.0) -> list[int]:
    """Robots whose samples stop more than ``lost_after_s`` before most robots' do.

    A robot that died mid-run (a fault test kills one) cannot be interpolated to the end;
    :func:`resample` leaves it out of the arrays and metrics.json names it. "Most robots" is
    the median of the last sample times, so one robot that runs late does not make the
    others look lost.
    """
    last = {i: float(cols["t"][-1]) for i, cols in recording.columns().items() if len(cols["t"])}
    if not last:
        return []
    typical = float(np.median(list(last.values())))
    return sorted(i for i, t in last.items() if t < typical - lost_after_s)


def unrecordable(recording: Recording) -> list[int]:
    """Expected robots heard fewer than twice: no trajectory can be interpolated for them."""
    columns = recording.columns()
    return [i for i in recording.expected_ids if i not in columns or len(columns[i]["t"]) < 2]


def _held_rows(
    recording: Recording,
    cols: dict[str, FloatArray],
    index: int,
    initial: InitialStates,
    sample_dt_s: float,
    surface: Any | None,
) -> dict[str, FloatArray] | None:
    """Rows at the grid instants in [0, first sample) holding robot ``robot_ids[index]`` where the
    late-start convention puts it; None when it was heard from t = 0."""
    robot_id = initial.robot_ids[index]
    t_first = float(cols["t"][0])
    count = int(np.ceil(t_first / sample_dt_s - 1e-9))
    if count <= 0:
        return None
    t = np.arange(count) * sample_dt_s
    omega0 = np.asarray(recording.announced_omega0.get(robot_id, initial.omega0[index]), dtype=float)
    drift = np.asarray(initial.drift_rad_s, dtype=float)
    omega = omega0 + t[:, None] * drift
    x = np.repeat(np.asarray(initial.x0[index], dtype=float)[None, :], count, axis=0)
    phi = x - surface.evaluate(omega).f if surface is not None else np.zeros_like(x)
    rows: dict[str, FloatArray] = {
        "t": t, "x": x, "omega": omega, "omega_hat": initial.target_omega0 + t[:, None] * drift,
        "omega_rate": np.repeat(drift[None, :], count, axis=0), "eta": np.zeros((count, 2)),
        "u": np.zeros_like(x), "phi": phi, "min_neighbour_distance": np.full(count, np.inf),
    }  # fmt: skip
    return rows


def resample(
    recording: Recording,
    sample_dt_s: float,
    lost_after_s: float = 2.0,
    surface: Any | None = None,
    initial: InitialStates | None = None,
) -> dict[str, FloatArray]:
    """The run directory's arrays from a recording (shapes as in docs/ARCHITECTURE.md).

    Parameters
    ----------
    recording : what was heard.
    sample_dt_s : grid step [s]; grid instants are multiples of it within the judged span (module
        docstring): the span every robot kept was acting in (from 0 with ``initial``) and,
        without ``initial``, the target was heard in.
    lost_after_s : robots that fell silent this long before the others (see :func:`lost_robots`)
        are left out, so one dead robot does not truncate everyone's trajectory.
    surface : the scenario's surface. When given, positions between an agent's reports are
        rebuilt as x = f(Omega) + phi from the interpolated Omega and surface error, rather
        than interpolated straight: a robot flying a 7 m circle at 8 m/s leaves a straight-line
        interpolation of x 0.01 m off the curve at 10 Hz reports, which would read as phi.
    initial : the robots' initial states; when given, every robot is held from t = 0 until it
        was first heard, Omega* is filled in where the target was not heard (module docstring),
        and the grid starts at 0.

    Returns
    -------
    dict with t (T,), robot_ids (N,), x (T, N, n), omega, omega_hat, omega_rate, eta (T, N, 2),
    u (T, N, n), omega_target (T, 2), min_pair_distance, min_pair_distance_interpolated,
    min_reported_neighbour_distance (T,), heard (T, N) (1 where a robot's value is a measurement
    of an acting robot), recorded (T,). The interpolated pair distance is taken over the robots
    acting at each instant only.

    Robots heard fewer than twice (see :func:`unrecordable`) are left out too: the arrays hold
    what can be interpolated, and metrics.json names the rest.

    Raises
    ------
    RecordingError
        When no robot was heard twice, the target was heard fewer than twice without
        ``initial``, or the judged span holds fewer than two grid instants.
    """
    if not sample_dt_s > 0:
        raise ValueError(f"sample_dt_s: must be > 0, got {sample_dt_s}")
    columns = recording.columns()
    with recording._lock:
        targets = sorted(recording.targets, key=lambda m: m.t_send)
        restarts = {i: list(spans) for i, spans in recording.restarts.items()}
    lost = set(lost_robots(recording, lost_after_s))
    ids = sorted((set(recording.expected_ids) | set(columns)) - lost)
    ids = [i for i in ids if i not in unrecordable(recording)]
    if not ids:
        raise RecordingError("no robot was heard twice; cannot build a trajectory")
    if len(targets) < 2 and initial is None:
        raise RecordingError("the target was heard fewer than twice; cannot build omega_target")
    first_heard = {i: float(columns[i]["t"][0]) for i in ids}
    last_heard = {i: float(columns[i]["t"][-1]) for i in ids}
    if initial is not None:
        index = {robot_id: k for k, robot_id in enumerate(initial.robot_ids)}
        for i in ids:
            if i not in index:
                continue
            held = _held_rows(recording, columns[i], index[i], initial, sample_dt_s, surface)
            if held is not None:
                columns[i] = {name: np.concatenate([held[name], columns[i][name]]) for name in columns[i]}
    times = {i: columns[i]["t"] for i in ids}
    t_target = np.array([m.t_send for m in targets])
    omega_target = np.array([m.omega_rad for m in targets]).reshape(-1, 2)
    start = max(t[0] for t in times.values())
    end = min(last_heard.values())
    if initial is None:
        start, end = max(start, t_target[0]), min(end, t_target[-1])
    k0, k1 = int(np.ceil(start / sample_dt_s - 1e-9)), int(np.floor(end / sample_dt_s + 1e-9))
    if k1 - k0 + 1 < 2:
        raise RecordingError(f"common recorded span [{start:.3f}, {end:.3f}] s holds < 2 grid instants")
    t_grid = np.arange(k0, k1 + 1) * sample_dt_s
    arrays: dict[str, FloatArray] = {"t": t_grid, "robot_ids": np.array(ids, dtype=np.int64)}
    for name in DIAG_VECTORS:
        arrays[name] = np.stack(
            [
                _interp_rows(t_grid, times[i], columns[i][name])
                for i in ids
            ],
            axis=1,
        )
    if surface is not None:
        flat = arrays["omega"].reshape(-1, 2)
        arrays["x"] = surface.evaluate(flat).f.reshape(arrays["phi"].shape) + arrays["phi"]
    arrays["omega_target"] = _target_rows(t_grid, t_target, omega_target, initial)
    # acting (T, N): held before its first record, or between its records, but not dead
    acting = np.ones((len(t_grid), len(ids)), dtype=bool)
    for k, i in enumerate(ids):
        for dead_from_s, back_at_s in restarts.get(i, []):
            acting[:, k] &= ~((t_grid > dead_from_s + 1e-9) & (t_grid < back_at_s - 1e-9))
    if len(ids) >= 2:
        interpolated = np.full(len(t_grid), np.inf)
        for row, (omega, judged) in enumerate(zip(arrays["omega"], acting, strict=True)):
            if judged.sum() >= 2:
                interpolated[row] = pdist(omega[judged]).min()
    else:
        interpolated = np.full(len(t_grid), np.inf)
    # Each report belongs to the grid interval (t_{k-1}, t_k] it falls in; reports before
    # the first instant belong to it, so the start of the run is not lost.
    reported = np.full(len(t_grid), np.inf)
    for i in ids:
        distances = columns[i]["min_neighbour_distance"]
        slot = np.clip(np.searchsorted(t_grid, times[i], side="left"), 0, len(t_grid) - 1)
        inside = times[i] <= t_grid[-1]
        np.minimum.at(reported, slot[inside], distances[inside])
    recorded = np.ones(len(t_grid), dtype=bool)
    for gap_start_s, gap_end_s in recording.unrecorded_spans():
        recorded &= ~((t_grid > gap_start_s) & (t_grid < gap_end_s))
    heard = np.stack([t_grid >= first_heard[i] - 1e-9 for i in ids], axis=1) & acting & recorded[:, None]
    arrays["heard"] = heard.astype(np.uint8)
    arrays["recorded"] = recorded.astype(np.uint8)
    arrays["min_pair_distance_interpolated"] = interpolated
    arrays["min_reported_neighbour_distance"] = reported
    arrays["min_pair_distance"] = np.minimum(interpolated, reported)
    return arrays


def _target_rows(
    t_grid: FloatArray, t_target: FloatArray, omega_target: FloatArray, initial: InitialStates | None
) -> FloatArray:
    """Omega* (T, 2) on the grid: interpolated inside the span of its samples; outside it, with
    initial states, the closed form Omega*(0) + t dOmega*/dt (module docstring)."""
    if initial is None:
        return _interp_rows(t_grid, t_target, omega_target)
    closed = initial.target_omega0 + t_grid[:, None] * np.asarray(initial.drift_rad_s, dtype=float)
    if len(t_target) < 2:
        return closed
    inside = (t_grid >= t_target[0]) & (t_grid <= t_target[-1])
    rows = closed.copy()
    rows[inside] = _interp_rows(t_grid[inside], t_target, omega_target)
    return rows


def judged_span(recording: Recording, arrays: dict[str, FloatArray]) -> dict[str, Any]:
    """metrics.json's ``recorder.judged``: the span and robots the verdicts are computed on, and
    where each robot was not judged (module docstring)."""
    t = arrays["t"]
    ids = [int(i) for i in arrays["robot_ids"]]
    with recording._lock:
        targets = sorted(m.t_send for m in recording.targets)
        restarts = {i: list(spans) for i, spans in recording.restarts.items()}
    columns = recording.columns()
    t0, t1 = float(t[0]), float(t[-1])
    filled = []
    if not targets:
        filled = [[t0, t1]]
    else:
        if targets[0] > t0 + 1e-9:
            filled.append([t0, min(targets[0], t1)])
        if targets[-1] < t1 - 1e-9:
            filled.append([max(targets[-1], t0), t1])
    # held for more than one grid step: a first record a few ms after t = 0 is every robot's
    step = float(t[1] - t[0]) if len(t) > 1 else 0.0
    late = {str(i): float(columns[i]["t"][0]) for i in ids if float(columns[i]["t"][0]) > t0 + step + 1e-9}
    return {
        "span_s": [t0, t1],
        "robots": len(ids),
        "robots_left_out": sorted(set(recording.expected_ids) - set(ids)),
        "held_until_first_record_s": late,
        "restarted_not_judged_s": {
            str(i): [list(span) for span in spans] for i, spans in sorted(restarts.items()) if i in ids
        },
        "target_filled_s": filled,
    }


def recorder_metrics(recording: Recording, arrays: dict[str, FloatArray] | None = None) -> dict[str, Any]:
    """What the recorder contributes to metrics.json: source, "recorder" and "links"; with the
    resampled ``arrays``, ``recorder.judged`` too (:func:`judged_span`)."""
    summary = recording.summary()
    with recording._lock:
        announced = set(recording.announced_omega0)
    summary["initial_source"] = {
        str(i): "announced" if i in announced else "scenario" for i in recording.expected_ids
    }
    summary["robots_lost"] = lost_robots(recording)
    summary["robots_unrecorded"] = unrecordable(recording)
    summary["lives"] = max(1, len(recording.life_spans))
    summary["unrecorded_spans_s"] = [list(span) for span in recording.unrecorded_spans()]
    summary["torn_bytes"] = recording.torn_bytes
    summary["late_announcements_ignored"] = recording.late_announcements
    if arrays is not None:
        summary["judged"] = judged_span(recording, arrays)
    return {"source": "swarm", "recorder": summary, "links": recording.link_summary()}
