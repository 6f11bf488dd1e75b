"""Clock offsets between agents, measured over Zenoh, and the bound they add to ages (issue 9, clocks).

Every agent stamps its messages with its own swarm clock (``swarm.clock``); a receiver ages them
on its own. Across machines the two clocks differ by an offset theta (the sender's reading minus
the receiver's at the same instant), and every age is off by exactly theta. This module measures
theta NTP-style and hands the safety rule a correction and a hard bound on what remains
(docs/NETWORKED.md, "Clocks").

The measurement: every agent serves a queryable ``cgvf/<swarm>/clock/<id>`` that answers its swarm
time (:class:`ClockServer`). An agent (:class:`ClockPinger`) reads its clock t_send, queries a peer,
gets the peer's reading t_peer and reads its clock t_recv. The peer read its clock at some instant
between t_send and t_recv of ours, so theta lies in [t_peer - t_recv, t_peer - t_send]: the midpoint
``t_peer - (t_send + t_recv) / 2`` is off by at most half the round trip, whatever the asymmetry of
the two paths and however long the reply waited in a queue (waiting only widens the bound). A
sample then ages: two clocks run at rates that differ by at most ``RATE_BOUND`` (crystals and NTP
slewing), so its bound grows by that much per second. Of a sliding window of samples per peer the
estimator keeps the one whose bound is smallest now (:class:`OffsetEstimator`): the minimum-RTT
sample, unless it is old enough that a fresher one is tighter.

Zenoh's HLC timestamps (``sample.timestamp``) were not used: they carry the session's system
time, not the swarm clock the stamps are read from, and an HLC takes the maximum of the clocks it
has heard, so it says nothing of the offset's size.
"""

from __future__ import annotations

import logging
import math
import struct
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from swarm import messages as wire
from swarm.clock import RATE_BOUND, SLEW_RATE, UNKNOWN_EPOCH_S, Clock

log = logging.getLogger(__name__)

PEER_RATE_BOUND = RATE_BOUND + 2.0 * SLEW_RATE
"""How fast two agents' swarm clocks may drift apart [s/s]: their machines' clocks, and each
agent's discipline to the target's clock slewing at up to ``swarm.clock.SLEW_RATE``."""
TARGET_CLOCK_ID = 2**31 - 1
"""The ``robot_id`` of the target's :class:`swarm.messages.ClockReading` (no robot has it)."""
TARGET_QUERY_RATE_HZ = 1.0
"""Queries per second to the target's clock once it is measured (before: ``FIRST_QUERY_RATE_HZ``)."""
TARGET_FIRST_SAMPLES = 4
"""Samples of the target's clock an agent takes before it is ready (the first query's round trip
is often slow: the tightest of a few is what the clock steps to before the epoch)."""
TARGET_CLOCK_WAIT_S = 10.0
"""With ``--epoch`` given (no barrier), an agent waits this long for a first measurement of the
target's clock before it declares itself ready undisciplined (a run without a target) [s]."""
WINDOW_S = 60.0
"""Samples older than this are dropped [s]."""
WINDOW_SAMPLES = 8
"""At most this many samples per peer are kept."""
QUERY_RATE_HZ = 4.0
"""Clock queries per second one agent sends once every peer is measured (round robin over its peers)."""
FIRST_QUERY_RATE_HZ = 20.0
"""Clock queries per second while some peer alive has no measurement yet."""
QUERY_TIMEOUT_S = 0.5
"""A clock query not answered within this is abandoned (it would bound the offset only loosely)."""
WARN_INTERVAL_S = 30.0
"""A peer over ``max_clock_offset_s`` is warned about at most once per this long [s]."""
REFRESH_S = 1.0
""":class:`ClockBounds` recomputes its per-peer corrections this often [s, swarm time]; the errors it
hands out are those at the end of the interval (they only grow between samples)."""

_QUERY = struct.Struct("<d")


