"""A swarm clock disciplined to the target's (issue 9): stepped before the process acts, slewed
after (never backwards, never a jump), an offset within its error left alone, and a bound that
covers what is left."""

from __future__ import annotations

import time

import pytest

from swarm.clock import RATE_BOUND, SLEW_RATE, PendingEpochClock, SwarmClock


def test_a_correction_before_the_start_is_a_step() -> None:
    clock = SwarmClock(time.time(), offset_s=0.3)  # this machine's clock 0.3 s ahead
    before = clock.now()
    assert clock.discipline(-0.3, 0.001)
    assert clock.now() - before == pytest.approx(-0.3, abs=0.01)
    assert clock.correction_s == -0.3
    assert clock.reference_now() - clock.wall_now() == pytest.approx(-0.3, abs=1e-3)  # two readings
    bound = clock.reference_bound_s()
    assert bound is not None and 0.001 <= bound < 0.0011


def test_an_offset_within_its_error_is_not_corrected_and_the_bound_covers_it() -> None:
    clock = SwarmClock(time.time())
    assert not clock.discipline(0.0008, 0.001)
    assert clock.correction_s == 0.0 and clock.corrections == 0
    bound = clock.reference_bound_s()
    assert bound is not None and bound >= 0.0018
    # after a step, a later reading within its error of the aim leaves the aim alone
    assert clock.discipline(-0.3, 0.002)
    assert not clock.discipline(-0.301, 0.0015)
    assert clock.correction_s == -0.3 and clock.corrections == 1


def test_once_running_a_correction_is_slewed_never_a_jump_nor_backwards() -> None:
    clock = SwarmClock(time.time())
    clock.hold_steps()
    readings = [clock.now()]
    assert clock.discipline(-0.3, 0.001)
    for _ in range(50):
        readings.append(clock.now())
        time.sleep(0.002)
    steps = [b - a for a, b in zip(readings, readings[1:], strict=False)]
    assert min(steps) >= 0.0  # monotonic
    applied = clock.correction_s
    assert -0.3 < applied < 0.0
    assert applied >= -SLEW_RATE * 1.0  # at most SLEW_RATE per second since the measurement
    # what the slew has still to apply is in the bound
    bound = clock.reference_bound_s()
    assert bound is not None and bound >= 0.3 + applied + 0.001 - 1e-9


def test_the_bound_grows_with_the_age_of_the_measurement() -> None:
    clock = SwarmClock(time.time())
    clock.discipline(0.0, 0.001)
    first = clock.reference_bound_s()
    time.sleep(0.05)
    later = clock.reference_bound_s()
    assert first is not None and later is not None
    assert later - first == pytest.approx(RATE_BOUND * 0.05, rel=0.5)


def test_a_pending_clock_steps_until_its_epoch_is_known_then_slews() -> None:
    clock = PendingEpochClock(offset_s=0.2)
    assert clock.discipline(-0.2, 0.001)  # before the epoch: a step
    clock.hold_steps_once_known()
    clock.set_epoch(clock.reference_now())
    assert clock.now() == pytest.approx(0.0, abs=0.01)
    assert clock.discipline(-0.25, 0.001)  # the epoch is known: slewed
    assert clock.correction_s > -0.2 - 0.001
    with pytest.raises(ValueError, match="clock discipline"):
        clock.discipline(float("nan"), 0.001)


def test_an_estimates_stamp_is_corrected_by_its_senders_offset_and_its_timeout_adds_the_error() -> None:
    from agent.agent import Agent, AgentConfig
    from swarm import messages as wire
    from swarm.scenario import load_scenario

    scenario = load_scenario("scenarios/paper-torus-estimator.toml")
    listener = next(i for i in scenario.robots.ids if i not in (0, 7, 14))  # estimates Omega*
    agent = Agent(AgentConfig(robot_id=listener, scenario=scenario, duration_s=60.0), lambda k, p: None)
    sender = agent.estimator_neighbours[0]
    # the sender's clock reads 0.3 s ahead of this agent's, measured to +- 2 ms
    agent.clock_offsets.add(sender, 10.0, 10.3 + 0.002, 10.004)
    agent.clock_bounds.refresh(10.004)
    offset_s, error_s = agent.clock_bounds.correction(sender)
    assert offset_s == pytest.approx(0.3, abs=1e-9)
    assert error_s == pytest.approx(0.002, abs=5e-4)  # aged to the next refresh
    stamp = wire.EstimateState(sender, 1, 10.3, (0.1, 0.2))
    agent.on_estimate(stamp.to_bytes(), stamp.key(scenario.swarm.id), 10.01)
    agent._take_inbox(10.5)
    assert agent.estimates[sender][1] == pytest.approx(10.0)  # on this agent's clock
    timeout = agent.cfg.neighbour_timeout_s
    agent._drop_stale(10.0 + timeout - error_s / 2)  # may be older than the timeout: dropped
    assert sender not in agent.estimates
