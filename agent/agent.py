"""One robot of the swarm: neighbours' Omega in, its own Omega and a velocity command out.

The control loop runs at its own rate (default 50 Hz) with a random phase, so that robots do
not publish in lockstep (``../shared/NETWORKED-LAW.md``: lockstep publication lets a converged
formation drift apart). Samples wait in Zenoh rings; the loop drains them (decode, validate,
pass through the link model, park in a delay line), takes what is due, forms N_i(t), integrates
its own Omega with ``cgvf.networked.advance`` (sub-steps, safety rule, speed promises), and
publishes its state, its velocity command, its estimate of Omega* and diagnostics.

Neighbours not heard for ``neighbour_timeout_s`` leave N_i(t) (the law) explicitly (and
logged) but stay obstacles of the safety rule however long they are silent; a robot not heard
yet is an obstacle where the late-start convention puts it. Only a robot whose liveliness token
disappears is forgotten. A robot that starts acting late, or restarts, joins through
``cgvf.networked.join_point`` (``Agent.step``); docs/NETWORKED.md has the proofs.
"""

from __future__ import annotations

import logging
import math
import os
import random
import resource
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from itertools import chain
from typing import TYPE_CHECKING, Any

from agent.neighbourhood import CellScheme, CellSubscriptions, take_samples
from cgvf.estimator import build_graph, delayed_estimator_rate
from cgvf.law import LawParams, lag_compensated_velocity_one, target_rate_floats
from cgvf.lazy import numpy_imported, numpy_on_first_use
from cgvf.networked import (
    LawFloats,
    Neighbour,
    NeighbourView,
    SafetyConfig,
    SpeedPromises,
    advance_one_floats,
    coast_one_floats,
    core_name as networked_core,
    join_point,
    unheard_view,
)
from cgvf.surfaces import Surface
from cgvf.types import FloatArray
from swarm import messages as wire
from swarm.barrier import EpochFollower
from swarm.clock import UNKNOWN_EPOCH_S, Clock, PendingEpochClock
from swarm.clock_sync import (
    PEER_RATE_BOUND,
    TARGET_CLOCK_WAIT_S,
    ClockBounds,
    ClockPinger,
    ClockServer,
    OffsetEstimator,
    TargetClockFollower,
)
from swarm.link import TARGET, DelayLine, LinkModel
from swarm.mavlink_config import MAX_COMMAND_LAG_S
from swarm.scenario import Scenario, build_link_config, build_surface, initial_rows, one_robot_law

if TYPE_CHECKING:
    import numpy as np
else:
    np = numpy_on_first_use(globals())

log = logging.getLogger("cgvf.agent")
TOKEN_LOSS_GRACE_S = 0.25
"""How long a lost token waits for the session to notice that the router is gone (see run())."""

MAX_CATCH_UP_PERIODS = 3
"""A tick integrates at most this many control periods; time missed beyond is coasted."""
OUTBOX_SIZE = 2000  # diagnostics waiting for a congested router: 100 s at 20 Hz
OUTBOX_DRAIN_S = 1.0  # the publisher's longest sleep; the loop wakes it after each tick that queued
"""The diagnostics publisher sends what is queued this often [s] (the recorder dates them by their stamps)."""
STATE_RING_SIZE = 4096
END_LINGER_S = 1.0
"""After its last tick an agent keeps its liveliness tokens until ``duration + END_LINGER_S``: a
neighbour whose last ticks run late (a loaded machine) would otherwise see the token vanish and
forget it (and its estimate) within its final ticks -- a jump of its law in the run's last recorded
samples, read as a rate spike by the report."""
"""Neighbours' RobotStates wait in a Zenoh ring buffer between ticks (21 neighbours at 25 Hz fill
it in 8 s; a tick that late has coasted anyway). The loop drains it, so no Python thread wakes
per message (what that costs: bench/README.md, "Scale")."""
QUEUED_RING_SIZE = 64
"""Target, estimate and pose samples kept between two ticks (the target at 20 Hz fills it in 3 s)."""


@dataclass(frozen=True)
class AgentConfig:
    """Everything one agent needs, resolved from the scenario and the command line.

    Parameters
    ----------
    robot_id : this robot's id (one of ``scenario.robots.ids``).
    scenario : the resolved scenario.
    duration_s : stop at this swarm time [s].
    vehicles : ``ideal`` (the agent integrates x' = u itself) or ``mavlink`` (x from the bridge).
    control_rate_hz, publish_rate_hz : loop and state-publication rates [Hz].
    neighbour_timeout_s : a neighbour not heard for this long leaves N_i(t) (the law) [s]; the
        safety rule keeps avoiding it, with a growing uncertainty, until its liveliness token
        disappears, however long it is silent.
    safety : the integrator's sub-step and safety rule.
    diagnostics_rate_hz : rate of the Diagnostics for the recorder [Hz]; the recorder
        interpolates them onto the run's grid. Their ``omega_rate`` is the rate the robot actually
        moved at over the last tick (Definition 1's dOmega_i/dt), not the law's instantaneous
        demand, which under stale neighbour information jitters with the barrier's stiffness.
    pose_timeout_s : in mavlink mode, how old the vehicle's pose may be before the agent holds
        its command at zero and stops extrapolating the pose (x stays the last measured one) [s].
    join_listen_s : a robot whose first tick comes later than the promise window (a late start,
        a restart) listens this long, publishing nothing, before it picks where to enter
        (``cgvf.networked.join_point``) [s]; 0: twice the neighbour timeout.
    vehicle_lag_s : in mavlink mode, the vehicles' velocity time constant tau the command
        compensates [s] (0: none). The command is what the law asks for half a control period
        ahead (the vehicle holds it for a period), plus tau times its rate of change, both taken
        along the surface at the target's rate: u + [v(T/2) - v(0)] + tau v'(T/2),
        v(s) = F(Omega + s dOmega*/dt) dOmega*/dt. That inverts a first-order lag exactly for the
        surface-following part of u, without differentiating noisy measurements. Without it the
        paper's torus at ~8 m/s leaves ~0.8 m of |phi| for tau = 0.1 s (docs/NETWORKED.md,
        "Vehicles that lag"). The bridge compensates the transport (bridge.bridge.VehicleLinkConfig).
    """

    robot_id: int
    scenario: Scenario
    duration_s: float
    vehicles: str = "ideal"
    control_rate_hz: float = 50.0
    publish_rate_hz: float = 50.0
    neighbour_timeout_s: float = 0.5
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    diagnostics_rate_hz: float = 10.0
    pose_timeout_s: float = 1.0
    phase_seed: int | None = None
    tick_phase: str = "aligned"
    """``[swarm] tick_phase``: ``aligned``, ticks at k / control_rate_hz on the swarm clock;
    ``random``, at a phase drawn from ``phase_seed`` (or the pid)."""
    vehicle_lag_s: float = 0.0
    join_listen_s: float = 0.0
    vehicle_delay_s: float = 0.0
    """In mavlink mode, the vehicles' dead time the command also compensates [s] (see
    cgvf.law.lag_compensated_velocity; swarm.mavlink_config ``command_delay_s``)."""
    measure_clocks: bool = True
    """Measure the peers' clock offsets (swarm.clock_sync.ClockPinger). False when every peer runs
    on this machine and shares its clock (``cgvf up`` without ``--hosts``): there is nothing to
    measure, and the configured ``[swarm] clock_offset_bound_s`` still applies to every age.
    This agent answers its peers' queries either way."""

    def __post_init__(self) -> None:
        if self.robot_id not in self.scenario.robots.ids:
            raise ValueError(
                f"--id: robot {self.robot_id} is not in the scenario (ids {self.scenario.robots.ids})"
            )
        if self.vehicles not in ("ideal", "mavlink"):
            raise ValueError(f"--vehicles: must be ideal or mavlink, got {self.vehicles!r}")
        for name in ("vehicle_lag_s", "vehicle_delay_s"):  # real copters lag seconds (issue 10)
            value = getattr(self, name)
            if not (math.isfinite(value) and 0 <= value <= MAX_COMMAND_LAG_S):
                raise ValueError(f"{name}: must be in [0, {MAX_COMMAND_LAG_S:g}] s, got {value!r}")
        positive = ("control_rate_hz", "publish_rate_hz", "neighbour_timeout_s", "duration_s")
        positive += ("pose_timeout_s",)
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be a finite number > 0, got {value!r}")
        if not (math.isfinite(self.join_listen_s) and self.join_listen_s >= 0):
            raise ValueError(f"join_listen_s: must be a finite number >= 0, got {self.join_listen_s!r}")
        swarm = self.scenario.swarm
        slow_hz = swarm.neighbourhood_slow_rate_hz
        slow_period_s = 1.0 / slow_hz if slow_hz > 0 else 0.0
        if swarm.neighbourhood_cell_rad > 0 and slow_period_s >= self.neighbour_timeout_s:
            # every robot must be heard within the promise window (docs/NETWORKED.md section 5)
            raise ValueError(
                "--neighbour-timeout-s: must be > the slow period 1 / swarm.neighbourhood_slow_rate_hz"
                f" ({slow_period_s:g} s), got {self.neighbour_timeout_s!r}"
            )


