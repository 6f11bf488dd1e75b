"""Cell-keyed RobotStates over a real router (``python -m lab.router``) and real client sessions.

- A robot crossing cells at the largest speed robots promise (measured in the paper run,
  bench/README.md "Hear only the neighbourhood") is heard at the full rate before it is within R
  of another robot: for points sampled over a cell (corners included), approached along an axis
  and along a diagonal, with the sender moving (the receiver's block is fixed) and with the
  receiver moving (its block is re-declared as it goes).
- An agent (``agent.agent.run``) in a far cell hears only the slow copies, and counts them.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
import pytest
import zenoh
from support import running_router

from agent.agent import AgentConfig
from agent.agent import run as run_agent
from agent.neighbourhood import CellScheme, CellSubscriptions, cell_of, drifting_omega
from swarm import messages as wire
from swarm.clock import SwarmClock
from swarm.scenario import NEIGHBOURHOOD_CELL_FACTOR, loads_scenario
from swarm.zenoh_session import zenoh_config

SENSING_RAD = 0.6
SIDE_RAD = 1.2  # 2 R: a 3 x 3 block
SIDES_RAD = (SIDE_RAD, SENSING_RAD, NEIGHBOURHOOD_CELL_FACTOR * SENSING_RAD)  # 2 R, R, the default
CLOSING_RAD_S = 3.2  # the largest promise of the paper run (bench/README.md)
PUBLISH_HZ = 25.0
DRIFT = (-1.0, 1.0)
STEP_S = 0.01


@pytest.fixture
def endpoint() -> Iterator[str]:
    with running_router() as where:
        yield where


@dataclass
class Crossing:
    """Robot 1 (still, in the drifting frame, at ``still``) and robot 2 coming straight at it."""

    name: str
    still: np.ndarray
    start: np.ndarray
    receiver_moves: bool
    heard_full: list[float] = field(default_factory=list)  # distances when a full-rate state arrived
    distance_r_reached: bool = False

    def positions(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(still, mover) in the drifting frame at trial time t: the mover at CLOSING_RAD_S."""
        towards = self.still - self.start
        total = float(np.linalg.norm(towards))
        travelled = min(CLOSING_RAD_S * max(t, 0.0), total)
        return self.still, self.start + towards / total * travelled


def _crossings(side_rad: float) -> list[Crossing]:
    eps = 1e-3
    corners = [(eps, eps), (1 - eps, eps), (eps, 1 - eps), (1 - eps, 1 - eps)]
    rng = np.random.default_rng(7)
    fractions = corners + [(0.5, 0.5), (eps, 0.5)] + [tuple(p) for p in rng.uniform(0, 1, (2, 2))]
    out = []
    for receiver_moves in (False, True):
        for fx, fy in fractions:
            still = np.array([(2 + fx) * side_rad, (-1 + fy) * side_rad])
            # from the side of the nearest cell boundary: along the axis and through the corner
            sx, sy = (-1.0 if fx < 0.5 else 1.0), (-1.0 if fy < 0.5 else 1.0)
            for direction in (np.array([sx, 0.0]), np.array([sx, sy]) / math.sqrt(2)):
                start = still + direction * (_block_width(side_rad) * math.sqrt(2) + 0.2)  # outside any block
                name = f"{'rx' if receiver_moves else 'tx'}-{fx:.2f}-{fy:.2f}-{direction[1]:.1f}"
                out.append(Crossing(name, still, start, receiver_moves))
    return out


def _block_width(side_rad: float) -> float:
    """Width of the block a robot hears [rad]: (2 span + 1) L."""
    return (2 * CellScheme("w", 0, side_rad, SENSING_RAD, 5.0).span + 1) * side_rad