@dataclass(frozen=True)
class OffsetEstimate:
    """A peer's clock offset theta (its reading minus ours) [s] and a hard bound on its error [s]."""

    offset_s: float
    error_s: float


@dataclass(frozen=True)
class _Sample:
    t_recv_s: float
    offset_s: float
    half_rtt_s: float


class OffsetEstimator:
    """Per-peer sliding windows of ping samples; thread-safe (the pinger adds, the agent reads).

    Parameters
    ----------
    window_s : samples older than this (by the receiver's clock) are dropped [s].
    samples : at most this many samples are kept per peer.
    rate_bound : relative rate of two clocks, at most [s/s]; a sample's error grows by it.
    """

    def __init__(
        self, window_s: float = WINDOW_S, samples: int = WINDOW_SAMPLES, rate_bound: float = RATE_BOUND
    ) -> None:
        if not window_s > 0:
            raise ValueError(f"window_s: must be > 0, got {window_s!r}")
        if not samples >= 1:
            raise ValueError(f"samples: must be >= 1, got {samples!r}")
        if not (math.isfinite(rate_bound) and rate_bound >= 0):
            raise ValueError(f"rate_bound: must be a finite number >= 0, got {rate_bound!r}")
        self.window_s = float(window_s)
        self.rate_bound = float(rate_bound)
        self._samples: dict[int, deque[_Sample]] = {}
        self._max = int(samples)
        self._lock = threading.Lock()
        self.rejected = 0

    def add(self, peer: int, t_send_s: float, t_peer_s: float, t_recv_s: float) -> bool:
        """One exchange: our clock at send and receive, the peer's reading between. False (and
        counted in ``rejected``) for a reading that bounds nothing: non-finite, a round trip < 0,
        or taken before either clock knew the epoch (``swarm.clock.PendingEpochClock``)."""
        values = (t_send_s, t_peer_s, t_recv_s)
        if (
            not all(math.isfinite(v) for v in values)
            or t_recv_s < t_send_s
            or min(values) < -0.5 * UNKNOWN_EPOCH_S
        ):
            self.rejected += 1
            return False
        sample = _Sample(t_recv_s, t_peer_s - 0.5 * (t_send_s + t_recv_s), 0.5 * (t_recv_s - t_send_s))
        with self._lock:
            window = self._samples.setdefault(peer, deque(maxlen=self._max))
            window.append(sample)
        return True

    def estimate(self, peer: int, t_now_s: float) -> OffsetEstimate | None:
        """The window's sample with the smallest error at ``t_now_s`` (None: no sample in the window)."""
        with self._lock:
            window = self._samples.get(peer)
            if not window:
                return None
            while window and t_now_s - window[0].t_recv_s > self.window_s:
                window.popleft()
            best: OffsetEstimate | None = None
            for s in window:
                error = s.half_rtt_s + self.rate_bound * abs(t_now_s - s.t_recv_s)
                if best is None or error < best.error_s:
                    best = OffsetEstimate(s.offset_s, error)
            return best

    def measured(self) -> set[int]:
        """The peers with at least one sample kept."""
        with self._lock:
            return {peer for peer, window in self._samples.items() if window}


