"""The agent's diagnostics and stats over a real router: every one published, in order.

``agent.agent.run`` hands Diagnostics (10 Hz) and ProcessStats (1 Hz) to a publisher thread that
drains its outbox on a timer (BLOCK congestion control, so a congested router never holds up the
loop). A real agent on a real client session runs for a couple of seconds beside a neighbour
played by the test; a second session counts what arrives: consecutive sequence numbers from 1,
every diagnostics period covered, the run's last tick among them, and none dropped.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest
import zenoh
from support import running_router

from agent.agent import AgentConfig, AgentCounters
from agent.agent import run as run_agent
from swarm import messages as wire
from swarm.clock import SwarmClock
from swarm.scenario import loads_scenario
from swarm.zenoh_session import zenoh_config

SCENARIO = """
[surface]
kind = "torus"
[law]
sensing_radius = 0.6
safe_radius = 0.4
[target]
omega0 = [0.0, 0.0]
[robots]
count = 2
[[robots.initial]]
id = 0
x = [8.0, 0.0, 0.0]
omega = [0.0, 0.0]
[[robots.initial]]
id = 1
x = [8.0, 0.0, 0.0]
omega = [1.5, 0.0]
[swarm]
id = "outbox"
neighbourhood_cell_rad = 0.0
"""


@pytest.fixture
def endpoint() -> Iterator[str]:
    with running_router() as where:
        yield where


def test_every_diagnostics_and_stats_message_is_published_in_order(endpoint: str) -> None:
    scenario = loads_scenario(SCENARIO)
    duration_s = 2.5
    cfg = AgentConfig(robot_id=0, scenario=scenario, duration_s=duration_s, measure_clocks=False)
    diagnostics: list[wire.Diagnostics] = []
    stats: list[wire.ProcessStats] = []
    lock = threading.Lock()

    def on_diag(sample: Any) -> None:
        with lock:
            diagnostics.append(wire.Diagnostics.from_bytes(sample.payload.to_bytes(), str(sample.key_expr)))

    def on_stats(sample: Any) -> None:
        with lock:
            stats.append(wire.ProcessStats.from_bytes(sample.payload.to_bytes()))

    with zenoh.open(zenoh_config(connect=[endpoint])) as agent_session, \
            zenoh.open(zenoh_config(connect=[endpoint])) as watcher:
        subs = [
            watcher.declare_subscriber(wire.keys.diag_all("outbox"), on_diag),
            watcher.declare_subscriber(wire.keys.stats_all("outbox"), on_stats),
        ]
        neighbour = watcher.declare_publisher(wire.keys.omega("outbox", 1))
        clock = SwarmClock(time.time() + 1.0)
        result: list[AgentCounters] = []
        thread = threading.Thread(target=lambda: result.append(run_agent(cfg, agent_session, clock)))
        thread.start()
        seq = 0
        while thread.is_alive() and clock.now() < duration_s:  # robot 1, still in the drifting frame
            t = max(clock.now(), 0.0)
            seq += 1
            state = wire.RobotState(1, seq, t, (1.5 - t, t), (-1.0, 1.0), 0.05)
            neighbour.put(state.to_bytes())
            time.sleep(0.04)
        thread.join(timeout=30.0)
        assert not thread.is_alive() and result, "the agent did not finish"
        deadline = time.monotonic() + 5.0
        expected = int(duration_s * cfg.diagnostics_rate_hz) - 1
        queued = result[0].diagnostics_queued  # what the loop handed the publisher thread
        while time.monotonic() < deadline:
            with lock:
                if len(diagnostics) >= expected and len(stats) >= 2 and len(diagnostics) + len(stats) >= queued:
                    break
            time.sleep(0.05)
        for sub in subs:
            sub.undeclare()
        neighbour.undeclare()
    counters = result[0]
    assert counters.diagnostics_dropped == 0
    with lock:
        # each one queued was sent and arrived, once (the agent's exit line reports the counts)
        assert counters.diagnostics_sent == counters.diagnostics_queued, counters
        assert len(diagnostics) + len(stats) == counters.diagnostics_queued, (len(diagnostics), len(stats), counters)
        diag_seqs = [d.seq for d in diagnostics]
        assert diag_seqs == list(range(1, len(diag_seqs) + 1)), diag_seqs
        assert len(diag_seqs) >= expected, f"{len(diag_seqs)} diagnostics, expected >= {expected}"
        # the run's last tick sends its diagnostics whatever the rate: it must arrive too
        assert diagnostics[-1].t_s > duration_s - 1.5 / cfg.control_rate_hz, diagnostics[-1].t_s
        stats_seqs = [s.seq for s in stats]
        assert stats_seqs == list(range(1, len(stats_seqs) + 1)) and len(stats_seqs) >= 2, stats_seqs