_Heard = tuple[int, float, tuple[float, float], float]
"""A RobotState as the delay line holds it: ``(robot_id, t_send, omega_rad, speed_bound_rad_s)``."""


@dataclass
class _Neighbour:
    """What is known of one neighbour; updated in place as its states arrive."""

    omega: tuple[float, float]
    t_sent: float
    speed_bound: float
    speed_bound_before: float
    row: Neighbour | None = None
    """The safety rule's row for it (``cgvf.networked.Neighbour``: the stamp on this agent's clock
    and the clock error), built at most once per state heard and clock correction
    (``Agent._row``); None once either changes."""


_NONE_GONE: frozenset[int] = frozenset()


@dataclass
class AgentCounters:
    """Cumulative counters, reported in Diagnostics and ProcessStats."""

    ticks: int = 0
    missed_deadlines: int = 0
    messages_rx: int = 0
    messages_tx: int = 0
    neighbours_dropped: int = 0
    limited_substeps: int = 0
    coasted_s: float = 0.0
    diagnostics_dropped: int = 0  # Diagnostics and ProcessStats not queued: the outbox was full
    diagnostics_queued: int = 0  # ... and queued for the publisher thread
    diagnostics_sent: int = 0  # ... and put by it (a BLOCK put waits while the router is congested)
    stale_pose_ticks: int = 0
    commands_unwatched: int = 0  # an ideal vehicle's commands not sent: no subscriber matched
    joined_at_s: float | None = None
    states_duplicate: int = 0  # slow-key copies of states heard on their cell key (or the reverse)
    states_delivered: int = 0  # RobotState samples the transport handed over (duplicates included)
    clock_warnings: int = 0
    # the control loop's own thread CPU time by part [s] (time.thread_time): where a tick's cost
    # goes in a running process, reported in the exit line (bench/bench_scale.py reads it)
    loop_receive_s: float = 0.0
    loop_step_s: float = 0.0
    loop_other_s: float = 0.0


def _flat_floats(value: Any) -> list[float]:
    """An array of any shape, or a (nested) sequence, as a flat list of floats."""
    if hasattr(value, "dtype"):  # a numpy array: numpy is imported already
        return np.asarray(value, dtype=float).reshape(-1).tolist()
    out: list[float] = []
    for item in value:
        if isinstance(item, (int, float)):
            out.append(float(item))
        else:
            out.extend(_flat_floats(item))
    return out


