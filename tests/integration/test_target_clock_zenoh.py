"""One swarm clock across hosts (issue 9): an agent whose machine's clock is 0.3 s ahead
disciplines its swarm clock to the target's over real Zenoh before the epoch, so it starts where
the scenario puts it at t = 0 on the target's clock, and stamps what it sends on that clock.

In process: a router, the target's side (its clock queryable and the epoch announcement, as
``cgvf-target`` serves them) on one session, ``agent.agent.run`` with a
``PendingEpochClock(offset_s=0.3)`` (what ``cgvf-agent --clock-offset-s 0.3`` makes) on another,
and this test's subscriber dating every state the agent publishes on the target's clock.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator

import numpy as np
import pytest
import support
import zenoh

from agent.agent import Agent, AgentConfig, run
from lab.router import run_router
from swarm import messages as wire
from swarm.barrier import EpochAnnouncer, ReadyWatcher
from swarm.clock import PendingEpochClock
from swarm.clock_sync import serve_target_clock
from swarm.scenario import loads_scenario
from swarm.zenoh_session import free_tcp_port, tcp_endpoint, zenoh_config

SCENARIO = """
name = "target-clock"
[swarm]
id = "tclock"
[surface]
kind = "torus"
[law]
k = 0.6
c = 3.0
sensing_radius = 0.6
safe_radius = 0.4
[target]
omega0 = [0.0, 0.0]
[robots]
count = 3
seed = 3
[run]
duration_s = 3.0
"""
OFFSET_S = 0.3
LEAD_S = 1.5
DEADLINE_S = 30.0


@pytest.fixture
def router_endpoint() -> Iterator[str]:
    endpoint = tcp_endpoint(free_tcp_port())
    stop, ready = threading.Event(), threading.Event()
    thread = threading.Thread(
        target=run_router, args=([endpoint], stop), kwargs={"on_ready": ready.set}, daemon=True
    )
    thread.start()
    assert ready.wait(10.0), "router did not open"
    yield endpoint
    stop.set()
    thread.join(10.0)


def test_an_agent_with_a_wrong_clock_starts_where_the_target_clock_says(router_endpoint: str) -> None:
    scenario = loads_scenario(SCENARIO)
    swarm = scenario.swarm.id
    cfg = AgentConfig(robot_id=0, scenario=scenario, duration_s=2.0, measure_clocks=True)
    heard: list[tuple[float, wire.RobotState]] = []  # (target's swarm time at receipt, the state)
    target_clock = PendingEpochClock()
    agent_clock = PendingEpochClock(start_timeout_s=DEADLINE_S, offset_s=OFFSET_S)
    stop = threading.Event()
    conf = zenoh_config(mode="client", connect=[router_endpoint])
    with zenoh.open(conf) as target_session, zenoh.open(conf) as agent_session:
        server = serve_target_clock(target_session, swarm, target_clock)

        def on_state(sample: zenoh.Sample) -> None:
            heard.append((target_clock.now(), wire.RobotState.from_bytes(sample.payload.to_bytes())))

        states = target_session.declare_subscriber(wire.keys.omega_all(swarm), on_state)
        watcher = ReadyWatcher(target_session, swarm)
        result: dict[str, object] = {}
        thread = threading.Thread(
            target=lambda: result.setdefault("counters", run(cfg, agent_session, agent_clock, stop)),
            daemon=True,
        )
        thread.start()
        try:
            # the agent declares itself ready only once it has measured the target's clock
            assert support.wait_for(lambda: ("agent", 0) in watcher.ready, DEADLINE_S, 0.02)
            assert agent_clock.corrections >= 1
            assert abs(agent_clock.correction_s + OFFSET_S) < 0.02, agent_clock.correction_s
            epoch = target_clock.wall_now() + LEAD_S
            target_clock.set_epoch(epoch)
            announcer = EpochAnnouncer(target_session, swarm, epoch)
            thread.join(DEADLINE_S)
            assert not thread.is_alive(), "the agent did not finish"
            announcer.close()
        finally:
            stop.set()
            thread.join(5.0)
            watcher.close()
            states.undeclare()
            server.close()
    assert "counters" in result
    bound = agent_clock.reference_bound_s()
    assert bound is not None and bound < 0.02, bound
    assert agent_clock.correction_s == pytest.approx(-OFFSET_S, abs=bound)

    running = [(t_true, msg) for t_true, msg in heard if msg.robot_id == 0 and msg.t_send > 0.0]
    assert running, f"no state after t = 0 among {len(heard)}"
    # every stamp is on the target's clock: received (on the target's clock) after it was sent,
    # a little. Undisciplined, a clock 0.3 s ahead stamps 0.3 s into the target's future.
    lags = np.array([t_true - msg.t_send for t_true, msg in running])
    assert lags.min() > -0.02 and np.median(lags) < 0.1, (lags.min(), np.median(lags))
    # so the first states, stamped on the target's clock, are where the scenario puts robot 0 at
    # that instant: the initial Omega carried by the drift (the law has had a few ticks only)
    reference = Agent(cfg, lambda key, payload: None)  # the scenario's start and drift, as agents read them
    omega0, drift = reference.omega0_of[0], reference.drift
    for _, msg in running[:3]:
        start = np.array(msg.omega_rad) - msg.t_send * drift
        assert np.linalg.norm(start - omega0) < 0.03, (msg.t_send, start, omega0)