class ClockBounds:
    """What the agent's rule uses per neighbour: an offset to correct its stamps by and the error
    bound that remains, refreshed every ``REFRESH_S``; plus the warning past the limit.

    Until a peer is measured its correction is 0 and its bound ``default_bound_s``
    (``[swarm] clock_offset_bound_s``). A measured peer whose |offset| + error exceeds
    ``max_offset_s`` (``[swarm] max_clock_offset_s``) is logged (once per ``WARN_INTERVAL_S``)
    and counted in ``warnings``; its correction still applies.
    """

    def __init__(
        self, estimator: OffsetEstimator, default_bound_s: float, max_offset_s: float, robot_id: int
    ) -> None:
        if not (math.isfinite(default_bound_s) and default_bound_s >= 0):
            raise ValueError(f"clock_offset_bound_s: must be a finite number >= 0, got {default_bound_s!r}")
        if not (math.isfinite(max_offset_s) and max_offset_s > 0):
            raise ValueError(f"max_clock_offset_s: must be a finite number > 0, got {max_offset_s!r}")
        self.estimator = estimator
        self.default = (0.0, float(default_bound_s))
        self.max_offset_s = float(max_offset_s)
        self.robot_id = robot_id
        self._corrections: dict[int, tuple[float, float]] = {}
        self._next_refresh = -math.inf
        self._last_warning: dict[int, float] = {}
        self.warnings = 0
        self.over_limit: set[int] = set()
        self.ahead_s = self.default[1]
        """The most any peer's clock may be ahead of ours, as of the last refresh [s]."""
        self.generation = 0
        """Counts the refreshes that changed a correction: what a caller caching corrected stamps
        compares to know its cache still holds (one machine, nothing measured: it stays 0)."""

    def correction(self, peer: int) -> tuple[float, float]:
        """(offset_s, error_s) of ``peer`` as of the last :meth:`refresh`: a stamp t of that peer is
        ``t - offset_s`` on this agent's clock, give or take ``error_s``."""
        return self._corrections.get(peer, self.default)

    def refresh(self, t_now_s: float) -> None:
        """Recompute the corrections if ``REFRESH_S`` has passed (cheap otherwise: one comparison)."""
        if t_now_s < self._next_refresh:
            return
        self._next_refresh = t_now_s + REFRESH_S
        corrections: dict[int, tuple[float, float]] = {}
        for peer in self.estimator.measured():
            # the error this estimate will have at the next refresh: it only grows until then
            estimate = self.estimator.estimate(peer, t_now_s + REFRESH_S)
            if estimate is None:
                continue
            offset, error = estimate.offset_s, estimate.error_s
            if abs(offset) <= error:
                # 0 is within the bound: no correction, and the bound covers |offset| + error. A
                # correction by an estimate this noisy would move the peer's predicted Omega along
                # the drift by the noise at every refresh, and the law would chase that jitter.
                offset, error = 0.0, abs(offset) + error
            corrections[peer] = (offset, error)
            worst = abs(offset) + error
            if worst > self.max_offset_s:
                self.over_limit.add(peer)
                if t_now_s - self._last_warning.get(peer, -math.inf) >= WARN_INTERVAL_S:
                    self._last_warning[peer] = t_now_s
                    self.warnings += 1
                    log.warning(
                        "robot %d: robot %d's clock is %+.4f s off (+- %.4f s), beyond "
                        "swarm.max_clock_offset_s = %g s: its ages carry that bound",
                        self.robot_id, peer, estimate.offset_s, estimate.error_s, self.max_offset_s,
                    )  # fmt: skip
            else:
                self.over_limit.discard(peer)
        if corrections != self._corrections:
            self.generation += 1
        self._corrections = corrections
        self.ahead_s = max([self.default[1], *(offset + error for offset, error in corrections.values())])


class ClockServer:
    """The queryable ``cgvf/<swarm>/clock/<robot_id>`` answering ``clock``'s swarm time.

    The query's payload is the querier's send time (8 bytes, echoed back); a malformed query is
    counted in ``malformed`` and answered with nothing (the querier times out), never raising in
    Zenoh's thread."""

    def __init__(
        self,
        session: Any,
        swarm: str,
        robot_id: int,
        clock: Clock,
        key: str | None = None,
        read: Callable[[], float] | None = None,
    ) -> None:
        self.key = wire.keys.clock(swarm, robot_id) if key is None else key
        self.robot_id = robot_id
        self.clock = clock
        self._read = clock.now if read is None else read
        self.malformed = 0
        self.answered = 0
        self.queryable = session.declare_queryable(self.key, self._on_query)

    def _on_query(self, query: Any) -> None:
        t_now = self._read()  # first: the reading must fall between the querier's two
        try:
            payload = query.payload
            (t_query,) = _QUERY.unpack(payload.to_bytes() if payload is not None else b"")
            reply = wire.ClockReading(self.robot_id, (self.answered + 1) % 2**32, t_query, t_now).to_bytes()
        except (struct.error, ValueError):
            self.malformed += 1
            return
        self.answered += 1
        query.reply(self.key, reply)

    def close(self) -> None:
        self.queryable.undeclare()


