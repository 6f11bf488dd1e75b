"""The link model: loss, burst loss, delay and jitter applied on receive, per directed link.

Every receiving process owns one :class:`LinkModel`. For each sample it heard it asks
:meth:`LinkModel.decide` whether the sample is dropped or when it becomes visible, and parks it
in a :class:`DelayLine` until then. Pure logic: times are passed in, no clock is read.

Per message on the link sender -> receiver, in this order:

1. Burst loss (Gilbert-Elliott, optional): a two-state Markov chain advanced once per message
   (good -> bad with ``p_good_to_bad``, bad -> good with ``p_bad_to_good``), then a drop with
   probability ``loss_good`` or ``loss_bad`` of the new state. With ``loss_bad = 1`` and
   ``loss_good = 0`` the loss bursts are geometric with mean length ``1 / p_bad_to_good``.
2. Bernoulli loss with probability ``loss``, independent of the chain.
3. Delay: ``deliver_at = max(t_receive, t_base + delay_s + U(0, jitter_s))`` where ``t_base`` is the
   sender's stamp when given (so the configured delay is the total age, real transport included)
   and ``t_receive`` otherwise. Jitter is *uniform on [0, jitter_s]*: bounded, never negative,
   mean ``jitter_s / 2``, standard deviation ``jitter_s / sqrt(12)``.
4. Order: with ``reorder = false`` a link is FIFO, ``deliver_at >= the previous deliver_at``;
   with ``reorder = true`` a late message may be overtaken.

Randomness is drawn from a numpy Generator per link, seeded from ``(seed, sender, receiver)``, four
uniforms per message whatever happens to it, so the decisions on one link depend only on its
own message count, never on other links' traffic or on arrival interleaving.
"""

from __future__ import annotations

import heapq
import itertools
import math
import threading
import zlib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import TYPE_CHECKING, Any, Generic, TypeVar

from cgvf.lazy import numpy_on_first_use
from swarm.fields import ScenarioError, Table, array_of_tables, boolean, id_range, number, string

if TYPE_CHECKING:
    import numpy as np
else:
    np = numpy_on_first_use(globals())

Endpoint = int | str
"""A robot id, or a name such as ``"target"``."""

TARGET = "target"
WILDCARD = "*"
_DRAW_BLOCK = 256  # messages' worth of uniforms drawn at once: one numpy call per 256 messages


@dataclass(frozen=True)
class BurstConfig:
    """Gilbert-Elliott burst loss; probabilities per message."""

    p_good_to_bad: float
    p_bad_to_good: float
    loss_good: float = 0.0
    loss_bad: float = 1.0

    @property
    def fraction_bad(self) -> float:
        """Stationary probability of the bad state."""
        total = self.p_good_to_bad + self.p_bad_to_good
        return self.p_good_to_bad / total if total > 0 else 0.0

    @property
    def expected_loss(self) -> float:
        """Stationary loss probability of the chain alone."""
        bad = self.fraction_bad
        return (1.0 - bad) * self.loss_good + bad * self.loss_bad


@dataclass(frozen=True)
class LinkParams:
    """The resolved behaviour of one directed link."""

    loss: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0
    reorder: bool = False
    burst: BurstConfig | None = None

    @property
    def ideal(self) -> bool:
        """True if the link changes nothing (the fast path: no random draws)."""
        return self.loss == 0.0 and self.delay_s == 0.0 and self.jitter_s == 0.0 and self.burst is None

    @property
    def expected_loss(self) -> float:
        """Stationary loss probability: burst and Bernoulli loss are independent."""
        burst = self.burst.expected_loss if self.burst is not None else 0.0
        return 1.0 - (1.0 - burst) * (1.0 - self.loss)


@dataclass(frozen=True)
class LinkOverride:
    """Settings for the links matching ``sender -> receiver`` (``"*"`` matches any; ``"target"`` the target).

    Fields left as None keep the value from the defaults or earlier overrides.
    """

    sender: Endpoint = WILDCARD
    receiver: Endpoint = WILDCARD
    loss: float | None = None
    delay_s: float | None = None
    jitter_s: float | None = None
    reorder: bool | None = None
    burst: BurstConfig | None = None

    def matches(self, sender: Endpoint, receiver: Endpoint) -> bool:
        return self.sender in (WILDCARD, sender) and self.receiver in (WILDCARD, receiver)


