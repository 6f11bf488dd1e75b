"""The networked simulator: the swarm's sampling, delay and loss, all robots in one process.

Every robot runs the agent's integrator (``cgvf.networked.advance``, safety rule and speed
promises included) on its own view of the others, and every message passes through the same
link model the agent processes use (``swarm.link.LinkModel``, one per receiver). What is
simplified, stated: time advances on a common grid of ``control period / substeps_per_tick``;
each robot publishes at its own phase and takes in what was delivered only at its own control
ticks (as the agent process does), but delivery times are rounded up to the grid. There is no
transport latency besides the link model's, and no CPU contention. ``cgvf sweep --engine sim``
uses it for fast exploration; the multi-process swarm is the reference for the real thing.

Two engines, one model: :func:`simulate_networked_reference` calls the agent's own objects
(``advance`` on a ``NeighbourView``, a ``LinkModel`` and ``SpeedPromises`` per robot);
:func:`simulate_networked` restates the same steps on dense (N, N) arrays, which is what makes
seeds per sweep cell affordable. ``tests/unit/test_sweep_netsim.py`` holds the two to the same
trajectories, law outputs and link counters."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import replace
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from cgvf.estimator import build_graph, delayed_estimator_rate
from cgvf.law import target_rate
from cgvf.networked import BARRIER_FLOOR, NeighbourView, SafetyConfig, SpeedPromises, advance
from cgvf.types import FloatArray
from swarm.link import TARGET, BurstConfig, LinkConfig, LinkModel
from swarm.scenario import Scenario, build_law_params, build_link_config, build_surface, initial_state


def _link_config(
    scenario: Scenario,
    delay_s: float | None,
    loss: float | None,
    jitter_s: float | None = None,
    burst: Mapping[str, float] | None = None,
    link_seed: int | None = None,
) -> LinkConfig:
    """The scenario's link model with the sweep's axes set on every link (None keeps it)."""
    changes: dict[str, Any] = {"delay_s": delay_s, "loss": loss, "jitter_s": jitter_s}
    changes = {k: float(v) for k, v in changes.items() if v is not None}
    if burst is not None:
        changes["burst"] = BurstConfig(**{k: float(v) for k, v in burst.items()})
    if link_seed is not None:
        changes["seed"] = int(link_seed)
    return replace(build_link_config(scenario), **changes)


def simulate_networked_reference(
    scenario: Scenario,
    *,
    delay_s: float | None = None,
    loss: float | None = None,
    duration_s: float | None = None,
    safety: SafetyConfig | None = None,
    substeps_per_tick: int = 4,
    seed: int = 0,
    progress: Callable[[float, dict[str, float]], None] | None = None,
    link_config: Any = None,
) -> tuple[dict[str, FloatArray], dict[str, Any]]:
    """:func:`simulate_networked` written with the agent's own objects: ``cgvf.networked.advance``
    on a :class:`NeighbourView` of every pair, one ``LinkModel`` per receiver, one message tuple
    per delivery, one ``SpeedPromises`` per robot. Kept as the reference the fast engine is held
    to (``tests/unit/test_netsim_fast.py``) and measured against (``bench/bench_netsim.py``).

    Parameters
    ----------
    scenario : the scenario (its [swarm] rates and [link] model are used).
    delay_s, loss : override the link model's delay [s] and Bernoulli loss on every link.
    duration_s : override ``run.duration_s``.
    safety : the agents' integrator settings (default: the agent's defaults).
    substeps_per_tick : grid steps per control period.
    seed : seed of the publication phases.
    progress : called about once per simulated second with (t, {"max_abs_phi", "min_pair_distance"}).

    Returns
    -------
    arrays : the run-directory arrays (docs/ARCHITECTURE.md), ``min_pair_distance`` the true
        minimum over every grid step since the previous sample.
    link_stats : the link model's counters summed over every link.
    """
    surface = build_surface(scenario)
    params = build_law_params(scenario)
    safety = safety or SafetyConfig()
    n = surface.n
    ids = list(scenario.robots.ids)
    count = len(ids)
    x, omega, _ = initial_state(scenario)
    drift = target_rate(n, params.m)
    duration = float(duration_s if duration_s is not None else scenario.run.duration_s)
    control_dt = 1.0 / scenario.swarm.control_rate_hz
    publish_dt = 1.0 / scenario.swarm.publish_rate_hz
    grid = control_dt / substeps_per_tick
    timeout = scenario.swarm.neighbour_timeout_s
    safety = SafetyConfig(
        substep_s=min(safety.substep_s, grid),
        gap_rate=safety.gap_rate,
        max_relative_speed=safety.max_relative_speed,
        promise_window_s=timeout,
        promise_floor=safety.promise_floor,
    )
    link_config = link_config or _link_config(scenario, delay_s, loss)
    links = [LinkModel(link_config, robot) for robot in ids]
    rng = np.random.default_rng(seed)
    tick_phase = rng.integers(0, substeps_per_tick, count)
    next_publish = rng.uniform(0.0, publish_dt, count)
    promises = [SpeedPromises(timeout, safety.promise_floor, safety.max_relative_speed) for _ in ids]

    heard_by = scenario.target.heard_by
    hears = np.array([heard_by == "all" or robot in heard_by for robot in ids])
    adjacency = build_graph(scenario.estimator.graph, count)
    target0 = np.asarray(scenario.target.omega0, dtype=float)
    target_period = 1.0 / scenario.target.rate_hz

    # what receiver i last heard from sender k (delivered), and what is in flight
    known_omega = np.tile(omega[None], (count, 1, 1))
    known_t = np.zeros((count, count))
    known_bound = np.full((count, count), safety.promise_floor)
    known_hat = np.tile(target0, (count, count, 1))
    known_hat_t = np.zeros((count, count))
    view_omega, view_t, view_bound = known_omega.copy(), known_t.copy(), known_bound.copy()
    heard_target = np.tile(np.append(target0, 0.0), (count, 1))  # omega*, t_send per robot
    inflight: list[tuple[float, int, int, str, Any]] = []  # deliver_at, receiver, sender, kind, payload
    hat = np.tile(target0, (count, 1))
    for promise in promises:
        promise.promise(0.0, 0.0, 0.0)
    wanted = np.zeros(count)
    actual = np.zeros(count)
    not_self = ~np.eye(count, dtype=bool)
    rows_all, cols_all = np.nonzero(not_self)

    sample_dt = scenario.run.sample_dt_s
    record: dict[str, list[Any]] = {
        k: []
        for k in (
            "t",
            "x",
            "omega",
            "omega_hat",
            "omega_target",
            "omega_rate",
            "eta",
            "u",
            "min_pair_distance",
        )
    }
    window_min = np.inf
    next_sample = 0.0
    next_target = 0.0
    next_progress = 1.0
    t = 0.0
    steps = int(round(duration / grid))
    law = None
    for step in range(steps + 1):
        t = step * grid
        # deliveries due by now
        if inflight:
            keep = []
            for item in inflight:
                if item[0] > t:
                    keep.append(item)
                    continue
                _, receiver, sender, kind, payload = item
                if kind == "omega":
                    t_send, value, bound, hat_value = payload
                    if t_send >= known_t[receiver, sender]:
                        known_omega[receiver, sender] = value
                        known_t[receiver, sender] = t_send
                        known_bound[receiver, sender] = bound
                        known_hat[receiver, sender] = hat_value
                        known_hat_t[receiver, sender] = t_send
                elif payload[1] >= heard_target[receiver, 2]:
                    heard_target[receiver] = payload
            inflight = keep
        # robots take in what was delivered at their own control ticks
        ticking = (step - tick_phase) % substeps_per_tick == 0
        view_omega[ticking] = known_omega[ticking]
        view_t[ticking] = known_t[ticking]
        view_bound[ticking] = known_bound[ticking]
        rows, cols = rows_all, cols_all
        view = NeighbourView(
            rows.astype(np.intp),
            view_omega[rows, cols],
            view_t[rows, cols],
            cols.astype(np.intp),
            view_bound[rows, cols],
        )
        # the target estimate: heard (exact between broadcasts) or the consensus estimator
        exact_target = target0 + t * drift
        hat_rate = np.tile(drift, (count, 1))
        hat[hears] = heard_target[hears, :2] + (t - heard_target[hears, 2:3]) * drift
        if not np.all(hears):
            deaf = ~hears
            hat_rate[deaf] = delayed_estimator_rate(
                hat[deaf], known_hat[deaf], known_hat_t[deaf], t, drift, scenario.estimator.gain,
                weights=adjacency[deaf],
            )  # fmt: skip
        if step == steps:
            break
        caps = np.array([p.cap(t) for p in promises])
        result = advance(t, t + grid, x, omega, hat, hat_rate, view, surface, params, safety, speed_cap=caps)
        law = result.law
        wanted = np.linalg.norm(law.omega_rate - drift, axis=1)
        actual = np.linalg.norm((result.omega - omega) / grid - drift, axis=1)
        if step == 0 or t + 1e-12 >= next_sample:
            _sample(record, t, x, omega, hat, exact_target, law, window_min)
            window_min = np.inf
            next_sample += sample_dt
        x, omega = result.x, result.omega
        hat = hat + grid * hat_rate
        window_min = min(window_min, _min_pair_distance(omega))
        t_next = t + grid
        # publication at each robot's own phase, through each receiver's link model
        for i in np.nonzero(next_publish <= t_next)[0]:
            bound = promises[i].promise(t_next, float(wanted[i]), float(actual[i]))
            payload = (t_next, omega[i].copy(), bound, hat[i].copy())
            for j in range(count):
                if j != i:
                    deliver_at = links[j].decide(ids[i], t_next, t_next)
                    if deliver_at is not None:
                        inflight.append((deliver_at, j, i, "omega", payload))
            next_publish[i] += publish_dt
        if t_next >= next_target:
            state = np.append(target0 + t_next * drift, t_next)
            for j in np.nonzero(hears)[0]:
                deliver_at = links[j].decide(TARGET, t_next, t_next)
                if deliver_at is not None:
                    inflight.append((deliver_at, int(j), -1, "target", state))
            next_target += target_period
        if progress is not None and t_next >= next_progress:
            progress(t_next, {"max_abs_phi": float(np.abs(law.phi).max()), "min_pair_distance": window_min})
            next_progress += 1.0
    if law is not None:
        final = advance(t, t, x, omega, hat, hat_rate, view, surface, params, safety, speed_cap=caps).law
        _sample(record, t, x, omega, hat, target0 + t * drift, final, window_min)
    arrays = {key: np.asarray(value) for key, value in record.items()}
    arrays["robot_ids"] = np.asarray(ids)
    totals = None
    for model in links:
        total = model.totals()
        if totals is None:
            totals = total
        else:
            totals.add(total)
    return arrays, (totals.as_dict() if totals is not None else {})


def _min_pair_distance(omega: FloatArray) -> float:
    if len(omega) < 2:
        return float("inf")
    distance, _ = cKDTree(omega).query(omega, k=2)
    return float(distance[:, 1].min())


def _sample(
    record: dict[str, list[Any]],
    t: float,
    x: FloatArray,
    omega: FloatArray,
    hat: FloatArray,
    target: FloatArray,
    law: Any,
    window_min: float,
) -> None:
    record["t"].append(t)
    record["x"].append(x.copy())
    record["omega"].append(omega.copy())
    record["omega_hat"].append(hat.copy())
    record["omega_target"].append(np.asarray(target, dtype=float).copy())
    record["omega_rate"].append(law.omega_rate.copy())
    record["eta"].append(law.eta.copy())
    record["u"].append(law.u.copy())
    record["min_pair_distance"].append(min(window_min, _min_pair_distance(omega)))


# --------------------------------------------------------------------------- the fast engine
#
# The same model as ``simulate_networked_reference``, restated on dense (N, N) arrays: what
# receiver i knows of sender k is one cell of a matrix, the link model of every directed link is
# one row of parameter arrays, the messages due at a grid step are a few arrays, and the
# integrator's one sub-step per grid step (``grid <= SafetyConfig.substep_s``) is written out on
# those matrices. ``cgvf.networked.advance`` additionally prunes neighbours that cannot matter
# over the interval (``_relevant``); the dense form evaluates every pair instead, which gives the
# same law and the same safety filter (a pruned constraint cannot bind) at a fraction of the
# per-call cost of the pruning.


class _DenseLinks:
    """Every directed link's ``LinkModel`` decisions at once: the same parameters per link
    (``LinkConfig.for_link``), the same per-link random streams (seeded from ``(seed, sender,
    receiver)``, blocks of four uniforms per message), so each link decides exactly as the
    receiver's ``LinkModel`` would. Link ``sender * N + receiver``; sender N is the target."""

    def __init__(self, config: Any, ids: list[int], expected_messages: int) -> None:
        from swarm.link import _DRAW_BLOCK, _endpoint_code

        count = len(ids)
        senders: list[Any] = [*ids, TARGET]
        size = (count + 1) * count
        self.loss = np.zeros(size)
        self.delay_s = np.zeros(size)
        self.jitter_s = np.zeros(size)
        self.reorder = np.zeros(size, dtype=bool)
        self.ideal = np.ones(size, dtype=bool)
        self.has_burst = np.zeros(size, dtype=bool)
        self.p_good_to_bad = np.zeros(size)
        self.p_bad_to_good = np.ones(size)
        self.loss_good = np.zeros(size)
        self.loss_bad = np.ones(size)
        self.bad = np.zeros(size, dtype=bool)
        self.last_deliver_at = np.full(size, -np.inf)
        self.counter = np.zeros(size, dtype=np.intp)
        self._block = _DRAW_BLOCK
        blocks = max(1, -(-expected_messages // _DRAW_BLOCK))
        self._rngs: dict[int, np.random.Generator] = {}
        for a, sender in enumerate(senders):
            for b, receiver in enumerate(ids):
                if sender == receiver:
                    continue
                link = a * count + b
                params = config.for_link(sender, receiver)
                self.loss[link], self.delay_s[link] = params.loss, params.delay_s
                self.jitter_s[link], self.reorder[link] = params.jitter_s, params.reorder
                self.ideal[link] = params.ideal
                if params.burst is not None:
                    self.has_burst[link] = True
                    self.p_good_to_bad[link] = params.burst.p_good_to_bad
                    self.p_bad_to_good[link] = params.burst.p_bad_to_good
                    self.loss_good[link] = params.burst.loss_good
                    self.loss_bad[link] = params.burst.loss_bad
                if not params.ideal:
                    seq = np.random.SeedSequence(
                        [config.seed, _endpoint_code(sender), _endpoint_code(receiver)])
                    self._rngs[link] = np.random.default_rng(seq)
        self.draws = np.zeros((size, 0, 4))
        self._grow(blocks * _DRAW_BLOCK)
        self.any_random = bool(self._rngs)
        self.stats = dict.fromkeys(
            ("received", "dropped_loss", "dropped_burst", "delivered", "delayed", "reordered"), 0)

    def _grow(self, extra: int) -> None:
        more = np.zeros((len(self.ideal), extra, 4))
        for link, rng in self._rngs.items():
            more[link] = rng.random((extra, 4))
        self.draws = np.concatenate([self.draws, more], axis=1)

    def decide(self, links: np.ndarray, t_s: float) -> np.ndarray:
        """Delivery times of one message per link in ``links`` (each at most once per call),
        sent and heard at ``t_s``; NaN where the link dropped it."""
        self.stats["received"] += len(links)
        if self.any_random:
            random = links[~self.ideal[links]]
        else:
            random = links[:0]
        if len(random) == 0:
            deliver = np.full(len(links), t_s)
        else:
            if int(self.counter[random].max()) >= self.draws.shape[1]:
                self._grow(self.draws.shape[1])
            u = self.draws[random, self.counter[random]]
            self.counter[random] += 1
            chain = self.has_burst[random]
            was_bad = self.bad[random]
            bad = np.where(
                was_bad, u[:, 0] >= self.p_bad_to_good[random], u[:, 0] < self.p_good_to_bad[random]
            )
            bad &= chain
            self.bad[random] = bad
            burst_drop = chain & (u[:, 1] < np.where(bad, self.loss_bad[random], self.loss_good[random]))
            loss_drop = ~burst_drop & (u[:, 2] < self.loss[random])
            self.stats["dropped_burst"] += int(burst_drop.sum())
            self.stats["dropped_loss"] += int(loss_drop.sum())
            late = t_s + np.maximum(self.delay_s[random] + self.jitter_s[random] * u[:, 3], 0.0)
            at = np.where(burst_drop | loss_drop, np.nan, late)
            deliver = np.full(len(links), t_s)
            deliver[~self.ideal[links]] = at
        kept = ~np.isnan(deliver)
        kl, at = links[kept], deliver[kept]
        last = self.last_deliver_at[kl]
        early = at < last
        if np.any(early):
            reorder = self.reorder[kl]
            self.stats["reordered"] += int((early & reorder).sum())
            at = np.where(early & ~reorder, last, at)
        self.last_deliver_at[kl] = np.maximum(last, at)
        self.stats["delivered"] += len(at)
        self.stats["delayed"] += int((at > t_s).sum())
        deliver[kept] = at
        return deliver


class _DensePromises:
    """``SpeedPromises`` of every robot as arrays: the promises made within the timeout in a
    ring per robot (one entry per publication; the ring holds a timeout's worth and more)."""

    def __init__(self, count: int, timeout_s: float, floor: float, ceiling: float, slots: int,
                 headroom: float = 2.0) -> None:
        self.timeout_s, self.floor, self.ceiling, self.headroom = timeout_s, floor, ceiling, headroom
        self.t_made = np.full((count, slots), -np.inf)
        self.value = np.full((count, slots), np.inf)
        self.last = np.full(count, floor)
        self.slot = np.zeros(count, dtype=np.intp)

    def promise(self, rows: np.ndarray, t_s: float, wanted: np.ndarray, actual: np.ndarray) -> np.ndarray:
        value = np.minimum(self.headroom * wanted, self.headroom * np.maximum(actual, self.floor))
        value = np.clip(value, self.floor, self.ceiling)
        slot = self.slot[rows]
        self.t_made[rows, slot] = t_s
        self.value[rows, slot] = value
        self.slot[rows] = (slot + 1) % self.t_made.shape[1]
        self.last[rows] = value
        return value

    def cap(self, t_s: float) -> np.ndarray:
        recent = np.where(self.t_made >= t_s - self.timeout_s, self.value, np.inf).min(axis=1)
        return np.where(np.isfinite(recent), recent, self.last)


def _delivery_steps(deliver_at: np.ndarray, grid: float) -> np.ndarray:
    """The first grid step whose time ``step * grid`` is >= each delivery time."""
    step = np.ceil(deliver_at / grid).astype(np.intp)
    step -= (step - 1) * grid >= deliver_at
    step += step * grid < deliver_at
    return step


def simulate_networked(
    scenario: Scenario,
    *,
    delay_s: float | None = None,
    loss: float | None = None,
    jitter_s: float | None = None,
    burst: Mapping[str, float] | None = None,
    link_seed: int | None = None,
    duration_s: float | None = None,
    safety: SafetyConfig | None = None,
    substeps_per_tick: int = 4,
    seed: int = 0,
    progress: Callable[[float, dict[str, float]], None] | None = None,
) -> tuple[dict[str, FloatArray], dict[str, Any]]:
    """Run the scenario with every robot knowing the others only through messages.

    Parameters
    ----------
    scenario : the scenario (its [swarm] rates and [link] model are used).
    delay_s, loss, jitter_s : override the link model's delay [s], Bernoulli loss and uniform
        jitter [s] on every link.
    burst : override the Gilbert-Elliott burst loss on every link (``p_good_to_bad``,
        ``p_bad_to_good``, optional ``loss_good``, ``loss_bad``; ``swarm.link``).
    link_seed : override ``link.seed``, the seed of every link's random stream.
    duration_s : override ``run.duration_s``.
    safety : the agents' integrator settings (default: the agent's defaults).
    substeps_per_tick : grid steps per control period.
    seed : seed of the publication phases.
    progress : called about once per simulated second with (t, {"max_abs_phi", "min_pair_distance"}).

    Returns
    -------
    arrays : the run-directory arrays (docs/ARCHITECTURE.md), ``min_pair_distance`` the true
        minimum over every grid step since the previous sample.
    link_stats : the link model's counters summed over every link.
    """
    link_config = _link_config(scenario, delay_s, loss, jitter_s, burst, link_seed)
    safety_in = safety or SafetyConfig()
    grid = 1.0 / scenario.swarm.control_rate_hz / substeps_per_tick
    if grid > safety_in.substep_s:
        # more than one integrator sub-step per grid step: the general path
        return simulate_networked_reference(
            scenario, duration_s=duration_s, safety=safety, substeps_per_tick=substeps_per_tick,
            seed=seed, progress=progress, link_config=link_config,
        )  # fmt: skip
    return _simulate_dense(scenario, link_config, duration_s, safety_in, substeps_per_tick, seed, progress)


def _simulate_dense(
    scenario: Scenario,
    link_config: Any,
    duration_s: float | None,
    safety: SafetyConfig,
    substeps_per_tick: int,
    seed: int,
    progress: Callable[[float, dict[str, float]], None] | None,
) -> tuple[dict[str, FloatArray], dict[str, Any]]:
    from cgvf.law import LawOutput

    surface = build_surface(scenario)
    params = build_law_params(scenario)
    n = surface.n
    ids = list(scenario.robots.ids)
    count = len(ids)
    x, omega, _ = initial_state(scenario)
    x, omega = np.array(x, dtype=float), np.array(omega, dtype=float)
    drift = target_rate(n, params.m)
    duration = float(duration_s if duration_s is not None else scenario.run.duration_s)
    control_dt = 1.0 / scenario.swarm.control_rate_hz
    publish_dt = 1.0 / scenario.swarm.publish_rate_hz
    grid = control_dt / substeps_per_tick
    h = grid  # one integrator sub-step per grid step (checked by the caller)
    window = scenario.swarm.neighbour_timeout_s
    vmax, kappa = safety.max_relative_speed, safety.gap_rate
    R, r = params.sensing_radius, params.safe_radius
    floor = r + BARRIER_FLOOR * (R - r)
    sign = (-1.0) ** n
    m_n1, m_n2 = params.m
    k_gain = np.array(np.broadcast_to(np.asarray(params.k, dtype=float), (count, n)))
    c = np.array(np.broadcast_to(np.asarray(params.c, dtype=float), (count,)))
    decay = np.exp(-k_gain * h)
    decay_gain = (1 - decay) / (k_gain * h)

    rng = np.random.default_rng(seed)
    tick_phase = rng.integers(0, substeps_per_tick, count)
    next_publish = rng.uniform(0.0, publish_dt, count)
    target_period = 1.0 / scenario.target.rate_hz
    expected = int(duration / min(publish_dt, target_period)) + 2
    links = _DenseLinks(link_config, ids, expected)
    promises = _DensePromises(count, window, safety.promise_floor, vmax, int(window / publish_dt) + 4)
    promises.promise(np.arange(count), 0.0, np.zeros(count), np.zeros(count))

    heard_by = scenario.target.heard_by
    hears = np.array([heard_by == "all" or robot in heard_by for robot in ids])
    all_hear = bool(np.all(hears))
    hearing = np.nonzero(hears)[0]
    adjacency = build_graph(scenario.estimator.graph, count)
    target0 = np.asarray(scenario.target.omega0, dtype=float)

    known_omega = np.tile(omega[None], (count, 1, 1))
    known_t = np.zeros((count, count))
    known_bound = np.full((count, count), safety.promise_floor)
    known_hat = np.tile(target0, (count, count, 1))
    known_hat_t = np.zeros((count, count))
    known_ox, known_oy = known_omega[:, :, 0].copy(), known_omega[:, :, 1].copy()
    view_ox, view_oy = known_ox.copy(), known_oy.copy()
    view_t, view_bound = known_t.copy(), known_bound.copy()
    heard_target = np.tile(np.append(target0, 0.0), (count, 1))
    # grid step -> messages due then: (kind, receivers, senders, t_send, what the senders sent)
    inflight: dict[int, list[tuple[Any, ...]]] = {}
    hat = np.tile(target0, (count, 1))
    eye = np.eye(count, dtype=bool)
    not_self = ~eye
    all_rows = np.arange(count)
    pair_i, pair_k = np.triu_indices(count, 1)
    tick_rows = [  # the robots whose control tick falls on grid steps phase, phase + substeps, ...
        np.nonzero((phase - tick_phase) % substeps_per_tick == 0)[0] for phase in range(substeps_per_tick)
    ]
    out_senders = np.repeat(all_rows, count - 1).reshape(count, count - 1)
    out_receivers = np.array([[j for j in range(count) if j != i] for i in range(count)],
                             dtype=np.intp).reshape(count, count - 1)

    def eta_of(t: float, w: FloatArray, rows: np.ndarray) -> FloatArray:
        """eta (as ``believe``) of ``rows`` only."""
        age = t - view_t[rows]
        ex = w[rows, 0:1] - view_ox[rows] - age * drift[0]
        ey = w[rows, 1:2] - view_oy[rows] - age * drift[1]
        s = np.sqrt(ex * ex + ey * ey)
        within = (s < R) & (np.abs(age) <= window) & not_self[rows]
        close = within & (s < floor)
        if np.any(close):
            shrink = np.where(close, floor / np.maximum(s, 1e-12), 1.0)
            ex, ey, s = ex * shrink, ey * shrink, np.where(close, floor, s)
        s_law = np.where(within, s, 1.0)
        beta = np.where(within, (s_law - R) ** 2 / ((s_law - r) ** 2 * s_law), 0.0)
        out = np.empty((len(rows), 2))
        out[:, 0], out[:, 1] = (beta * ex).sum(axis=1), (beta * ey).sum(axis=1)
        return out

    def believe(t: float, w: FloatArray) -> tuple[Any, ...]:
        """``_believed_pairs`` on the dense view at t: eta, the own Jacobian, and the safety
        rule's constraints (direction, its error, the allowed closing speed) of every pair."""
        age = t - view_t
        ex = w[:, 0:1] - view_ox - age * drift[0]
        ey = w[:, 1:2] - view_oy - age * drift[1]
        s = np.sqrt(ex * ex + ey * ey)
        within = (s < R) & (np.abs(age) <= window) & not_self
        safe_s = np.maximum(s, 1e-12)
        ux, uy = ex / safe_s, ey / safe_s
        close = within & (s < floor)
        lx, ly, s_law = ex, ey, s
        if np.any(close):  # the law is undefined at <= r: evaluate it just outside
            lx, ly = np.where(close, ux * floor, ex), np.where(close, uy * floor, ey)
            s_law = np.where(close, floor, s)
        s_law = np.where(within, s_law, 1.0)  # 1.0: any value, outside the law
        a = np.where(within, (s_law - R) ** 2 / (s_law - r) ** 2, 0.0)
        beta = a / s_law
        eta = np.empty((count, 2))
        eta[:, 0], eta[:, 1] = (beta * lx).sum(axis=1), (beta * ly).sum(axis=1)
        ahead = view_bound * np.minimum(age, window) + vmax * np.maximum(age - window, 0.0)
        uncertainty = np.where(age >= 0.0, ahead, view_bound * -age)
        ratio = uncertainty / safe_s
        error = np.where(ratio < 1.0, 2.0 * ratio, 2.0)
        allowed = np.where(not_self, kappa * np.maximum(s - uncertainty - r, 0.0), np.inf)
        da = 2.0 * (s_law - R) * (R - r) / (s_law - r) ** 3
        dbeta = np.where(within, (da - beta) / (s_law * s_law), 0.0)
        beta_sum = beta.sum(axis=1)
        jac = (beta_sum - c + (dbeta * lx * lx).sum(axis=1), (dbeta * lx * ly).sum(axis=1),
               beta_sum - c + (dbeta * ly * ly).sum(axis=1))
        return eta, jac, ux, uy, error, allowed

    def law_at(w: FloatArray, xs: FloatArray, hat_now: FloatArray, eta: FloatArray, point: Any) -> LawOutput:
        """(desired_law) as ``cgvf.law.cgvf`` writes it, on the eta computed above."""
        phi = xs - point.f
        k_phi = k_gain * phi
        u = sign * (m_n2 * point.f1 - m_n1 * point.f2) - k_phi
        coordination = eta - c[:, None] * (w - hat_now)
        rate = coordination + drift
        rate[:, 0] += (k_phi * point.f1).sum(axis=1)
        rate[:, 1] += (k_phi * point.f2).sum(axis=1)
        return LawOutput(u, rate, phi, eta, coordination, point)

    def safe_velocity(
        v: FloatArray, cap: FloatArray, ux: Any, uy: Any, error: Any, allowed: Any
    ) -> FloatArray:
        """``_Constraints.filter`` on every pair."""
        speed = np.sqrt(v[:, 0] ** 2 + v[:, 1] ** 2)
        over = speed > cap
        if np.any(over):
            v = v * np.where(over, cap / np.maximum(speed, 1e-300), 1.0)[:, None]
        for _ in range(3):
            vx, vy = v[:, 0:1], v[:, 1:2]
            excess = error * np.sqrt(vx * vx + vy * vy) - (vx * ux + vy * uy) - allowed
            worst = excess.max(axis=1)
            if not np.any(worst > 0):
                return v
            pick = np.where((excess > 0) & (excess >= worst[:, None]), excess, 0.0)
            v = v.copy()
            v[:, 0] += (pick * ux).sum(axis=1)
            v[:, 1] += (pick * uy).sum(axis=1)
        vx, vy = v[:, 0:1], v[:, 1:2]
        speed = np.sqrt(vx * vx + vy * vy)
        approach = error * speed - (vx * ux + vy * uy)
        with np.errstate(divide="ignore", invalid="ignore"):
            factor = np.where(approach > allowed, allowed / approach, 1.0)
        scale = np.clip(factor.min(axis=1), 0.0, 1.0)
        speed = speed[:, 0]
        fast = speed > cap
        scale = np.where(fast, np.minimum(scale, cap / np.maximum(speed, 1e-300)), scale)
        return v * scale[:, None]

    sample_dt = scenario.run.sample_dt_s
    record: dict[str, list[Any]] = {
        k: [] for k in ("t", "x", "omega", "omega_hat", "omega_target", "omega_rate", "eta", "u",
                        "min_pair_distance")
    }
    window_min = np.inf
    next_sample = 0.0
    next_target = 0.0
    next_progress = 1.0
    t = 0.0
    steps = int(round(duration / grid))
    law = None
    point = surface.evaluate(omega)
    hat_rate = np.tile(drift, (count, 1))
    for step in range(steps + 1):
        t = step * grid
        # deliveries due now, in the order they were sent (as the reference applies them): a
        # message replaces what its receiver knows of its sender unless something newer is known
        for kind, rec, snd, t_send, table in inflight.pop(step, ()):
            if kind == "omega":
                fresh = t_send >= known_t[rec, snd]
                rec, snd = rec[fresh], snd[fresh]
                known_ox[rec, snd] = table[snd, 0]
                known_oy[rec, snd] = table[snd, 1]
                known_t[rec, snd] = t_send
                known_bound[rec, snd] = table[snd, 2]
                known_hat[rec, snd] = table[snd, 3:5]
                known_hat_t[rec, snd] = t_send
            else:
                newer = rec[t_send >= heard_target[rec, 2]]
                heard_target[newer] = table
        ticking = tick_rows[step % substeps_per_tick]
        view_ox[ticking] = known_ox[ticking]
        view_oy[ticking] = known_oy[ticking]
        view_t[ticking] = known_t[ticking]
        view_bound[ticking] = known_bound[ticking]
        exact_target = target0 + t * drift
        if all_hear:
            hat = heard_target[:, :2] + (t - heard_target[:, 2:3]) * drift
        else:
            hat[hears] = heard_target[hears, :2] + (t - heard_target[hears, 2:3]) * drift
            hat_rate = np.tile(drift, (count, 1))
            predicted = known_hat + (t - known_hat_t)[:, :, None] * drift
            correction = (adjacency[:, :, None] * (hat[:, None, :] - predicted)).sum(axis=1)
            hat_rate[~hears] = drift - scenario.estimator.gain * correction[~hears]
        if step == steps:
            break
        caps = np.minimum(promises.cap(t), vmax)
        eta, jac, ux, uy, error, allowed = believe(t, omega)
        start = law_at(omega, x, hat, eta, point)
        # linearly implicit Euler in the drift frame, (I - h J) v = g, the 2x2 solved by hand
        j11, j12, j22 = jac
        a11, a12, a22 = 1.0 - h * j11, -h * j12, 1.0 - h * j22
        g = start.omega_rate - drift
        det = a11 * a22 - a12 * a12
        v = np.empty((count, 2))
        v[:, 0] = (a22 * g[:, 0] - a12 * g[:, 1]) / det
        v[:, 1] = (a11 * g[:, 1] - a12 * g[:, 0]) / det
        relative = safe_velocity(v, caps, ux, uy, error, allowed) * h
        omega_next = omega + h * drift + relative
        point_next = surface.evaluate(omega_next)
        f1 = 0.5 * (point.f1 + point_next.f1)
        f2 = 0.5 * (point.f2 + point_next.f2)
        phi = decay * start.phi - (f1 * relative[:, :1] + f2 * relative[:, 1:]) * decay_gain
        x_next = point_next.f + phi
        t_next = t + grid
        publishing = np.nonzero(next_publish <= t_next)[0]
        sampling = step == 0 or t + 1e-12 >= next_sample
        # the law at the step's end is needed by the robots publishing now (their promise) and
        # by a sample; the others' eta is left NaN so that no use of it goes unnoticed
        need = all_rows if sampling else publishing
        eta_end = np.full((count, 2), np.nan)
        if len(need):
            eta_end[need] = eta_of(t_next, omega_next, need)
        hat_next = hat + grid * hat_rate
        law = law_at(omega_next, x_next, hat_next, eta_end, point_next)
        wanted = np.linalg.norm(law.omega_rate - drift, axis=1)
        actual = np.linalg.norm((omega_next - omega) / grid - drift, axis=1)
        if sampling:
            _sample(record, t, x, omega, hat, exact_target, law, window_min)
            window_min = np.inf
            next_sample += sample_dt
        x, omega, point = x_next, omega_next, point_next
        hat = hat_next
        if count > 1:
            gap = omega[pair_i] - omega[pair_k]
            window_min = min(window_min, float(np.sqrt((gap[:, 0] ** 2 + gap[:, 1] ** 2).min())))
        if len(publishing):
            bound = promises.promise(publishing, t_next, wanted[publishing], actual[publishing])
            snd = out_senders[publishing].ravel()
            rec = out_receivers[publishing].ravel()
            deliver_at = links.decide(snd * count + rec, t_next)
            sent = ~np.isnan(deliver_at)
            snd, rec, deliver_at = snd[sent], rec[sent], deliver_at[sent]
            table = np.empty((count, 5))  # what each publisher sends: omega, its promise, hat
            table[:, 0:2], table[:, 3:5] = omega, hat
            table[publishing, 2] = bound
            if len(deliver_at):
                due_steps = _delivery_steps(deliver_at, grid)
                first = int(due_steps.min())
                if first == due_steps.max():
                    inflight.setdefault(first, []).append(("omega", rec, snd, t_next, table))
                else:
                    for due_step in np.unique(due_steps):
                        pick = due_steps == due_step
                        inflight.setdefault(int(due_step), []).append(
                            ("omega", rec[pick], snd[pick], t_next, table))
            next_publish[publishing] += publish_dt
        if t_next >= next_target:
            state = np.append(target0 + t_next * drift, t_next)
            deliver_at = links.decide(count * count + hearing, t_next)
            sent = ~np.isnan(deliver_at)
            rec, deliver_at = hearing[sent], deliver_at[sent]
            if len(rec):
                due_steps = _delivery_steps(deliver_at, grid)
                for due_step in np.unique(due_steps):
                    inflight.setdefault(int(due_step), []).append(
                        ("target", rec[due_steps == due_step], None, t_next, state))
            next_target += target_period
        if progress is not None and t_next >= next_progress:
            progress(t_next, {"max_abs_phi": float(np.abs(law.phi).max()), "min_pair_distance": window_min})
            next_progress += 1.0
    if law is not None:
        final = law_at(omega, x, hat, eta_of(t, omega, all_rows), surface.evaluate(omega))
        _sample(record, t, x, omega, hat, target0 + t * drift, final, window_min)
    arrays = {key: np.asarray(value) for key, value in record.items()}
    arrays["robot_ids"] = np.asarray(ids)
    return arrays, dict(links.stats)