class ClockPinger:
    """A thread that measures the peers' clocks: unmeasured peers first at ``FIRST_QUERY_RATE_HZ``,
    then round robin at ``QUERY_RATE_HZ``; one query in flight at a time.

    ``peers`` returns the ids to measure (the agent's robots alive); readings go to ``estimator``.
    """

    def __init__(
        self,
        session: Any,
        swarm: str,
        robot_id: int,
        clock: Clock,
        estimator: OffsetEstimator,
        peers: Callable[[], set[int]],
        rate_hz: float = QUERY_RATE_HZ,
    ) -> None:
        self.session = session
        self.swarm = swarm
        self.robot_id = robot_id
        self.clock = clock
        self.estimator = estimator
        self.peers = peers
        self.rate_hz = float(rate_hz)
        self.queries = 0
        self.unanswered = 0
        self.malformed = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="clock-pinger", daemon=True)
        self._order: list[int] = []

    def start(self) -> ClockPinger:
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=QUERY_TIMEOUT_S + 1.0)

    def _next_peer(self) -> tuple[int | None, bool]:
        """The peer to query next, and whether some peer is still unmeasured."""
        peers = self.peers() - {self.robot_id}
        if not peers:
            return None, False
        unmeasured = sorted(peers - self.estimator.measured())
        if unmeasured:
            # rotate through them so one that never answers does not starve the others
            self._order = [p for p in self._order if p in unmeasured] or unmeasured
            return self._order.pop(0), True
        if not self._order or not set(self._order) <= peers:
            self._order = sorted(peers)
        return self._order.pop(0), False

    def _loop(self) -> None:
        while not self._stop.is_set():
            peer, hurry = self._next_peer()
            if peer is not None:
                self.ping(peer)
            period = 1.0 / (FIRST_QUERY_RATE_HZ if hurry else self.rate_hz)
            self._stop.wait(period)

    def ping(self, peer: int) -> bool:
        """One exchange with ``peer``; True if it gave a sample."""
        self.queries += 1
        sample = _exchange(self, wire.keys.clock(self.swarm, peer), peer, self.clock.now, f"robot {peer}")
        if sample is None:
            self.unanswered += 1
            return False
        return self.estimator.add(peer, *sample)


def _exchange(
    owner: Any, key: str, peer: int, now: Callable[[], float], name: str, check_key: bool = True
) -> tuple[float, float, float] | None:
    """One NTP-style query of ``key`` on ``owner.session``: ``(t_send, t_peer, t_recv)`` on the
    ``now`` clock and the peer's, or None when nothing valid came back. A reply that is not the
    peer's answer to this query is counted in ``owner.malformed``; a failed query (the session
    closing at the end of the run) never raises. ``check_key``: the reply's key names ``peer``
    (a robot's clock key does; the target's, ``target_clock_key``, has no robot id)."""
    t_send = now()
    try:
        for reply in owner.session.get(key, payload=_QUERY.pack(t_send), timeout=QUERY_TIMEOUT_S):
            t_recv = now()
            if reply.ok is None:
                continue
            try:
                payload = reply.ok.payload.to_bytes()
                reading = wire.ClockReading.from_bytes(payload, reply.ok.key_expr if check_key else None)
            except wire.MessageError:
                owner.malformed += 1
                continue
            if reading.robot_id != peer or reading.t_query_s != t_send:
                owner.malformed += 1
                continue
            return t_send, reading.t_reply_s, t_recv
    except Exception as exc:  # never kill the process that measures
        if not owner._stop.is_set():
            log.debug("clock query to %s failed: %s", name, exc)
    return None