@dataclass(frozen=True)
class LinkConfig:
    """The scenario's ``[link]`` table. Overrides apply in order; a later match wins field by field."""

    loss: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0
    reorder: bool = False
    seed: int = 0
    burst: BurstConfig | None = None
    overrides: tuple[LinkOverride, ...] = ()

    def for_link(self, sender: Endpoint, receiver: Endpoint) -> LinkParams:
        """The parameters of the directed link ``sender -> receiver``."""
        params = LinkParams(self.loss, self.delay_s, self.jitter_s, self.reorder, self.burst)
        for override in self.overrides:
            if override.matches(sender, receiver):
                changes = {k: v for k, v in asdict(override).items()
                           if k not in ("sender", "receiver") and v is not None}
                if override.burst is not None:
                    changes["burst"] = override.burst  # asdict turned it into a dict
                params = replace(params, **changes)
        return params

    def as_dict(self) -> dict[str, Any]:
        """A TOML-friendly mapping that :func:`parse_link_config` reads back to an equal config."""
        out: dict[str, Any] = {"loss": self.loss, "delay_s": self.delay_s, "jitter_s": self.jitter_s,
                               "reorder": self.reorder, "seed": self.seed}
        if self.burst is not None:
            out["burst"] = asdict(self.burst)
        if self.overrides:
            rows = []
            for o in self.overrides:
                row: dict[str, Any] = {"from": o.sender, "to": o.receiver}
                for name in ("loss", "delay_s", "jitter_s", "reorder"):
                    if getattr(o, name) is not None:
                        row[name] = getattr(o, name)
                if o.burst is not None:
                    row["burst"] = asdict(o.burst)
                rows.append(row)
            out["override"] = rows
        return out


# --------------------------------------------------------------------------- parsing


_SETTINGS = ("loss", "delay_s", "jitter_s", "reorder", "burst")
_BURST_KEYS = ("p_good_to_bad", "p_bad_to_good", "loss_good", "loss_bad")


def _burst(raw: Any, where: str) -> BurstConfig:
    table = Table(raw, where)
    burst = BurstConfig(
        p_good_to_bad=number(table.get("p_good_to_bad"), table.name("p_good_to_bad"), ge=0, le=1),
        p_bad_to_good=number(table.get("p_bad_to_good"), table.name("p_bad_to_good"), gt=0, le=1),
        loss_good=number(table.get("loss_good", 0.0), table.name("loss_good"), ge=0, le=1),
        loss_bad=number(table.get("loss_bad", 1.0), table.name("loss_bad"), ge=0, le=1),
    )
    table.finish()
    return burst


def _settings(table: Table, defaults: bool) -> dict[str, Any]:
    """The per-link keys of ``[link]`` (every one, defaults filled) or of an override (those given)."""
    out: dict[str, Any] = {}
    for key, low, high in (("loss", 0.0, 1.0), ("delay_s", 0.0, None), ("jitter_s", 0.0, None)):
        if defaults or table.has(key):
            out[key] = number(table.get(key, 0.0), table.name(key), ge=low, le=high)
    if defaults or table.has("reorder"):
        out["reorder"] = boolean(table.get("reorder", False), table.name("reorder"))
    if table.has("burst"):
        out["burst"] = _burst(table.get("burst"), table.name("burst"))
    return out


def _endpoint(value: Any, name: str, robot_ids: Sequence[int] | None) -> Endpoint:
    if isinstance(value, str):
        return string(value, name, (WILDCARD, TARGET))
    robot = number(value, name, ge=0, integer=True)
    if robot_ids is not None and robot not in robot_ids:
        raise ScenarioError(f"{name}: no robot with id {robot} (robots have ids {id_range(robot_ids)})")
    return int(robot)


def parse_link_config(
    mapping: Mapping[str, Any] | None, where: str = "link", robot_ids: Sequence[int] | None = None
) -> LinkConfig:
    """Build a :class:`LinkConfig` from the scenario's ``[link]`` table (its only reader).

    Parameters
    ----------
    mapping : mapping or None
        ``loss``, ``delay_s`` [s], ``jitter_s`` [s], ``reorder``, ``seed``, optional ``burst`` table
        and ``override`` array of tables (each with ``from``, ``to`` and any of the settings).
        None or empty: ideal links.
    where : str
        The name of the table in error messages.
    robot_ids : sequence of int, optional
        The run's robots; an override naming another robot is an error.

    Raises
    ------
    swarm.fields.ScenarioError
        A ValueError naming the field, e.g. ``link.loss: must be a number >= 0 and <= 1, got 1.5``.
    """
    if mapping is None:
        return LinkConfig()
    table = Table(mapping, where)
    settings = _settings(table, defaults=True)
    seed = number(table.get("seed", 0), table.name("seed"), ge=0, integer=True)
    overrides: list[LinkOverride] = []
    for index, item in enumerate(array_of_tables(table.get("override", []), table.name("override"))):
        entry = Table(item, f"{where}.override[{index}]")
        sender = _endpoint(entry.get("from", WILDCARD), entry.name("from"), robot_ids)
        receiver = _endpoint(entry.get("to", WILDCARD), entry.name("to"), robot_ids)
        overrides.append(LinkOverride(sender, receiver, **_settings(entry, defaults=False)))
        entry.finish(_SETTINGS)
    table.finish(_SETTINGS)
    return LinkConfig(seed=seed, overrides=tuple(overrides), **settings)


