"""The start barrier: the epoch is fixed only when every process of the run is ready.

Every process that takes part declares the liveliness token ``cgvf/<swarm>/ready/<role>/<id>``
(``swarm.messages.keys.ready``) once it can start: an agent and the recorder once subscribed,
and for each MAVLink vehicle the bridge serving it, once the vehicle is armed, in
GUIDED/OFFBOARD and holding (role ``vehicle``). The target -- the one process every run has --
waits for the tokens the scenario implies (:func:`expected_ready`), then fixes
``epoch = now + EPOCH_LEAD_S`` and announces it (:class:`EpochAnnouncer`: a message on
``cgvf/<swarm>/epoch``, repeated until the epoch, plus a queryable for processes that subscribe
later). Everyone else follows it with a :class:`swarm.clock.PendingEpochClock`
(:class:`EpochFollower`). Nothing has to be computed by hand, so processes started one by one or
by docker compose meet at the same barrier as those of ``cgvf up``.

Liveliness tokens vanish with their session, so a process that dies while the target waits is
waited for again. The lead lets every follower hear the announcement and announce its initial
state before t = 0; a follower that hears it late (a stalled process) starts late, which the
agents' late-start convention covers.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any

from .clock import PendingEpochClock
from .messages import EpochAnnouncement, MessageError, keys, parse_role_id

log = logging.getLogger("cgvf.barrier")

EPOCH_LEAD_S = 2.0
"""Seconds from fixing the epoch to swarm time 0: time for the announcement to reach every
follower and for the agents to announce their initial state at least once more."""

QUERY_PERIOD_S = 0.5
"""How often a follower that has not heard the epoch yet asks the announcer for it."""

MAX_IDS_SHOWN = 12
"""A wait for 100 agents names the first few (and how many more): the line stays one line."""

ROLE_ORDER = ("agent", "recorder", "vehicle")
"""The roles that declare ready tokens, in the order a wait lists them."""


def expected_ready(scenario: Any, roles: Iterable[str] | None = None) -> set[tuple[str, int]]:
    """The ready tokens ``(role, id)`` the scenario's run consists of.

    Agents (one per robot) and the recorder always; in ``mavlink`` mode every vehicle too.
    ``roles`` restricts the set (e.g. a run by hand without a recorder: ``("agent",)``).
    """
    ids = list(scenario.robots.ids)
    wanted: set[tuple[str, int]] = {("agent", i) for i in ids} | {("recorder", 0)}
    if scenario.swarm.vehicles == "mavlink":
        wanted |= {("vehicle", i) for i in ids}
    if roles is not None:
        allowed = set(roles)
        unknown = allowed - set(ROLE_ORDER)
        if unknown:
            raise ValueError(f"barrier roles: unknown {sorted(unknown)}; choose from {list(ROLE_ORDER)}")
        wanted = {(role, i) for role, i in wanted if role in allowed}
    return wanted


def describe_missing(missing: Iterable[tuple[str, int]], phases: dict[int, str] | None = None) -> str:
    """``agents 4, 11, 17; recorder; bridge: vehicle 2 in takeoff`` (what a barrier still waits for)."""
    by_role: dict[str, list[int]] = {}
    for role, i in missing:
        by_role.setdefault(role, []).append(i)
    parts = []
    for role in sorted(by_role, key=lambda r: ROLE_ORDER.index(r) if r in ROLE_ORDER else 99):
        ids = sorted(by_role[role])
        if role == "vehicle":
            known = phases or {}
            texts = [_vehicle_phase(i, known[i]) if i in known else f"vehicle {i} (no bridge)" for i in ids]
            parts.append("bridge: " + ", ".join(texts))
        elif role == "agent":
            shown = ", ".join(map(str, ids[:MAX_IDS_SHOWN]))
            more = f" and {len(ids) - MAX_IDS_SHOWN} more" if len(ids) > MAX_IDS_SHOWN else ""
            parts.append(("agent " if len(ids) == 1 else "agents ") + shown + more)
        else:
            parts.append(role if ids == [0] else f"{role} " + ", ".join(map(str, ids)))
    return "; ".join(parts) if parts else "nothing"


def _vehicle_phase(robot_id: int, phase: str) -> str:
    """``vehicle 2 in takeoff``; ``vehicle 3: flying to start (12 m)`` (the bridge's phase labels)."""
    if phase.startswith("fly_to_start"):
        return f"vehicle {robot_id}: flying to start{phase.removeprefix('fly_to_start')}"
    return f"vehicle {robot_id} in {phase}"


class ReadyWatcher:
    """The ready tokens (and vehicles' start-up phases) present in the swarm, from liveliness.

    Callbacks only update two small sets under a lock; :meth:`missing` compares at leisure.
    """

    def __init__(self, session: Any, swarm: str) -> None:
        self._lock = threading.Lock()
        self.ready: set[tuple[str, int]] = set()
        self._first_ready: dict[tuple[str, int], float] = {}
        """When (time.monotonic()) each token was first seen: start-up times of the processes."""
        self.phases: dict[int, str] = {}
        liveliness = session.liveliness()
        self._subs = [
            liveliness.declare_subscriber(keys.ready_all(swarm), self._on_ready, history=True),
            liveliness.declare_subscriber(keys.startup_all(swarm), self._on_phase, history=True),
        ]

    @staticmethod
    def _is_put(sample: Any) -> bool:
        return str(sample.kind).endswith("PUT")

    def _on_ready(self, sample: Any) -> None:
        try:
            role_id = parse_role_id(sample.key_expr)
        except ValueError:
            return
        with self._lock:
            if self._is_put(sample):
                self.ready.add(role_id)
                self._first_ready.setdefault(role_id, time.monotonic())
            else:
                self.ready.discard(role_id)

    def _on_phase(self, sample: Any) -> None:
        parts = str(sample.key_expr).split("/")
        if len(parts) != 6 or not parts[4].isdigit():
            return
        vehicle, phase = int(parts[4]), parts[5]
        with self._lock:
            if self._is_put(sample):
                self.phases[vehicle] = phase
            elif self.phases.get(vehicle) == phase:
                del self.phases[vehicle]

    def missing(self, expected: set[tuple[str, int]]) -> set[tuple[str, int]]:
        with self._lock:
            return expected - self.ready

    def ready_times(self, expected: set[tuple[str, int]]) -> list[float]:
        """time.monotonic() at which each expected token was first seen (those seen so far)."""
        with self._lock:
            return [t for role_id, t in self._first_ready.items() if role_id in expected]

    def describe(self, expected: set[tuple[str, int]]) -> str:
        with self._lock:
            missing, phases = expected - self.ready, dict(self.phases)
        return describe_missing(missing, phases)

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()


def wait_ready(
    watcher: ReadyWatcher,
    expected: set[tuple[str, int]],
    timeout_s: float,
    stop: threading.Event | None = None,
    on_wait: Callable[[str], None] | None = None,
    report_every_s: float = 5.0,
) -> bool:
    """Block until every expected token is present (True), or timeout / stop (False).

    ``on_wait`` gets the :func:`describe_missing` text every ``report_every_s`` while waiting.
    """
    deadline = time.monotonic() + timeout_s
    next_report = time.monotonic() + report_every_s
    while watcher.missing(expected):
        now = time.monotonic()
        if now >= deadline or (stop is not None and stop.is_set()):
            return False
        if on_wait is not None and now >= next_report:
            on_wait(watcher.describe(expected))
            next_report = now + report_every_s
        time.sleep(0.05)
    return True


class EpochAnnouncer:
    """Publishes the fixed epoch and answers queries for it (the target runs one for the run)."""

    def __init__(self, session: Any, swarm: str, epoch_s: float) -> None:
        self.message = EpochAnnouncement(seq=1, epoch_s=epoch_s, announced_s=time.time())
        self._payload = self.message.to_bytes()
        self._key = keys.epoch(swarm)
        self._publisher = session.declare_publisher(self._key)
        self._queryable = session.declare_queryable(self._key, self._on_query)
        self.publish()

    def _on_query(self, query: Any) -> None:
        query.reply(self._key, self._payload)

    def publish(self) -> None:
        self._publisher.put(self._payload)

    def close(self) -> None:
        self._queryable.undeclare()
        self._publisher.undeclare()


class EpochFollower:
    """Sets a :class:`PendingEpochClock`'s epoch from the announcement (subscription + queries).

    A malformed announcement is dropped and counted in ``rejected``, never raised.
    """

    def __init__(self, session: Any, swarm: str, clock: PendingEpochClock) -> None:
        self.clock = clock
        self.rejected = 0
        self._session = session
        self._key = keys.epoch(swarm)
        self._stop = threading.Event()
        self._subscriber = session.declare_subscriber(self._key, self._on_sample)
        self._thread = threading.Thread(target=self._ask, name="epoch-follower", daemon=True)
        self._thread.start()

    def _take(self, payload: bytes) -> None:
        try:
            msg = EpochAnnouncement.from_bytes(payload, self._key)
        except MessageError as error:
            self.rejected += 1
            log.warning("epoch announcement dropped: %s", error)
            return
        if self.clock.set_epoch(msg.epoch_s):
            log.info("epoch announced: swarm time 0 in %.2f s", msg.epoch_s - time.time())

    def _on_sample(self, sample: Any) -> None:
        self._take(bytes(sample.payload.to_bytes()))

    def _ask(self) -> None:
        while not self.clock.known and not self._stop.is_set():
            try:
                for reply in self._session.get(self._key, timeout=QUERY_PERIOD_S):
                    if reply.ok is not None:
                        self._take(bytes(reply.ok.payload.to_bytes()))
            except Exception as error:  # a closing session ends the thread, never the process
                log.debug("epoch query failed: %s", error)
                return
            self._stop.wait(QUERY_PERIOD_S)

    def close(self) -> None:
        self._stop.set()
        self._subscriber.undeclare()
        self._thread.join(timeout=2.0)
