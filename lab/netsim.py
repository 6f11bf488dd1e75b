"""The networked simulator: the swarm's sampling, delay and loss, all robots in one process.

Every robot runs exactly the agent's integrator (``cgvf.networked.advance``, safety rule and
speed promises included) on its own view of the others, and every message passes through the
same link model the agent processes use (``swarm.link.LinkModel``, one per receiver). What is
simplified, stated: time advances on a common grid of ``control period / substeps_per_tick``;
each robot publishes at its own phase and takes in what was delivered only at its own control
ticks (as the agent process does), but delivery times are rounded up to the grid. There is no
transport latency besides the link model's, and no CPU contention. ``cgvf sweep --engine sim``
uses it for fast exploration; the multi-process swarm is the reference for the real thing.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from cgvf.estimator import build_graph, delayed_estimator_rate
from cgvf.law import target_rate
from cgvf.networked import NeighbourView, SafetyConfig, SpeedPromises, advance
from cgvf.types import FloatArray
from swarm.link import TARGET, LinkConfig, LinkModel
from swarm.scenario import Scenario, build_law_params, build_link_config, build_surface, initial_state


def _link_config(scenario: Scenario, delay_s: float | None, loss: float | None) -> LinkConfig:
    changes = {"delay_s": delay_s, "loss": loss}
    return replace(build_link_config(scenario), **{k: float(v) for k, v in changes.items() if v is not None})


def simulate_networked(
    scenario: Scenario,
    *,
    delay_s: float | None = None,
    loss: float | None = None,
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
    link_config = _link_config(scenario, delay_s, loss)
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