# --------------------------------------------------------------------------- the model


@dataclass
class LinkStats:
    """Counters of one directed link. ``delivered`` = scheduled for delivery (received - dropped)."""

    received: int = 0
    dropped_loss: int = 0
    dropped_burst: int = 0
    delivered: int = 0
    delayed: int = 0
    reordered: int = 0

    @property
    def dropped(self) -> int:
        return self.dropped_loss + self.dropped_burst

    def add(self, other: LinkStats) -> None:
        for name in ("received", "dropped_loss", "dropped_burst", "delivered", "delayed", "reordered"):
            setattr(self, name, getattr(self, name) + getattr(other, name))

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


def _endpoint_code(endpoint: Endpoint) -> int:
    # Robot ids are < 2**31; names map above that range so they never collide with a robot.
    if isinstance(endpoint, int):
        return endpoint
    return 2**32 + zlib.crc32(endpoint.encode())


@dataclass
class _Link:
    params: LinkParams
    rng: np.random.Generator | None
    stats: LinkStats = field(default_factory=LinkStats)
    draws: np.ndarray = field(default_factory=lambda: np.empty((0, 4)))
    next_draw: int = 0
    bad: bool = False
    last_deliver_at: float = -math.inf
    ideal: bool = field(init=False)
    """``params.ideal``, read for every message."""

    def __post_init__(self) -> None:
        self.ideal = self.params.ideal

    def uniforms(self) -> tuple[float, float, float, float]:
        if self.next_draw >= len(self.draws):
            assert self.rng is not None
            self.draws = self.rng.random((_DRAW_BLOCK, 4))
            self.next_draw = 0
        row = self.draws[self.next_draw]
        self.next_draw += 1
        return float(row[0]), float(row[1]), float(row[2]), float(row[3])