@pytest.mark.parametrize("side_rad", sorted(set(SIDES_RAD)))
def test_a_robot_crossing_cells_at_the_promised_speed_is_heard_at_full_rate_before_it_is_within_r(
    endpoint: str, side_rad: float,
) -> None:
    trials = _crossings(side_rad)
    config = zenoh_config(connect=[endpoint])
    with zenoh.open(config) as tx, zenoh.open(zenoh_config(connect=[endpoint])) as rx:
        parts = []
        for n, trial in enumerate(trials):
            swarm = f"cross{n}"
            sender_id, receiver_id = (1, 2) if trial.receiver_moves else (2, 1)
            sender = CellScheme(swarm, sender_id, side_rad, SENSING_RAD, 5.0)
            receiver = CellScheme(swarm, receiver_id, side_rad, SENSING_RAD, 5.0)
            parts.append((trial, sender, CellSubscriptions(tx, sender, 256, 0.5),
                          receiver, CellSubscriptions(rx, receiver, 256, 0.5)))
        time.sleep(0.5)  # the receivers' first blocks have time to reach the router
        # The robots' time is the loop's: it advances with the wall clock but by at most STEP_S
        # per pass, so a test process starved by a loaded machine slows the robots down instead
        # of jumping them past a cell boundary; the router's delays stay real.
        seq = 0
        t, next_publish = 0.0, 0.0
        last = time.monotonic()
        t_end = max(float(np.linalg.norm(t.still - t.start)) for t in trials) / CLOSING_RAD_S + 0.3
        while t < t_end:
            now = time.monotonic()
            t += min(now - last, STEP_S)
            last = now
            publish = t >= next_publish
            if publish:
                seq += 1
                next_publish += 1.0 / PUBLISH_HZ
            for trial, sender, out, _receiver, hood in parts:
                still, mover = trial.positions(t)
                sender_at, receiver_at = (still, mover) if trial.receiver_moves else (mover, still)
                drift_t = max(t, 0.0)
                to_swarm = np.array(DRIFT) * drift_t  # the drifting frame's origin at swarm time t
                distance = float(np.linalg.norm(still - mover))
                hood.follow(cell_of(receiver_at, side_rad), now)
                if distance < SENSING_RAD:
                    trial.distance_r_reached = True

                for _, key in hood.take():
                    if not wire.keys.is_omega_slow(key) and not trial.distance_r_reached:
                        trial.heard_full.append(distance)
                if publish:
                    omega = tuple((sender_at + to_swarm).tolist())
                    in_frame = drifting_omega(omega, drift_t, DRIFT)
                    assert cell_of(in_frame, side_rad) == cell_of(sender_at, side_rad)
                    state = wire.RobotState(sender.robot_id, seq, drift_t, omega, DRIFT, CLOSING_RAD_S)
                    payload = state.to_bytes()
                    for key in sender.publish_keys(omega, drift_t, DRIFT, drift_t):
                        out.put(key, payload)
            time.sleep(0.005)
        for _, _, out, _, hood in parts:
            out.close()
            hood.close()
    missed = [t.name for t in trials if not t.heard_full]
    assert not missed, f"not heard at the full rate before distance < R: {missed}"
    assert all(t.distance_r_reached for t in trials)
    # each began outside the other's block: the first full-rate state came on the way in
    assert all(t.heard_full[0] < _block_width(side_rad) * math.sqrt(2) for t in trials)


FAR_SCENARIO = """
name = "far"
[surface]
kind = "torus"
[law]
sensing_radius = 0.6
safe_radius = 0.4
[target]
omega0 = [0.0, 0.0]
[robots]
count = 3
[[robots.initial]]
id = 0
x = [8.0, 0.0, 0.0]
omega = [0.0, 0.0]
[[robots.initial]]
id = 1
x = [8.0, 0.0, 0.0]
omega = [0.6, 0.0]
[[robots.initial]]
id = 2
x = [8.0, 0.0, 0.0]
omega = [9.0, 9.0]
[swarm]
id = "far"
publish_rate_hz = 25.0
neighbour_timeout_s = 0.5
neighbourhood_slow_rate_hz = 5.0
neighbourhood_cell_rad = 1.2
"""


def test_an_agent_in_a_far_cell_hears_only_the_slow_copies(endpoint: str) -> None:
    """Robot 2 runs as an agent 9 rad (many cells) from robots 0 and 1, which the test plays."""
    scenario = loads_scenario(FAR_SCENARIO)
    assert scenario.swarm.neighbourhood_cell_rad == pytest.approx(1.2)
    duration_s = 3.0
    cfg = AgentConfig(robot_id=2, scenario=scenario, duration_s=duration_s, publish_rate_hz=25.0)
    drift = (-1.0, 1.0)  # the torus default m
    with zenoh.open(zenoh_config(connect=[endpoint])) as agent_session, \
            zenoh.open(zenoh_config(connect=[endpoint])) as others:
        clock = SwarmClock(time.time() + 1.0)
        stop = threading.Event()
        result: list[object] = []
        thread = threading.Thread(target=lambda: result.append(run_agent(cfg, agent_session, clock, stop)))
        thread.start()
        try:
            schemes = {i: CellScheme("far", i, 1.2, 0.6, 5.0) for i in (0, 1)}
            outs = {i: CellSubscriptions(others, s, 16, 0.5) for i, s in schemes.items()}
            seq = 0
            slow_sent = full_sent = 0
            while (t := clock.now()) < duration_s:
                seq += 1
                for i, start in ((0, (0.0, 0.0)), (1, (0.6, 0.0))):
                    omega = (start[0] + max(t, 0.0) * drift[0], start[1] + max(t, 0.0) * drift[1])
                    msg = wire.RobotState(i, seq, max(t, 0.0), omega, drift, 0.05)
                    for key in schemes[i].publish_keys(omega, max(t, 0.0), drift, t):
                        outs[i].put(key, msg.to_bytes())
                        if wire.keys.is_omega_slow(key):
                            slow_sent += 1
                        else:
                            full_sent += 1
                time.sleep(1.0 / 25.0)
            thread.join(timeout=10.0)
        finally:
            stop.set()
            thread.join(timeout=10.0)
            for out in outs.values():
                out.close()
    counters = result[0]
    delivered = counters.states_delivered  # type: ignore[attr-defined]
    # every slow copy sent while the agent listened, none of the full-rate ones
    assert full_sent > 4 * slow_sent > 0
    assert 0.6 * slow_sent <= delivered <= slow_sent
    assert counters.states_duplicate == 0  # type: ignore[attr-defined]
    assert counters.messages_rx == delivered  # type: ignore[attr-defined]