def target_clock_key(swarm: str) -> str:
    """The target's clock queryable, ``cgvf/<swarm>/clock/target``."""
    return f"{wire.keys.prefix(swarm)}/clock/target"


def serve_target_clock(session: Any, swarm: str, clock: Any) -> ClockServer:
    """The target's clock queryable: it answers ``clock.reference_now()``, its ``time.time()``,
    which with the epoch it announces defines swarm time. It answers from before the barrier, so
    the agents can measure it while they wait."""
    return ClockServer(session, swarm, TARGET_CLOCK_ID, clock, key=target_clock_key(swarm),
                       read=clock.reference_now)  # fmt: skip


class TargetClockFollower:
    """A thread that measures the target's clock against ``clock.wall_now()`` and disciplines
    ``clock`` (``swarm.clock.SwarmClock.discipline``) to it: at ``FIRST_QUERY_RATE_HZ`` until
    ``TARGET_FIRST_SAMPLES`` samples, then at ``TARGET_QUERY_RATE_HZ``, for the whole run.

    The exchange is :class:`ClockPinger`'s, on the uncorrected wall clock, so a sample stays valid
    whatever the correction does afterwards; the estimate is the window's tightest sample (its
    error aging at ``RATE_BOUND``: the target's clock is never corrected).
    """

    def __init__(self, session: Any, swarm: str, who: str, clock: Any) -> None:
        self.session = session
        self.key = target_clock_key(swarm)
        self.who = who  # for the log: "robot 3", "bridge"
        self.clock = clock
        self.estimator = OffsetEstimator()
        self.samples = 0
        self.queries = 0
        self.unanswered = 0
        self.malformed = 0
        self._measured = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="target-clock", daemon=True)

    def start(self) -> TargetClockFollower:
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=QUERY_TIMEOUT_S + 1.0)

    @property
    def measured(self) -> bool:
        return self._measured.is_set()

    def wait_measured(self, timeout_s: float, stop: threading.Event | None = None,
                      check: Callable[[], None] | None = None) -> bool:  # fmt: skip
        """Block until ``TARGET_FIRST_SAMPLES`` measurements disciplined the clock (True), ``timeout_s``
        passes or ``stop`` is set (False); ``check`` runs between waits (it may raise)."""
        deadline = time.monotonic() + timeout_s
        while not self._measured.wait(min(0.05, max(deadline - time.monotonic(), 0.0))):
            if check is not None:
                check()
            if time.monotonic() >= deadline or (stop is not None and stop.is_set()):
                return False
        return True

    def _loop(self) -> None:
        while not self._stop.is_set():
            self.ping()
            self._stop.wait(1.0 / (TARGET_QUERY_RATE_HZ if self.measured else FIRST_QUERY_RATE_HZ))

    def ping(self) -> bool:
        """One exchange with the target's clock; True if it gave a sample (and the clock was
        disciplined by the window's estimate)."""
        self.queries += 1
        sample = _exchange(
            self, self.key, TARGET_CLOCK_ID, self.clock.wall_now, "the target", check_key=False
        )
        if sample is None or not self.estimator.add(TARGET_CLOCK_ID, *sample):
            self.unanswered += 1
            return False
        estimate = self.estimator.estimate(TARGET_CLOCK_ID, sample[2])
        assert estimate is not None  # a sample was just added
        if self.clock.discipline(estimate.offset_s, estimate.error_s):
            log.info(
                "%s: swarm clock disciplined to the target's: %+.4f s (+- %.4f s)",
                self.who, estimate.offset_s, estimate.error_s,
            )  # fmt: skip
        self.samples += 1
        if self.samples >= TARGET_FIRST_SAMPLES:
            self._measured.set()
        return True