class Agent:
    """The robot's state and its handling of messages; ``step`` is one control tick.

    Pure with respect to time and transport: ``step(t)`` takes the swarm time, the ``on_*``
    methods take raw payloads, and publishing goes through the ``publish`` callable
    ``(key, payload) -> None``. ``run()`` wires it to Zenoh and a clock.
    """

    def __init__(self, cfg: AgentConfig, publish: Callable[[str, bytes], None]) -> None:
        self.cfg = cfg
        self.publish = publish
        scenario = cfg.scenario
        self.swarm = scenario.swarm.id
        self.surface: Surface = build_surface(scenario)
        self.n = self.surface.n
        ids = list(scenario.robots.ids)
        self.index = ids.index(cfg.robot_id)
        # Everything below is floats: an agent of the paper's case imports no numpy (cgvf.lazy).
        x0, omega0 = initial_rows(scenario)
        # The robot's own state in floats (``x``, ``omega``, ``omega_hat`` give it as (1, n) / (1, 2)
        # / (2,) arrays, built on each read): the tick runs on floats, no array is built.
        self._x: tuple[float, ...] = x0[self.index]
        self._omega: tuple[float, float] = omega0[self.index]
        # law parameters of this robot alone (per-robot gains select the row); ``params`` gives
        # them as ``LawParams`` to the array path of a late join
        self.law_row = one_robot_law(scenario, self.index)
        self.gains = self.law_row.gains
        self._params: LawParams | None = None
        self.drift_floats: tuple[float, float] = target_rate_floats(self.n, self.law_row.m)
        # target: heard directly, or estimated (Remark 2) over the estimator graph
        heard_by = scenario.target.heard_by
        self.hears_target = heard_by == "all" or cfg.robot_id in heard_by
        target0 = (float(scenario.target.omega0[0]), float(scenario.target.omega0[1]))
        # the last target state heard: (Omega*, its stamp, dOmega*/dt), in floats
        self.target: tuple[tuple[float, float], float, tuple[float, float]] = (
            target0, 0.0, self.drift_floats
        )
        self._hat: tuple[float, float] = target0
        self.uses_estimator = heard_by != "all"
        self.estimator_neighbours: list[int] = []  # whose estimates this robot hears, if any
        if self.uses_estimator:
            adjacency = build_graph(scenario.estimator.graph, len(ids))
            self.estimator_neighbours = [ids[j] for j in np.nonzero(adjacency[self.index])[0]]
        self.estimator_gain = scenario.estimator.gain
        self.estimates: dict[int, tuple[FloatArray, float]] = {}
        # reception
        self.link = LinkModel(build_link_config(scenario), cfg.robot_id)
        self.inbox: DelayLine[Any] = DelayLine()
        # With an ideal FIFO link model (``LinkModel.ideal_fifo``) a batch's RobotStates wait here,
        # (fates, items) in the order heard, not in the delay line: a FIFO link's fates never go
        # down, so the line would release each sender's states in this order too, and across
        # senders the order changes nothing (_take_inbox); once every one is due (the tick after
        # the drain) they are taken in one pass. Else they join the line (_take_inbox).
        # Only the loop's thread (run() drains the rings and ticks in it) touches them.
        self._direct_fates: list[float | None] = []
        self._direct_items: list[_Heard] = []
        self._direct_due = -math.inf  # the latest fate waiting in _direct_*
        self.rejects = wire.RejectCounter()
        self.guard = wire.SequenceGuard()  # RobotState by robot id, TargetState as "target"
        self.fast_receive = True
        """False: every RobotState through ``wire.decode_or_count`` (the reference the tests
        hold ``on_robot_states``' shortcut to)."""
        # states keyed by cell (agent/neighbourhood.py): None = all-to-all on keys.omega
        side = scenario.swarm.neighbourhood_cell_rad
        self.cells = None if side <= 0 else CellScheme(
            self.swarm, cfg.robot_id, side, self.law_row.sensing_radius,
            scenario.swarm.neighbourhood_slow_rate_hz,
        )
        self.estimate_guard = wire.SequenceGuard()
        self.pose_guard = wire.SequenceGuard()
        # Everyone starts where the scenario says, moving with the drift until it acts,
        # promising the floor speed (``unheard_view``): so a robot not heard yet is still known,
        # and avoided, from t = 0 until it is heard, however late that is.
        self.omega0_of: dict[int, tuple[float, float]] = dict(zip(ids, omega0, strict=True))
        self.neighbours: dict[int, _Neighbour] = {
            robot: self._unheard(robot) for robot in ids if robot != cfg.robot_id
        }
        self.in_law: set[int] = set(self.neighbours)
        # _drop_stale's pass over every known robot (_sort_law) changes nothing until an in-law
        # robot may have timed out (stale_check_at), a robot outside the law is heard or a token
        # comes back (law_may_grow), a token goes, or a clock correction changes (rows_generation)
        self.stale_check_at = -math.inf
        self.law_may_grow = True
        self.rows_generation = 0
        self.gone: set[int] = set()
        self.alive: set[int] = set()  # robots whose token this process has seen (and not lost)
        self.returned: set[int] = set()  # tokens that reappeared, handled at the next tick
        self.heard: set[int] = set()  # robots this process has received a state from
        self.joining_since: float | None = None
        self.last_join_log = -math.inf
        self.pose_stale = False
        self.pose: tuple[tuple[float, ...], tuple[float, ...], float] | None = None  # position, velocity, stamp
        # own bookkeeping
        self.promises = SpeedPromises(
            cfg.neighbour_timeout_s, cfg.safety.promise_floor, cfg.safety.max_relative_speed
        )
        self.wanted_speed = 0.0
        self.actual_speed = 0.0
        self.actual_rate: tuple[float, float] = (0.0, 0.0)
        self.t_last: float | None = None
        # publications are due once per slot of their period on the tick schedule (slot k:
        # [k / rate, (k + 1) / rate)), so agents whose ticks are aligned publish in the same ticks
        self.last_publish_slot: int | None = None
        self.last_diagnostics_slot: int | None = None
        self.final_tick = False  # set by the loop for the run's last tick: diagnostics go out
        self.seq: dict[str, int] = {}
        self._send_keys: dict[type, str] = {}
        self._state_key = wire.keys.omega(self.swarm, cfg.robot_id)
        self._command_key = wire.keys.cmd(self.swarm, cfg.robot_id)
        # An ideal vehicle's command is for inspection only: run() keeps this true only while some
        # subscriber matches the command key (Zenoh's matching status), since an unheard put still
        # costs the tick a call into Zenoh. A MAVLink agent's command always goes out.
        self.command_watched = True
        # _drop_stale's shortcut for a tick with nothing to drop (off: every tick runs the whole
        # pass, which tests/unit/test_agent_law_set.py holds the shortcut to)
        self.skip_idle_drop = True
        self.counters = AgentCounters()
        self.law: LawFloats | None = None
        self._lock = threading.Lock()
        # neighbours' clocks (swarm.clock_sync): their stamps are corrected by the measured offset
        # and aged with its error bound; run() feeds the estimator from a pinger thread
        self.clock_offsets = OffsetEstimator(rate_bound=PEER_RATE_BOUND)
        self.clock_bounds = ClockBounds(
            self.clock_offsets, scenario.swarm.clock_offset_bound_s, scenario.swarm.max_clock_offset_s,
            cfg.robot_id,
        )  # fmt: skip
        self.clock_ahead_s = 0.0  # the largest any neighbour's clock may be ahead of ours
        # how far this agent's clock may be from the target's (run() sets it to the disciplined
        # clock's reference_bound_s; None: not measured, the configured bound applies)
        self.target_clock_bound: Callable[[], float | None] = lambda: None

    @property
    def params(self) -> LawParams:
        """This robot's law parameters as ``LawParams`` (k (1, n), c (1,)), for the array paths
        (a late join); the tick reads ``law_row``, the same values in floats."""
        params = self._params
        if params is None:
            params = self._params = self.law_row.law_params()
        return params

    @property
    def drift(self) -> FloatArray:
        """dOmega*/dt as a (2,) array (``drift_floats`` in the tick)."""
        return np.array(self.drift_floats)

    @property
    def omega(self) -> FloatArray:
        """This robot's Omega as a (1, 2) array (the tick keeps it as floats, ``_omega``)."""
        return np.array([self._omega])

    @omega.setter
    def omega(self, value: FloatArray | Sequence[float]) -> None:
        w1, w2 = _flat_floats(value)
        self._omega = (w1, w2)

    @property
    def x(self) -> FloatArray:
        """This robot's position as a (1, n) array [m] (floats in the tick, ``_x``)."""
        return np.array([self._x])

    @x.setter
    def x(self, value: FloatArray | Sequence[float]) -> None:
        self._x = tuple(_flat_floats(value))

    @property
    def omega_hat(self) -> FloatArray:
        """This robot's estimate of Omega* as a (2,) array (floats in the tick, ``_hat``)."""
        return np.array(self._hat)

    @omega_hat.setter
    def omega_hat(self, value: FloatArray | Sequence[float]) -> None:
        h1, h2 = _flat_floats(value)
        self._hat = (h1, h2)

    def _unheard(self, robot_id: int) -> _Neighbour:
        """The late-start convention's entry for a robot not heard (``unheard_view``)."""
        floor = self.cfg.safety.promise_floor
        return _Neighbour(self.omega0_of[robot_id], 0.0, floor, floor)

    # ------------------------------------------------------------------ receiving (Zenoh threads)

    def on_robot_state(
        self, payload: bytes, key: str, t_receive: float, arrived_after: float | None = None
    ) -> None:
        """A neighbour's RobotState, received by ``t_receive``: :meth:`on_robot_states` of one."""
        self.on_robot_states(((payload, key),), t_receive, arrived_after)

    def on_robot_states(
        self,
        samples: Iterable[tuple[bytes, str]],
        t_receive: float,
        arrived_after: float | None = None,
    ) -> None:
        """Neighbours' RobotStates ``(payload, key)``, in the order heard, received by
        ``t_receive``; drained from a queue, they arrived after ``arrived_after`` (the previous
        drain), and a send time is then the best estimate of its arrival (loopback transport is
        ~ms), which the link model's delay starts from. The slow-key copy of a state heard on
        its cell key (or the reverse) is dropped and counted in ``states_duplicate``, not as a
        reject.

        Each state is judged in turn exactly as alone: decoded and checked, its sequence
        judged, then the link model's fate and the delay line. A well-formed state on a known
        key is read by ``wire.take_robot_states`` (all-to-all) or ``wire.robot_state_fields``
        (with the cells), with no message object; anything else, and every state with
        ``fast_receive`` off, by ``wire.decode_or_count``, which counts the reject's reason.
        The link model and the delay line take the batch under one lock each.
        """
        # "from the future" judged on the sender's clock: ours plus the most any clock is ahead.
        # Before the epoch every robot announces its initial state stamped t = 0 (publish_initial):
        # valid at the epoch, not sent from the future, so it is judged against t >= 0.
        t_check = max(t_receive, 0.0) + self.clock_ahead_s
        future = wire.future_limit(t_check)
        fields = wire.robot_state_fields if self.fast_receive else None
        cells, guard, counters, own = self.cells, self.guard, self.counters, self.cfg.robot_id
        # all-to-all, the plain states are taken in runs (wire.take_robot_states, compiled where
        # built); the loop below judges the one that ended a run, and every state with the cells
        take = wire.take_robot_states if fields is not None and cells is None else None
        samples = samples if isinstance(samples, (list, tuple)) else list(samples)
        heard: list[tuple[Any, float, float | None]] = []  # (sender, t_receive, t_send)
        items: list[_Heard] = []
        i, n = 0, len(samples)
        while i < n:
            if take is not None:
                i = take(samples, i, guard, own, future, t_receive, arrived_after, heard, items)  # type: ignore[arg-type]
                if i >= n:
                    break
            payload, key = samples[i]
            i += 1
            if cells is not None:
                slow = wire.keys.is_omega_slow(key)
                if cells.duplicate(payload, slow):
                    counters.states_duplicate += 1
                    continue
            else:
                slow = False
            state = None if fields is None or slow else fields(payload, key)
            if state is None or state[2] > future:
                msg = self._decode_slow_copy(payload, key, t_check) if slow else wire.decode_or_count(
                    wire.RobotState, payload, key, self.rejects, guard, t_check
                )  # fmt: skip
                if msg is None:
                    continue
                robot_id, t_send = msg.robot_id, msg.t_send
                item = (robot_id, t_send, msg.omega_rad, msg.speed_bound_rad_s)
            else:
                robot_id, seq, t_send, omega, bound = state
                reason = guard.check(robot_id, seq)
                if reason is not None:
                    self.rejects.count(reason)
                    continue
                item = (robot_id, t_send, omega, bound)
            if robot_id == own:
                continue
            t_arrived = t_receive if arrived_after is None else min(max(t_send, arrived_after), t_receive)
            heard.append((robot_id, t_arrived, t_send))
            items.append(item)
        if not heard:
            return
        counters.messages_rx += len(heard)
        fates = self.link.decide_many(heard)
        if self.link.ideal_fifo:  # every fate a time, none dropped: see _direct_items
            self._direct_fates += fates
            self._direct_items += items
            latest = max(fates)  # type: ignore[type-var]
            if latest > self._direct_due:
                self._direct_due = latest  # type: ignore[assignment]
            return
        self.inbox.push_many([(at, item) for at, item in zip(fates, items, strict=True) if at is not None])

    def _decode_slow_copy(self, payload: bytes, key: str, t_check: float) -> wire.RobotState | None:
        """A state heard on the slow key (not the other key's copy): a slow copy the sender's
        newer cell states overtook (its own cell copy lost) is a duplicate, not a reject."""
        msg = wire.decode_or_count(wire.RobotState, payload, key, self.rejects, None, t_check)
        if msg is None:
            return None
        last = self.guard.last(msg.robot_id)
        if last is not None and (last - msg.seq) % 2**32 <= wire.REORDER_WINDOW:
            self.counters.states_duplicate += 1
            return None
        reason = self.guard.check(msg.robot_id, msg.seq)
        if reason is not None:
            self.rejects.count(reason)
            return None
        return msg

    def on_target_state(
        self, payload: bytes, key: str, t_receive: float, arrived_after: float | None = None
    ) -> None:
        """The target's state; ``arrived_after`` as in :meth:`on_robot_state`.

        Its stamps are on the target's clock, which this agent's clock is disciplined to: they
        are taken as they are, and "from the future" is judged with the bound of what is left
        (before the epoch the target's state is stamped t = 0, valid at the epoch)."""
        if not self.hears_target:
            return
        t_check = max(t_receive, 0.0) + self.target_clock_error_s()
        msg = wire.decode_or_count(wire.TargetState, payload, key, self.rejects, self.guard, t_check)
        if msg is None:
            return
        self.counters.messages_rx += 1
        if arrived_after is not None:
            t_receive = min(max(msg.t_send, arrived_after), t_receive)
        deliver_at = self.link.decide(TARGET, t_receive, msg.t_send)
        if deliver_at is not None:
            self.inbox.push(deliver_at, msg)

    def on_estimate(
        self, payload: bytes, key: str, t_receive: float, arrived_after: float | None = None
    ) -> None:
        """A neighbour's estimate of Omega*; ``arrived_after`` as in :meth:`on_robot_state`.

        Its stamp is corrected by the sender's measured clock offset, as a neighbour's state is
        (``swarm.clock_sync.ClockBounds``): the estimator and the timeout then age it on this
        agent's clock, and the timeout adds the error left (:meth:`_drop_stale`)."""
        t_check = max(t_receive, 0.0) + self.clock_ahead_s
        msg = wire.decode_or_count(
            wire.EstimateState, payload, key, self.rejects, self.estimate_guard, t_check
        )
        if msg is None or msg.robot_id not in self.estimator_neighbours:
            return
        offset_s = self.clock_bounds.correction(msg.robot_id)[0]
        if offset_s:
            msg = wire.EstimateState(msg.robot_id, msg.seq, msg.t_send - offset_s, msg.omega_hat_rad)
        self.counters.messages_rx += 1
        if arrived_after is not None:
            t_receive = min(max(msg.t_send, arrived_after), t_receive)
        deliver_at = self.link.decide(msg.robot_id, t_receive, msg.t_send)
        if deliver_at is not None:
            self.inbox.push(deliver_at, msg)

    def on_pose(self, payload: bytes, key: str, t_receive: float, arrived_after: float | None = None) -> None:
        """The vehicle's pose (mavlink); its own ``t_send`` dates it, so ``arrived_after`` is unused."""
        msg = wire.decode_or_count(wire.VehiclePose, payload, key, self.rejects, self.pose_guard, t_receive)
        if msg is None or msg.robot_id != self.cfg.robot_id:
            return
        self.counters.messages_rx += 1
        with self._lock:
            if self.pose is None or msg.t_send >= self.pose[2]:
                self.pose = (msg.pos_enu_m[: self.n], msg.vel_enu_m_s[: self.n], msg.t_send)

    def on_liveliness(self, robot_id: int, alive: bool) -> None:
        """A robot's token appeared (it (re)started: accept its sequence from 0) or vanished."""
        if robot_id == self.cfg.robot_id:
            return
        with self._lock:
            if alive:
                if robot_id in self.gone:
                    self.returned.add(robot_id)
                self.gone.discard(robot_id)
                self.alive.add(robot_id)
                self.guard.reset(robot_id)
                self.estimate_guard.reset(robot_id)
            else:
                self.gone.add(robot_id)
                self.alive.discard(robot_id)
                self.returned.discard(robot_id)

    # ------------------------------------------------------------------ the control tick

    def pending(self) -> list[tuple[float, Any]]:
        """What waits for delivery, ``(deliver_at, message)``, earliest first (ties in the order
        heard): the delay line's and the ideal FIFO's (``_direct_items``) together."""
        direct = list(zip(self._direct_fates, self._direct_items, strict=True))
        return sorted(self.inbox.waiting() + direct, key=lambda row: row[0])  # type: ignore[arg-type, return-value]

    def _take_inbox(self, t: float) -> None:
        if self.gone:
            with self._lock:
                gone: set[int] | frozenset[int] = set(self.gone)
        else:
            gone = _NONE_GONE
        neighbours, heard, in_law = self.neighbours, self.heard, self.in_law
        direct = self._direct_items
        if direct:
            self._direct_items, fates, self._direct_fates = [], self._direct_fates, []
            if self._direct_due > t:  # not every one due (a test, or a last tick cut short): the line decides
                self.inbox.push_many(zip(fates, direct))  # type: ignore[arg-type]
                direct = []
            self._direct_due = -math.inf
        # the line's first: a state of a sender that it holds was heard before any in direct
        for msg in chain(self.inbox.pop_due(t), direct):
            if type(msg) is tuple:  # a RobotState as _Heard
                robot_id, t_send, omega, bound = msg
                if robot_id in gone:  # late copies of a robot forgotten: not brought back
                    continue
                heard.add(robot_id)
                old = neighbours.get(robot_id)
                if old is None:
                    neighbours[robot_id] = _Neighbour(omega, t_send, bound, bound)
                    self.law_may_grow = True
                elif t_send >= old.t_sent:  # in place: no object per message
                    old.speed_bound_before = old.speed_bound if old.speed_bound > bound else bound
                    old.omega, old.t_sent, old.speed_bound = omega, t_send, bound
                    old.row = None
                    if robot_id not in in_law:
                        self.law_may_grow = True
            elif isinstance(msg, wire.TargetState):
                if msg.t_send >= self.target[1]:
                    (o1, o2), (r1, r2) = msg.omega_rad, msg.omega_rate_rad_s
                    self.target = ((o1, o2), msg.t_send, (r1, r2))
            elif isinstance(msg, wire.EstimateState):
                old_estimate = self.estimates.get(msg.robot_id)
                if old_estimate is None or msg.t_send >= old_estimate[1]:
                    self.estimates[msg.robot_id] = (np.array(msg.omega_hat_rad), msg.t_send)

    def _drop_stale(self, t: float) -> None:
        """Forget robots whose token is gone (only those: a silent robot is still an obstacle),
        bring back the ones whose token reappeared as never heard, and keep N_i(t) to the
        robots heard within the neighbour timeout."""
        if (
            self.skip_idle_drop
            and not self.gone
            and not self.returned
            and not self.estimates
            and not self.law_may_grow
            and t < self.stale_check_at
            and self.clock_bounds.generation == self.rows_generation
        ):
            # The common tick: no token gone or back, no estimate to age, no correction changed
            # and no in-law robot old enough to leave; the pass below would change nothing. (The
            # sets are read without the lock: a token event just after is handled next tick, as
            # if it had come then.)
            return
        timeout = self.cfg.neighbour_timeout_s
        with self._lock:
            gone = set(self.gone)
            returned, self.returned = self.returned, set()
        self._check_rows()
        me = self.cfg.robot_id
        for robot_id in sorted(returned - gone):
            if robot_id not in self.neighbours:
                # it restarted somewhere unknown: avoided as never heard (a ball growing at the
                # ceiling speed since t = 0) until its first message, which it sends from a point
                # inside that ball (join_point)
                log.warning("robot %d: robot %d is back: avoided as never heard until heard", me, robot_id)
                self.neighbours[robot_id] = self._unheard(robot_id)
                self.heard.discard(robot_id)
                self.law_may_grow = True
        neighbours = self.neighbours
        if (
            t >= self.stale_check_at
            or self.law_may_grow
            or any(robot_id in neighbours for robot_id in gone)
        ):
            self._sort_law(t, gone, timeout)
        correction = self.clock_bounds.correction
        for robot_id in list(self.estimates):
            # stamps corrected on receipt (on_estimate); dropped once it may be older than the timeout
            if robot_id in gone or t - self.estimates[robot_id][1] + correction(robot_id)[1] > timeout:
                del self.estimates[robot_id]

    def _sort_law(self, t: float, gone: set[int], timeout: float) -> None:
        """``_drop_stale``'s pass over every known robot: N_i(t) by age, the gone forgotten; and
        the earliest time an in-law robot may leave, before which the pass is skipped."""
        me = self.cfg.robot_id
        row = self._row
        for robot_id in list(self.neighbours):
            age = t - row(robot_id, self.neighbours[robot_id])[2]
            if robot_id in gone:
                log.warning("robot %d: forgetting robot %d (its liveliness token is gone)", me, robot_id)
                del self.neighbours[robot_id]
                self.in_law.discard(robot_id)
                self.heard.discard(robot_id)
                self.counters.neighbours_dropped += 1
            elif age > timeout and robot_id in self.in_law:
                log.warning(
                    "robot %d: dropping robot %d from N_i(t): not heard for %.2f s "
                    "(still avoided by the safety rule)",
                    me,
                    robot_id,
                    age,
                )
                self.in_law.discard(robot_id)
            elif age <= timeout and robot_id not in self.in_law:
                log.info("robot %d: robot %d heard again", me, robot_id)
                self.in_law.add(robot_id)
        self.law_may_grow = False
        # an in-law robot leaves when its age passes the timeout, at the earliest at this time
        # (its stamp only grows until then); a microsecond early, so that rounding in the sum
        # never lets the pass run after the tick that the age test above would drop it at
        stamps = [row(robot_id, self.neighbours[robot_id])[2] for robot_id in self.in_law]
        self.stale_check_at = min(stamps) + timeout - 1e-6 if stamps else math.inf

    def _row(self, robot_id: int, v: _Neighbour) -> Neighbour:
        """``v``'s row for the safety rule (``_Neighbour.row``), built if it changed."""
        row = v.row
        if row is None:
            offset_s, error_s = self.clock_bounds.correction(robot_id)
            w1, w2 = v.omega
            row = v.row = (w1, w2, v.t_sent - offset_s, v.speed_bound, v.speed_bound_before, error_s)
        return row

    def _check_rows(self) -> None:
        """Forget every cached row (and sort the law again) once a clock correction changed."""
        generation = self.clock_bounds.generation
        if generation != self.rows_generation:
            self.rows_generation = generation
            for v in self.neighbours.values():
                v.row = None
            self.law_may_grow = True

    def _view(self, only: list[int] | None = None) -> NeighbourView:
        chosen = list(self.neighbours) if only is None else only
        if not chosen:
            return NeighbourView.empty()
        ids = np.array(chosen, dtype=np.intp)
        values = [self.neighbours[robot_id] for robot_id in chosen]
        clocks = np.array([self.clock_bounds.correction(robot_id) for robot_id in chosen]).reshape(-1, 2)
        return NeighbourView(
            rows=np.zeros(len(ids), dtype=np.intp),
            omega_sent=np.array([v.omega for v in values]),
            t_sent=np.array([v.t_sent for v in values]) - clocks[:, 0],  # on this agent's clock
            ids=ids,
            speed_bound=np.array([v.speed_bound for v in values]),
            speed_bound_before=np.array([v.speed_bound_before for v in values]),
            clock_error_s=clocks[:, 1],
        )

    def _target_now(self, t: float) -> tuple[float, float]:
        (o1, o2), t_sent, (r1, r2) = self.target
        age = t - t_sent
        return o1 + age * r1, o2 + age * r2

    def _estimate_rate(self, t: float) -> FloatArray:
        """d(hat_i)/dt of the consensus estimator (cgvf.estimator.delayed_estimator_rate)."""
        if self.hears_target or not self.estimates:
            return self.drift  # no neighbour's estimate heard: no correction
        heard = list(self.estimates.values())
        heard_hat = np.array([hat_j for hat_j, _ in heard]).reshape(1, -1, 2)
        heard_t = np.array([[t_sent for _, t_sent in heard]])
        rate = delayed_estimator_rate(self.omega_hat, heard_hat, heard_t, t, self.drift, self.estimator_gain)
        return rate[0]

    def _join(self, t: float) -> bool:
        """Before the first tick that acts: True once this robot may act at ``t``.

        On time (first tick within the promise window) it starts where the others predict it:
        virtual coordinates are virtual, and by convention a robot not acting yet moved with the
        drift since t = 0 (relative speed 0, within its floor promise). Later than that (a slow
        start, a stalled start, a restart: it cannot tell which) it listens for
        ``join_listen_s``, publishing nothing, then enters at ``join_point``: a point the
        others' uncertainty about it covers and that its own view says is free of every robot
        (its own start point when that is free; see the comment below for other joiners).
        """
        (w1, w2), (d1, d2), since = self.omega0_of[self.cfg.robot_id], self.drift_floats, max(t, 0.0)
        if t <= self.cfg.safety.promise_window_s:
            self._omega = (w1 + since * d1, w2 + since * d2)
            return True
        center = np.array([w1 + since * d1, w2 + since * d2])
        if self.joining_since is None:
            self.joining_since = t
        listen = self.cfg.join_listen_s or 2.0 * self.cfg.neighbour_timeout_s
        if t - self.joining_since < listen:
            return False
        with self._lock:
            alive = set(self.alive)
        # A robot alive but not heard during the listening is joining too (an acting robot
        # publishes every period) or stalled; robots neither heard nor alive are gone or not
        # started (those join the same way later). Its own start point, when free of every robot
        # heard, is safe from the other joiners too: they enter at their own start points (the
        # scenario's initial states are more than r apart, Assumption 2) or away from this one's.
        # A joiner whose start is taken goes in the order of ids: it waits for the silent robots
        # of a lower id to be heard and keeps away from the start points of the higher ones.
        heard = [k for k in self.neighbours if k in self.heard]
        silent = sorted(k for k in alive - self.heard if k in self.neighbours)
        heard_view = self._view(heard)
        safety, drift = self.cfg.safety, self.drift
        choice = join_point(center, heard_view, t, drift, safety, self.params, reach_rad=0.0)
        if choice is None:
            waiting_for = [k for k in silent if k < self.cfg.robot_id]
            if waiting_for:
                if t - self.last_join_log >= 1.0:
                    log.info("robot %d: waiting to join after robot %d", self.cfg.robot_id, waiting_for[0])
                    self.last_join_log = t
                return False
            starts = np.array([np.array(self.omega0_of[k]) + t * drift for k in silent]).reshape(-1, 2)
            view = NeighbourView(
                np.zeros(len(heard) + len(silent), dtype=np.intp),
                np.concatenate([heard_view.omega_sent.reshape(-1, 2), starts]),
                np.concatenate([heard_view.t_sent, np.full(len(silent), t)]),
                np.array(heard + silent, dtype=np.intp),
                np.concatenate([heard_view.speed_bound, np.zeros(len(silent))]),
            )
            reach = float(
                unheard_view(center, np.array([0]), safety).uncertainty(
                    t, safety.promise_window_s, safety.max_relative_speed
                )[0]
            )
            reach = min(reach, 4.0 * self.params.sensing_radius) - self.params.sensing_radius
            choice = join_point(center, view, t, drift, safety, self.params, reach)
        if choice is None:
            if t - self.last_join_log >= 1.0:
                log.warning("robot %d: waiting to join: no free point near its start yet", self.cfg.robot_id)
                self.last_join_log = t
            return False
        self.omega = choice[0][None].copy()  # the vehicle stays where it is: x is measured or x0
        self.counters.joined_at_s = t
        log.info(
            "robot %d: joins at t = %.2f s, %.3f rad from its start, nearest robot >= %.3f rad",
            self.cfg.robot_id, t, float(np.linalg.norm(choice[0] - center)), choice[1],
        )  # fmt: skip
        return True

    def step(self, t: float, t_tick: float | None = None) -> None:
        """One control tick at swarm time ``t``, scheduled for ``t_tick`` (default ``t``).

        ``t`` is when the loop actually woke up and what the state is integrated to; the
        publication and diagnostics rates are kept on ``t_tick``, the schedule: a wake-up a little
        earlier in its period than the previous one must not skip a publication (at publish rate
        = control rate, comparing wake-up times dropped about a third of the states).
        """
        started = time.perf_counter()
        t_tick = t if t_tick is None else t_tick
        self._refresh_clocks(t)
        self._take_inbox(t)
        self._drop_stale(t)
        if self.t_last is None:
            if not self._join(t):
                return
            self.t_last = t
        t0 = self.t_last
        behind = t - t0 - MAX_CATCH_UP_PERIODS / self.cfg.control_rate_hz
        if behind > 0:
            # bounded work per tick: coast over what was missed, integrate the last periods
            self._x, self._omega = coast_one_floats(
                self._x, self._omega, behind, self.surface, self.law_row, move_x=self.cfg.vehicles == "ideal"
            )
            if not self.hears_target:  # heard: taken from the target's state below
                self.omega_hat = self.omega_hat + behind * self._estimate_rate(t0)
            self.counters.coasted_s += behind
            t0 += behind
        if self.hears_target:
            self._hat = self._target_now(t0)
            hat_rate = self.drift_floats  # _estimate_rate's, without the array
        else:
            rate = self._estimate_rate(t0)
            hat_rate = (float(rate[0]), float(rate[1]))
        x_velocity: tuple[float, ...] | None = None
        x = self._x
        if self.cfg.vehicles == "mavlink":
            with self._lock:
                pose = self.pose
            stale = pose is not None and t0 - pose[2] > self.cfg.pose_timeout_s
            if stale != self.pose_stale:
                log.warning(
                    "robot %d: %s", self.cfg.robot_id,
                    "vehicle pose older than pose_timeout_s: command held at zero" if stale
                    else "vehicle pose fresh again",
                )  # fmt: skip
                self.pose_stale = stale
            if pose is not None and not stale:
                pos, vel, t_meas = pose
                age = t0 - t_meas
                x = tuple([p + age * v for p, v in zip(pos, vel, strict=True)])
                x_velocity = vel
            else:  # no pose, or too old to extrapolate: the last one measured, not moving
                if pose is not None:
                    x = pose[0]
                    self.counters.stale_pose_ticks += 1
                x_velocity = (0.0,) * self.n
        cap = min(self.promises.cap(t0), self.cfg.safety.max_relative_speed)
        # the law at the end of the tick only when diagnostics go out (or a vehicle flies the
        # command); otherwise the sub-step's, 20 ms older, serves the promise
        final = self._diagnostics_due(t_tick) or self.cfg.vehicles == "mavlink"
        # the stamp on this agent's clock, and the error left (cgvf.networked.NeighbourView)
        row = self._row
        neighbours = [v.row or row(robot_id, v) for robot_id, v in self.neighbours.items()]
        result = advance_one_floats(
            t0, t, x, self._omega, self._hat, hat_rate, neighbours, self.surface, self.law_row,
            self.cfg.safety, x_velocity, cap, final, self.gains,
        )  # fmt: skip
        span = t - t0
        drift_x, drift_y = self.drift_floats
        if span >= 0.5 / self.cfg.control_rate_hz:  # a sliver of a tick (the last one) would amplify noise
            (w1, w2), (v1, v2) = result.omega, self._omega
            rate_x, rate_y = (w1 - v1) / span, (w2 - v2) / span
            self.actual_rate = (rate_x, rate_y)
            self.actual_speed = math.hypot(rate_x - drift_x, rate_y - drift_y)
        self._omega = result.omega
        self._x = result.x
        if self.hears_target:  # heard, not estimated: no integration to do
            self._hat = self._target_now(t)
        else:
            (h1, h2), (r1, r2) = self._hat, hat_rate
            self._hat = (h1 + span * r1, h2 + span * r2)
        self.law = result.law
        self.counters.limited_substeps += result.limited
        law_x, law_y = result.law.omega_rate
        self.wanted_speed = math.hypot(law_x - drift_x, law_y - drift_y)
        self.t_last = t
        self.counters.ticks += 1
        self._publish(t, t_tick, time.perf_counter() - started)

    def target_clock_error_s(self) -> float:
        """How far this agent's clock may be from the target's [s]: the disciplined clock's bound,
        or ``[swarm] clock_offset_bound_s`` while it is not measured (one machine: one clock)."""
        bound = self.target_clock_bound()
        return self.clock_bounds.default[1] if bound is None else bound

    def _refresh_clocks(self, t: float) -> None:
        """The neighbours' clock corrections (every ``swarm.clock_sync.REFRESH_S``), and the warnings."""
        bounds = self.clock_bounds
        bounds.refresh(t)
        self.counters.clock_warnings = bounds.warnings
        self.clock_ahead_s = max(bounds.ahead_s, 0.0)

    def _diagnostics_due(self, t_tick: float) -> bool:
        return _slot(t_tick, self.cfg.diagnostics_rate_hz) != self.last_diagnostics_slot or self.final_tick

    def publish_initial(self, t_valid: float) -> None:
        """Before the epoch: announce the initial Omega (valid at t = 0) with the floor promise."""
        promise = self.promises.promise(t_valid, 0.0, 0.0)
        # every announcement on the slow key too (t_tick None): all robots hear it
        self._send_state(t_valid, self._omega, self.drift_floats, promise, None)

    def _next_seq(self, kind: str) -> int:
        # One counter per message kind: each key's sequence is then consecutive, so a receiver
        # (the recorder) can count exactly what it missed.
        self.seq[kind] = self.seq.get(kind, 0) + 1
        return self.seq[kind]

    def _send(self, msg: Any) -> None:
        # every message this robot sends is its own: one key per message type, built once
        key = self._send_keys.get(type(msg))
        if key is None:
            key = self._send_keys[type(msg)] = msg.key(self.swarm)
        self.publish(key, msg.to_bytes())
        self.counters.messages_tx += 1

    def _send_state(
        self, t_send: float, omega: tuple[float, float], rate: tuple[float, float], promise: float,
        t_tick: float | None,
    ) -> None:
        """This robot's RobotState (the next sequence number) on keys.omega, or with the cells
        on its cell's key and the slow key when due at the tick scheduled for ``t_tick``
        (None: always). Encoded from the floats, with no message object (wire.encode_robot_state)."""
        rid = self.cfg.robot_id
        payload = wire.encode_robot_state(rid, self._next_seq("omega"), t_send, omega, rate, promise)
        if self.cells is None:
            self.publish(self._state_key, payload)
        else:
            for key in self.cells.publish_keys(omega, t_send, self.drift_floats, t_tick):
                self.publish(key, payload)
        self.counters.messages_tx += 1

    def _send_command(self, t_send: float, velocity: tuple[float, ...]) -> None:
        """A VelocityCommand of three axes (wire.encode_velocity_command)."""
        rid = self.cfg.robot_id
        self.publish(self._command_key, wire.encode_velocity_command(rid, self._next_seq("cmd"), t_send, velocity))
        self.counters.messages_tx += 1

    def own_cell(self) -> tuple[int, int] | None:
        """The cell of this robot's Omega where it last was (at its last tick, or t = 0 before
        the first), the cell it publishes in (None: no cells)."""
        if self.cells is None:
            return None
        t = 0.0 if self.t_last is None else self.t_last
        return self.cells.cell(self._omega, t, self.drift_floats)

    def _publish(self, t: float, t_tick: float, compute_s: float) -> None:
        """Publish what is due at the tick scheduled for ``t_tick``, stamped with ``t``."""
        law = self.law
        assert law is not None
        rid = self.cfg.robot_id
        publish_slot = _slot(t_tick, self.cfg.publish_rate_hz)
        published_state = publish_slot != self.last_publish_slot
        # The state is floats already: the messages take them as they are.
        omega = self._omega
        if published_state:
            promise = self.promises.promise(t, self.wanted_speed, self.actual_speed)
            self._send_state(t, omega, law.omega_rate, promise, t_tick)
            if self.uses_estimator:
                self._send(wire.EstimateState(rid, self._next_seq("estimate"), t, self._hat))
            self.last_publish_slot = publish_slot
        # A vehicle flies the command: every tick. An ideal vehicle is integrated here, the
        # command is for inspection only: at the state's rate.
        if self.cfg.vehicles == "mavlink":
            if self.pose is None or self.pose_stale:
                velocity: tuple[float, ...] = (0.0, 0.0, 0.0)
            else:  # padded with zeros to three axes, as u below
                command = self._command(law)[:3]
                velocity = (*command, *(0.0,) * (3 - len(command)))
            self._send_command(t, velocity)
        elif published_state:  # u as it is (``_command``), padded with zeros to three axes
            if self.command_watched:
                u = law.u[:3]
                self._send_command(t, (*u, *(0.0,) * (3 - len(u))))
            else:
                self.counters.commands_unwatched += 1
        if not self._diagnostics_due(t_tick):
            return
        self.last_diagnostics_slot = _slot(t_tick, self.cfg.diagnostics_rate_hz)
        pairs_ids: list[int] = []
        nearest = math.inf
        # the distances to the neighbours' predictions (NeighbourView.predicted) in floats
        wx, wy = omega
        drift_x, drift_y = self.drift_floats
        radius = self.law_row.sensing_radius
        row = self._row
        for robot_id in sorted(self.in_law):
            v = self.neighbours[robot_id]
            age = t - row(robot_id, v)[2]  # the stamp on this agent's clock
            ex, ey = wx - (v.omega[0] + age * drift_x), wy - (v.omega[1] + age * drift_y)
            d = math.sqrt(ex * ex + ey * ey)
            if d < radius:
                pairs_ids.append(robot_id)
                nearest = min(nearest, d)
        totals = self.link.totals()
        self._send(wire.Diagnostics(
            robot_id=rid, seq=self._next_seq("diag"), t_s=t, x=self._x, omega=omega,
            omega_hat=self._hat, omega_rate=self.actual_rate, phi=law.phi, eta=law.eta, u=law.u,
            min_neighbour_distance=nearest,
            neighbour_ids=tuple(pairs_ids), missed_deadlines=self.counters.missed_deadlines,
            link_dropped=totals.dropped, link_delayed=totals.delayed, rx_rejected=self.rejects.total,
            t_compute_s=compute_s,
        ))  # fmt: skip

    def _command(self, law: Any) -> tuple[float, ...]:
        """The velocity to send (n floats): in mavlink mode the law's u made for a lagging vehicle
        that holds it for a control period (see AgentConfig.vehicle_lag_s); else u."""
        u = law.u
        if self.cfg.vehicles != "mavlink":
            return u
        hold = 0.5 / self.cfg.control_rate_hz
        _, f1, f2 = law.point  # the law was evaluated at this robot's Omega: its surface point is reused
        return lag_compensated_velocity_one(
            u, self._omega, self.drift_floats, f1, f2, self.surface, hold, self.cfg.vehicle_lag_s,
            self.cfg.vehicle_delay_s,
        )  # fmt: skip

    def stats(self, t: float) -> wire.ProcessStats:
        usage = resource.getrusage(resource.RUSAGE_SELF)
        totals = self.link.totals()
        return wire.ProcessStats(
            robot_id=self.cfg.robot_id, seq=self._next_seq("stats"), t_s=t,
            messages_rx=self.counters.messages_rx, messages_tx=self.counters.messages_tx,
            missed_deadlines=self.counters.missed_deadlines, link_dropped=totals.dropped,
            link_delayed=totals.delayed, rx_rejected=self.rejects.total,
            cpu_s=usage.ru_utime + usage.ru_stime, rss_bytes=float(usage.ru_maxrss * 1024),
            clock_warnings=self.counters.clock_warnings,
        )  # fmt: skip


