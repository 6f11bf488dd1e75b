"""An ideal vehicle's VelocityCommand goes out while someone subscribes to it, over a real router.

With ideal vehicles the agent integrates x itself and its command is for inspection only, so
``agent.agent.run`` follows the command publisher's matching status (Zenoh's matching listener)
and puts a command only while a subscriber matches: a put nobody hears still costs the tick a
call into Zenoh. A real agent on a real client session runs 3.5 s; a second session subscribes
to ``.../cmd/*`` from t = 1 s to t = 2 s. The commands must arrive in that window, with
consecutive sequence numbers, and the agent must count as unsent the publication slots before
and after it (the exit line's "commands unsent").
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
count = 1
[[robots.initial]]
id = 0
x = [8.0, 0.0, 0.0]
omega = [0.0, 0.0]
[swarm]
id = "watched"
neighbourhood_cell_rad = 0.0
"""


@pytest.fixture
def endpoint() -> Iterator[str]:
    with running_router() as where:
        yield where


def test_commands_go_out_only_while_a_subscriber_matches(endpoint: str) -> None:
    scenario = loads_scenario(SCENARIO)
    duration_s, watch_from, watch_to = 3.5, 1.0, 2.0
    cfg = AgentConfig(robot_id=0, scenario=scenario, duration_s=duration_s, measure_clocks=False)
    commands: list[tuple[wire.VelocityCommand, float]] = []
    lock = threading.Lock()

    with zenoh.open(zenoh_config(connect=[endpoint])) as agent_session, \
            zenoh.open(zenoh_config(connect=[endpoint])) as watcher:
        clock = SwarmClock(time.time() + 1.0)

        def on_command(sample: Any) -> None:
            command = wire.VelocityCommand.from_bytes(sample.payload.to_bytes(), str(sample.key_expr))
            with lock:
                commands.append((command, clock.now()))

        result: list[AgentCounters] = []
        thread = threading.Thread(target=lambda: result.append(run_agent(cfg, agent_session, clock)))
        thread.start()
        clock.sleep_until(watch_from)
        sub = watcher.declare_subscriber(wire.keys.cmd_all("watched"), on_command)
        clock.sleep_until(watch_to)
        sub.undeclare()
        thread.join(timeout=30.0)
        assert not thread.is_alive() and result, "the agent did not finish"
    counters = result[0]
    slot = 1.0 / cfg.publish_rate_hz
    with lock:
        assert len(commands) >= 0.5 * (watch_to - watch_from) / slot, f"{len(commands)} commands in the window"
        seqs = [c.seq for c, _ in commands]
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), seqs  # none lost while heard
        assert seqs[0] == 1, "commands were put before anyone subscribed"
        assert all(watch_from <= heard <= watch_to + 0.5 for _, heard in commands), commands
        assert all(c.robot_id == 0 for c, _ in commands)
    # unsent: the slots before the window and, once the router has told the agent, after it
    before = watch_from / slot
    after = (duration_s - watch_to) / slot
    assert counters.commands_unwatched >= before + 0.4 * after, counters
    assert counters.commands_unwatched + len(commands) <= (duration_s + slot) / slot, counters
