"""An agent hears the initial-state announcements robots publish before the epoch."""

from __future__ import annotations

from swarm.scenario import loads_scenario

_SCENARIO = """
name = "announce"
[law]
sensing_radius = 0.6
safe_radius = 0.4
[robots]
count = 3
"""


def test_announcements_before_the_epoch_are_heard_not_rejected_as_from_the_future() -> None:
    """Robots announce their initial state stamped t = 0 for seconds before the epoch; a receiver
    whose clock reads -3 s must take it (it was rejected as from_future, ~600 per agent per run)."""
    from agent.agent import Agent, AgentConfig

    scenario = loads_scenario(_SCENARIO)
    sent: list[tuple[str, bytes]] = []
    sender = Agent(AgentConfig(robot_id=1, scenario=scenario, duration_s=1.0), lambda k, p: sent.append((k, p)))
    receiver = Agent(AgentConfig(robot_id=0, scenario=scenario, duration_s=1.0), lambda key, payload: None)
    for _ in range(5):
        sender.publish_initial(0.0)
    for key, payload in sent:
        receiver.on_robot_state(payload, key, -3.0, -3.05)
    assert receiver.rejects.as_dict() == {}
    assert receiver.counters.messages_rx == 5