def _slot(t_s: float, rate_hz: float) -> int:
    """The slot of a period of ``rate_hz`` that holds ``t_s`` (with 1 us of slack for the schedule's
    rounding: a tick due at 0.04 s that reads 0.0399999 is in slot 1 at 25 Hz)."""
    return math.floor(t_s * rate_hz + 1e-6)


def first_tick(now_s: float, phase_s: float, period_s: float) -> float:
    """The first tick of the schedule phase + k period (k >= 0) at or after ``now_s`` (a tick passed
    by less than 1 us counts as now)."""
    if now_s <= phase_s:
        return phase_s
    return phase_s + math.ceil((now_s - phase_s - 1e-6) / period_s) * period_s


def run(cfg: AgentConfig, session: Any, clock: Clock, stop: threading.Event | None = None) -> AgentCounters:
    """Run one agent on an open Zenoh session until ``cfg.duration_s`` (or ``stop``)."""
    stop = stop or threading.Event()
    swarm = cfg.scenario.swarm.id
    keys = wire.keys
    publishers: dict[str, Any] = {}

    import zenoh

    def declare(key: str, congestion: Any) -> Any:
        publisher = publishers[key] = session.declare_publisher(key, congestion_control=congestion)
        return publisher

    def put(key: str, payload: bytes, congestion: Any) -> None:
        (publishers.get(key) or declare(key, congestion)).put(payload)

    # Diagnostics and stats feed the recorder, which must lose nothing: they are published with
    # BLOCK from a thread of their own, so a congested router delays them, never the control
    # loop (the loop only enqueues; a full queue is counted, not waited for). State and commands
    # are published from the loop with DROP: a fresher one follows within a period.
    # The outbox is a deque the publisher drains when the loop, at the end of a tick that queued
    # something, wakes it (or every OUTBOX_DRAIN_S whatever happens): not a queue that wakes it
    # per message, since a wake-up in the middle of the tick (it just enqueued) makes the two
    # threads contend for the GIL, and not a timer, which woke it 20 times a second for the 11
    # messages (10 Hz diagnostics, 1 Hz stats) it has; each wake-up here runs on cold caches.
    outbox: deque[tuple[str, bytes]] = deque()
    outbox_closed = threading.Event()
    outbox_ready = threading.Event()

    def drain_outbox() -> None:
        while True:
            outbox_ready.wait(OUTBOX_DRAIN_S)
            outbox_ready.clear()  # before draining: what is queued after this is woken for again
            closed = outbox_closed.is_set()
            while outbox:
                key, payload = outbox.popleft()
                put(key, payload, zenoh.CongestionControl.BLOCK)
                agent.counters.diagnostics_sent += 1
            if closed:
                return

    # The recorder's publishers are declared now, not at the first message: a client learns from
    # the router which subscribers match a new publisher, and until it has, a put goes nowhere. At
    # N = 100 on a busy router that took long enough that most of the first Diagnostics were lost.
    for key in (keys.diag(swarm, cfg.robot_id), keys.stats(swarm, "agent", cfg.robot_id)):
        declare(key, zenoh.CongestionControl.BLOCK)
    sender = threading.Thread(target=drain_outbox, name="diagnostics-publisher", daemon=True)
    sender.start()

    def publish(key: str, payload: bytes) -> None:
        if "/diag/" in key or "/stats/" in key:
            if len(outbox) >= OUTBOX_SIZE:
                agent.counters.diagnostics_dropped += 1
            else:
                outbox.append((key, payload))
                agent.counters.diagnostics_queued += 1
        elif hood is not None and "/omega/" in key:
            hood.put(key, payload)
        else:
            put(key, payload, zenoh.CongestionControl.DROP)

    hood: CellSubscriptions | None = None
    agent = Agent(cfg, publish)

    # An ideal vehicle's command goes out while someone listens (a `z_sub` on .../cmd/*, a test):
    # the matching listener follows the router's subscribers, the status read after it is declared
    # is the newest.
    command_matching = None
    if cfg.vehicles == "ideal":
        command = declare(wire.keys.cmd(swarm, cfg.robot_id), zenoh.CongestionControl.DROP)

        def on_command_matching(status: Any) -> None:
            agent.command_watched = bool(status.matching)

        command_matching = command.declare_matching_listener(on_command_matching)
        agent.command_watched = bool(command.matching_status.matching)

    # The target, the estimates and the vehicle pose wait in small Zenoh rings too, drained by
    # the tick (drain_queued) that uses them: a callback would wake a Python thread and take the
    # GIL from the loop for every sample, and the tick reads only the newest of each anyway.
    queued: list[tuple[Any, Callable[[bytes, str, float, float], None]]] = []
    last_queued_drain = -math.inf

    def subscriber(key: str, handler: Callable[[bytes, str, float, float], None]) -> Any:
        # a session never needs its own samples back
        sub = session.declare_subscriber(
            key, zenoh.handlers.RingChannel(QUEUED_RING_SIZE), allowed_origin=zenoh.Locality.REMOTE
        )
        queued.append((sub, handler))
        return sub

    def drain_queued() -> None:
        nonlocal last_queued_drain
        now = clock.now()
        for sub, handler in queued:
            while (sample := sub.try_recv()) is not None:
                handler(sample.payload.to_bytes(), str(sample.key_expr), now, last_queued_drain)
        last_queued_drain = now

    # All-to-all: one ring on keys.omega_all. With cells: the slow key of all robots and the
    # block of cells around this robot's, followed as it moves (agent/neighbourhood.py).
    subscriptions: list[Any] = []
    if agent.cells is None:
        states = session.declare_subscriber(
            keys.omega_all(swarm),
            zenoh.handlers.RingChannel(STATE_RING_SIZE),
            allowed_origin=zenoh.Locality.REMOTE,
        )
        subscriptions.append(states)
    else:
        hood = CellSubscriptions(session, agent.cells, STATE_RING_SIZE, cfg.neighbour_timeout_s)
    last_drain = -math.inf

    def drain_states() -> None:
        nonlocal last_drain
        now = clock.now()
        if hood is None:
            samples = take_samples((states,))
        else:
            cell = agent.own_cell()
            assert cell is not None
            hood.follow(cell, now)
            samples = hood.take()
        agent.counters.states_delivered += len(samples)
        agent.on_robot_states(samples, now, last_drain)
        last_drain = now

    if agent.hears_target:
        subscriptions.append(subscriber(keys.target(swarm), agent.on_target_state))
    else:  # only the estimator graph's neighbours' estimates
        subscriptions += [
            subscriber(keys.estimate(swarm, j), agent.on_estimate) for j in agent.estimator_neighbours
        ]
    if cfg.vehicles == "mavlink":
        subscriptions.append(subscriber(keys.pose(swarm, cfg.robot_id), agent.on_pose))

    # A client whose router dies hears every token vanish at once: that is its own link lost, not
    # the robots gone. It keeps them (long silent, token alive: still avoided, docs/NETWORKED.md
    # section 4) until the router is back (cgvf up restarts it, docs/FAULTS.md). The session may
    # report the dead link a little after the first tokens vanish, so a loss is acted on only if
    # the router is still there TOKEN_LOSS_GRACE_S later and no newer event came for that robot.
    via_router = bool(list(session.info.routers_zid()))
    token_events: dict[int, int] = {}
    token_lock = threading.Lock()

    def lost_with_router(robot_id: int) -> bool:
        try:
            connected = bool(list(session.info.routers_zid()))
        except Exception:  # the session closed at the end of the run: nothing to decide any more
            return True
        if not connected:
            log.warning("robot %d: robot %d's token lost with the router: kept", cfg.robot_id, robot_id)
        return not connected

    def confirm_loss(robot_id: int, event: int) -> None:
        with token_lock:
            if token_events.get(robot_id) != event:
                return  # the token came back (or went again) meanwhile
        if not lost_with_router(robot_id):
            agent.on_liveliness(robot_id, False)

    def on_token(sample: Any) -> None:
        try:
            robot_id = wire.parse_robot_id(str(sample.key_expr))
        except ValueError:
            return
        if robot_id == cfg.robot_id:
            return
        alive = str(sample.kind).endswith("PUT")
        with token_lock:
            event = token_events[robot_id] = token_events.get(robot_id, 0) + 1
        if alive or not via_router:
            agent.on_liveliness(robot_id, alive)
        elif not lost_with_router(robot_id):
            timer = threading.Timer(TOKEN_LOSS_GRACE_S, confirm_loss, (robot_id, event))
            timer.daemon = True
            timer.start()

    # The target's clock defines swarm time (swarm.clock): measure it and discipline ours to it,
    # before the epoch and for the whole run. With --shared-clock there is nothing to measure.
    target_clock = (
        TargetClockFollower(session, swarm, f"robot {cfg.robot_id}", clock).start()
        if cfg.measure_clocks and hasattr(clock, "discipline") else None
    )  # fmt: skip
    if target_clock is not None:
        agent.target_clock_bound = clock.reference_bound_s  # type: ignore[attr-defined]

    # Peers measure this clock only once its set-up is done (_discipline_before_start): a
    # restarted agent learns the epoch before its clock has stepped to the target's, and a sample
    # taken before the step would be wrong. Until then it answers a time before any epoch, which
    # peers reject.
    clock_settled = threading.Event()
    if target_clock is None:
        clock_settled.set()

    def clock_reading() -> float:
        return clock.now() if clock_settled.is_set() else -UNKNOWN_EPOCH_S

    # neighbours' clocks: answer ours, measure theirs (swarm.clock_sync), the robots alive
    clock_server = ClockServer(session, swarm, cfg.robot_id, clock, read=clock_reading)

    def alive_peers() -> set[int]:
        with agent._lock:
            return set(agent.alive)

    pinger = (
        ClockPinger(session, swarm, cfg.robot_id, clock, agent.clock_offsets, alive_peers).start()
        if cfg.measure_clocks else None
    )

    liveliness = session.liveliness()
    token = liveliness.declare_token(keys.alive(swarm, "agent", cfg.robot_id))
    # with the tokens already alive: a robot that joins late must know who is there (Agent._join)
    watcher = liveliness.declare_subscriber(keys.alive_all(swarm, "agent"), on_token, history=True)
    # The start barrier: subscribed, so ready; the epoch comes from the target's announcement
    # unless it was given (then the clock is an ordinary SwarmClock and this is skipped).
    follower = EpochFollower(session, swarm, clock) if isinstance(clock, PendingEpochClock) else None
    ready = None

    period = 1.0 / cfg.control_rate_hz
    if cfg.tick_phase == "random":
        rng = random.Random(cfg.phase_seed if cfg.phase_seed is not None else (os.getpid() << 8) ^ cfg.robot_id)
        phase = rng.uniform(0.0, period)
    else:
        phase = 0.0
    try:
        if target_clock is not None:
            _discipline_before_start(cfg.robot_id, clock, target_clock, stop)
            clock_settled.set()
        ready = liveliness.declare_token(keys.ready(swarm, "agent", cfg.robot_id))
        # before the epoch: announce the initial state so neighbours know it at t = 0
        while not stop.is_set() and clock.now() < 0.0:
            if follower is not None:
                follower.clock.check_start()
            drain_states()
            drain_queued()
            agent.publish_initial(0.0)
            clock.sleep_until(min(0.0, clock.now() + 0.05), stop)
        if target_clock is not None:
            clock.hold_steps()  # type: ignore[attr-defined]  # acting from here: slewed, never stepped
        tick = first_tick(clock.now(), phase, period)
        next_stats = 1.0
        thread_time = time.thread_time
        slept = thread_time()
        while not stop.is_set():
            if not clock.sleep_until(tick, stop):
                break
            t = min(clock.now(), cfg.duration_s)
            # the last tick is the one after which less than half a period would be left: a
            # final sliver of a tick would only add noise to the last diagnostics
            last = t + 1.5 * period > cfg.duration_s
            agent.final_tick = last
            woke = thread_time()
            drain_states()
            drain_queued()
            received = thread_time()
            agent.step(t, tick)
            stepped = thread_time()
            counters = agent.counters
            counters.loop_other_s += woke - slept  # the wake-up, the sleep and the previous stats
            counters.loop_receive_s += received - woke
            counters.loop_step_s += stepped - received
            slept = stepped
            if t >= next_stats:
                stats = agent.stats(t)
                publish(stats.key(swarm, "agent"), stats.to_bytes())
                next_stats += 1.0
            if outbox:
                outbox_ready.set()
            if last:
                break
            tick += period
            late = clock.now() - tick
            if late > 0:  # the tick overran the next deadline: count it and skip to the future
                skipped = int(late // period) + 1
                agent.counters.missed_deadlines += skipped
                tick += skipped * period
            tick = min(tick, cfg.duration_s)
        if not stop.is_set():
            clock.sleep_until(cfg.duration_s + END_LINGER_S, stop)
    finally:
        if target_clock is not None:
            target_clock.close()
        if pinger is not None:
            pinger.close()
        clock_server.close()
        outbox_closed.set()  # what is queued still goes out
        outbox_ready.set()
        sender.join(timeout=5.0)
        for sub in subscriptions:
            sub.undeclare()
        if hood is not None:
            hood.close()
        if follower is not None:
            follower.close()
        if ready is not None:
            ready.undeclare()
        watcher.undeclare()
        token.undeclare()
        if command_matching is not None:
            command_matching.undeclare()
        for publisher in publishers.values():
            publisher.undeclare()
    log.info(
        "robot %d heard %d RobotState samples (%d duplicates, %s)", cfg.robot_id,
        agent.counters.states_delivered, agent.counters.states_duplicate,
        "all-to-all" if hood is None else f"cells, {hood.redeclarations} re-declarations",
    )  # bench/bench_scale.py reads the count
    ticks = max(agent.counters.ticks, 1)
    log.info(
        "robot %d loop thread CPU per tick: receive %.0f us, step %.0f us, wake-up and rest %.0f us "
        "(the %s core of cgvf.networked, the %s take of swarm.messages; numpy %s)",
        cfg.robot_id, 1e6 * agent.counters.loop_receive_s / ticks, 1e6 * agent.counters.loop_step_s / ticks,
        1e6 * agent.counters.loop_other_s / ticks, networked_core(), wire.take_name(),
        "imported" if numpy_imported() else "not imported",
    )  # fmt: skip
    return agent.counters


def _discipline_before_start(
    robot_id: int, clock: Any, target_clock: TargetClockFollower, stop: threading.Event
) -> None:
    """Wait for the first measurement of the target's clock (it steps this agent's clock).

    With the start barrier this agent is ready only once measured, so the target fixes the epoch
    after every agent's step, and once the epoch is known the clock only slews: a peer measures
    this clock only after the epoch is known (``OffsetEstimator.add``), so no peer holds a sample
    of a clock that stepped after it. The barrier's own timeout (``check_start``) ends a wait for a
    target that never comes. With ``--epoch`` given there is no barrier: the wait ends at the
    epoch or after ``TARGET_CLOCK_WAIT_S``, and a later measurement steps the clock until the
    agent acts (peers that measured it before keep a sample off by that step: give ``--epoch``
    only on one machine, or with clocks already in sync).
    """
    pending = isinstance(clock, PendingEpochClock)
    timeout_s = math.inf if pending else min(TARGET_CLOCK_WAIT_S, max(-clock.now(), 0.0))
    check = clock.check_start if pending else None
    if not target_clock.wait_measured(timeout_s, stop, check) and not stop.is_set():
        log.warning(
            "robot %d: no reading of the target's clock yet: starting on this machine's clock "
            "(disciplined when the target answers)", robot_id,
        )  # fmt: skip
    if pending:
        clock.hold_steps_once_known()
