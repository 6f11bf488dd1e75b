"""What is announced before the epoch, stamped t = 0, is heard by every receiver, not rejected.

Between the start barrier and swarm time 0 the target broadcasts Omega*(0) stamped t = 0
(target.target.run) and the robots their initial states (Agent.publish_initial); a receiver's
clock reads up to -EPOCH_LEAD_S then. Judged against the raw clock, every such message older
than the clock tolerance was counted ``from_future``: 10 target broadcasts per agent in every
paper run, shown summed over the agents in the launcher's "rejected" figure.
"""

from __future__ import annotations

import pytest

from swarm import messages as wire
from swarm.scenario import loads_scenario
from target.target import TargetProcessConfig, target_state

_SCENARIO = """
name = "pre-epoch"
[law]
sensing_radius = 0.6
safe_radius = 0.4
[robots]
count = 3
"""


@pytest.mark.parametrize("now_s", [-1.9, -5.0, -1.0e6])  # in the lead, waiting, epoch unknown
def test_decode_or_count_takes_a_t0_announcement_before_the_epoch(now_s: float) -> None:
    rejects, guard = wire.RejectCounter(), wire.SequenceGuard()
    cfg = TargetProcessConfig(loads_scenario(_SCENARIO), rate_hz=10.0, duration_s=1.0)
    announcement = target_state(cfg, 1, 0.0)
    got = wire.decode_or_count(wire.TargetState, announcement.to_bytes(), None, rejects, guard, now_s)
    assert got == announcement
    assert rejects.as_dict() == {}


def test_before_the_epoch_a_stamp_beyond_t0_plus_the_tolerance_is_still_from_the_future() -> None:
    rejects, guard = wire.RejectCounter(), wire.SequenceGuard()
    forged = wire.TargetState(2**32 - 1, 1.0 + 2 * wire.FUTURE_TOLERANCE_S, (0.0, 0.0), (0.0, 0.0))
    assert wire.decode_or_count(wire.TargetState, forged.to_bytes(), None, rejects, guard, -1.9) is None
    assert rejects.as_dict() == {"from_future": 1}
    assert guard.last("target") is None  # the forged number never reached the guard


def test_an_agent_hears_the_targets_pre_epoch_broadcasts() -> None:
    """The target broadcasts at 10 Hz through the 2 s lead before t = 0: none is a reject."""
    from agent.agent import Agent, AgentConfig

    scenario = loads_scenario(_SCENARIO)
    cfg = TargetProcessConfig(scenario, rate_hz=10.0, duration_s=1.0)
    agent = Agent(AgentConfig(robot_id=0, scenario=scenario, duration_s=1.0), lambda key, payload: None)
    key = wire.keys.target(scenario.swarm.id)
    for seq in range(1, 21):
        t_receive_s = -2.0 + 0.1 * (seq - 1)
        agent.on_target_state(target_state(cfg, seq, 0.0).to_bytes(), key, t_receive_s, t_receive_s - 0.1)
    assert agent.rejects.as_dict() == {}
    assert agent.counters.messages_rx == 20


def test_the_recorder_takes_the_announcements_and_rejects_none() -> None:
    """The recorder keeps each robot's t = 0 announcement as its Omega(0) and counts no reject."""
    from recorder.recorder import Recording

    recording = Recording([0, 1])
    for robot_id in (0, 1):
        for seq in range(1, 6):
            state = wire.RobotState(robot_id, seq, 0.0, (0.1 * robot_id, 0.0), (0.0, 0.0), 0.5)
            recording.on_robot_state(state.to_bytes(), state.key("demo"), -1.9 + 0.1 * seq)
    recording.drain()
    assert recording.rejects.as_dict() == {}
    assert recording.announced_omega0 == {0: (0.0, 0.0), 1: (0.1, 0.0)}