class LinkModel:
    """The link model of one receiver, for every sender it hears (thread-safe).

    Parameters
    ----------
    config : LinkConfig
    receiver_id : int or str
        This process's endpoint (robot id; the recorder may use a name).
    """

    def __init__(self, config: LinkConfig, receiver_id: Endpoint) -> None:
        self.config = config
        self.receiver_id = receiver_id
        self._links: dict[Endpoint, _Link] = {}
        self._total = LinkStats()  # every link's counters summed as they count: totals() in O(1)
        self._lock = threading.Lock()
        base = LinkParams(config.loss, config.delay_s, config.jitter_s, config.reorder, config.burst)
        self.ideal_fifo = not config.overrides and base.ideal and not base.reorder
        """Every link of this receiver is ideal and FIFO (no loss, delay, jitter, burst or
        reordering, no override): a fate is then the arrival time, or the sender's previous fate
        if that is later, and :meth:`decide_many` finds it from a per-sender tally (``_tally``)
        without the links' objects, with the same fates and counters as the general path (which
        runs with this False; tests/unit/test_link.py holds the two equal)."""
        self._tally: dict[Endpoint, list[Any]] = {}
        """ideal_fifo: per sender [received (= delivered), delayed, the last fate]."""

    def _link(self, sender: Endpoint) -> _Link:
        link = self._links.get(sender)
        if link is None:
            params = self.config.for_link(sender, self.receiver_id)
            rng = None
            if not params.ideal:
                seq = np.random.SeedSequence(
                    [self.config.seed, _endpoint_code(sender), _endpoint_code(self.receiver_id)])
                rng = np.random.default_rng(seq)
            link = self._links[sender] = _Link(params, rng)
        return link

    def decide(self, sender_id: Endpoint, t_receive: float, t_send: float | None = None) -> float | None:
        """Decide the fate of one message from ``sender_id``.

        Parameters
        ----------
        sender_id : int or str
            Robot id of the sender, or ``"target"``.
        t_receive : float
            Swarm time at which the sample arrived [s].
        t_send : float, optional
            The sender's stamp [s]; when given the configured delay is counted from it.

        Returns
        -------
        float or None
            Swarm time at which to deliver it [s], or None if the link dropped it.
        """
        return self.decide_many(((sender_id, t_receive, t_send),))[0]

    def decide_many(
        self, messages: Iterable[tuple[Endpoint, float, float | None]]
    ) -> list[float | None]:
        """:meth:`decide` for each ``(sender_id, t_receive, t_send)`` in turn, under one lock:
        the fates, in order (an agent hands over a tick's worth of states at once)."""
        if self.ideal_fifo:
            return self._decide_ideal_fifo(messages)
        fates: list[float | None] = []
        with self._lock:
            total = self._total
            for sender_id, t_receive, t_send in messages:
                fates.append(self._decide(sender_id, t_receive, t_send, total))
        return fates

    def _decide_ideal_fifo(
        self, messages: Iterable[tuple[Endpoint, float, float | None]]
    ) -> list[float | None]:
        """``_decide`` of an ideal FIFO link, for each message: received and delivered, at its
        arrival or, if that is earlier, at the sender's previous fate (then counted delayed)."""
        fates: list[float | None] = []
        append = fates.append
        delayed = 0
        with self._lock:
            tally = self._tally
            for sender_id, t_receive, _ in messages:
                entry = tally.get(sender_id)
                if entry is None:
                    entry = tally[sender_id] = [0, 0, -math.inf]
                entry[0] += 1
                last = entry[2]
                if t_receive < last:  # FIFO: not before the previous one
                    entry[1] += 1
                    delayed += 1
                    append(last)
                else:  # (a NaN arrival leaves the last fate as it was, as max() does in _decide)
                    if t_receive > last:
                        entry[2] = t_receive
                    append(t_receive)
            total = self._total
            total.received += len(fates)
            total.delivered += len(fates)
            total.delayed += delayed
        return fates

    def _decide(
        self, sender_id: Endpoint, t_receive: float, t_send: float | None, total: LinkStats
    ) -> float | None:
        link = self._link(sender_id)
        stats = link.stats
        stats.received += 1
        total.received += 1
        params = link.params
        if link.ideal:
            deliver_at = t_receive
        else:
            u_chain, u_burst, u_loss, u_jitter = link.uniforms()
            burst = params.burst
            if burst is not None:
                if link.bad:
                    link.bad = u_chain >= burst.p_bad_to_good
                else:
                    link.bad = u_chain < burst.p_good_to_bad
                if u_burst < (burst.loss_bad if link.bad else burst.loss_good):
                    stats.dropped_burst += 1
                    total.dropped_burst += 1
                    return None
            if u_loss < params.loss:
                stats.dropped_loss += 1
                total.dropped_loss += 1
                return None
            base = t_receive if t_send is None else t_send
            deliver_at = max(t_receive, base + params.delay_s + params.jitter_s * u_jitter)
        if deliver_at < link.last_deliver_at:
            if params.reorder:
                stats.reordered += 1
                total.reordered += 1
            else:
                deliver_at = link.last_deliver_at
        link.last_deliver_at = max(link.last_deliver_at, deliver_at)
        stats.delivered += 1
        total.delivered += 1
        if deliver_at > t_receive:
            stats.delayed += 1
            total.delayed += 1
        return deliver_at

    def stats(self) -> dict[Endpoint, LinkStats]:
        """A snapshot of the counters per sender."""
        with self._lock:
            stats = {sender: replace(link.stats) for sender, link in self._links.items()}
            for sender, (received, delayed, _) in self._tally.items():
                stats[sender] = LinkStats(received=received, delivered=received, delayed=delayed)
            return stats

    def totals(self) -> LinkStats:
        """The counters summed over every sender (a copy, kept as they count: an agent asks at
        its diagnostics rate, and summing 99 links' counters each time cost more than its law)."""
        with self._lock:
            return replace(self._total)


T = TypeVar("T")


class DelayLine(Generic[T]):
    """Items waiting for their delivery time; released in delivery order (ties in push order).

    Thread-safe: Zenoh callbacks push, the control loop pops.
    """

    def __init__(self) -> None:
        self._heap: list[tuple[float, int, T]] = []
        self._order = itertools.count()
        self._lock = threading.Lock()

    def push(self, deliver_at: float, item: T) -> None:
        with self._lock:
            heapq.heappush(self._heap, (deliver_at, next(self._order), item))

    def push_many(self, items: Iterable[tuple[float, T]]) -> None:
        """:meth:`push` each ``(deliver_at, item)`` in turn, under one lock."""
        with self._lock:
            heap, order = self._heap, self._order
            for deliver_at, item in items:
                heapq.heappush(heap, (deliver_at, next(order), item))

    def pop_due(self, now: float) -> list[T]:
        """Remove and return every item with ``deliver_at <= now``, earliest first."""
        due: list[T] = []
        with self._lock:
            heap = self._heap
            while heap and heap[0][0] <= now:
                due.append(heapq.heappop(heap)[2])
        return due

    def waiting(self) -> list[tuple[float, T]]:
        """Every ``(deliver_at, item)`` not released yet, in release order."""
        with self._lock:
            return [(at, item) for at, _, item in sorted(self._heap, key=lambda row: row[:2])]

    def next_due(self) -> float | None:
        """The earliest pending delivery time, or None."""
        with self._lock:
            return self._heap[0][0] if self._heap else None

    def __len__(self) -> int:
        with self._lock:
            return len(self._heap)
