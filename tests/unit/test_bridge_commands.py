"""The bridge's treatment of an agent's command: latency compensation and the command-age counters
(bytes-free: VehicleLink with a clock we drive; no vehicle needs to answer)."""

from __future__ import annotations

import numpy as np
import pytest

from bridge.bridge import MAX_EXTRAPOLATION_S, VehicleLink, VehicleLinkConfig
from bridge.startup import Phase


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _link(compensate: bool = True) -> tuple[VehicleLink, Clock]:
    clock = Clock()
    # udpout opens a socket without anyone listening; the vehicle side is not exercised here
    cfg = VehicleLinkConfig(
        robot_id=0, url="udpout:127.0.0.1:9", latency_compensation=compensate, agent_timeout_s=1.0
    )
    link = VehicleLink(cfg, clock)
    link.sequence.phase = Phase.STREAM  # as after a start-up sequence: the agent's command is flown
    return link, clock


def _enu(ned: np.ndarray) -> np.ndarray:
    return np.array([ned[1], ned[0], -ned[2]])


def test_a_command_is_extrapolated_over_its_age_with_the_rate_of_the_last_two() -> None:
    link, clock = _link()
    try:
        link.on_command([1.0, 0.0, 0.5], t_received=1.000, t_sent=0.990)
        link.on_command([1.0, 1.0, 0.5], t_received=1.050, t_sent=1.040)  # +20 m/s^2 in y
        clock.t = 1.070  # 30 ms after the agent sent it
        sent = _enu(link.commanded_ned_m_s(clock.t))
        np.testing.assert_allclose(sent, [1.0, 1.0 + 0.030 * 20.0, 0.5], atol=1e-9)
        assert link.stats.command_ages == 1
        assert link.stats.command_age_mean_s == pytest.approx(0.030)
        assert link.stats.command_age_max_s == pytest.approx(0.030)
    finally:
        link.close()


def test_without_compensation_the_command_goes_out_as_received() -> None:
    link, clock = _link(compensate=False)
    try:
        link.on_command([1.0, 0.0, 0.5], 1.000, 0.990)
        link.on_command([1.0, 1.0, 0.5], 1.050, 1.040)
        clock.t = 1.070
        np.testing.assert_allclose(_enu(link.commanded_ned_m_s(clock.t)), [1.0, 1.0, 0.5], atol=1e-12)
        assert link.stats.command_ages == 1  # the age is measured either way
    finally:
        link.close()


def test_extrapolation_is_bounded_and_needs_two_recent_commands() -> None:
    link, clock = _link()
    try:
        link.on_command([0.0, 0.0, 0.0], 1.000, 0.990)
        clock.t = 1.05
        np.testing.assert_allclose(link.commanded_ned_m_s(clock.t), 0.0)  # one command: no rate
        link.on_command([0.0, 1.0, 0.0], 1.100, 1.090)  # 0.1 s later: 10 m/s^2
        clock.t = 1.090 + 0.9  # the agent went quiet for 0.9 s (still inside its timeout)
        sent = _enu(link.commanded_ned_m_s(clock.t))
        np.testing.assert_allclose(sent, [0.0, 1.0 + MAX_EXTRAPOLATION_S * 10.0, 0.0], atol=1e-9)
        # commands further apart than the bound give no rate
        link.on_command([0.0, 5.0, 0.0], 2.500, 2.490)
        clock.t = 2.52
        np.testing.assert_allclose(_enu(link.commanded_ned_m_s(clock.t)), [0.0, 5.0, 0.0], atol=1e-12)
    finally:
        link.close()


def test_a_command_without_a_send_time_is_not_compensated() -> None:
    link, clock = _link()
    try:
        link.on_command([1.0, 0.0, 0.0], 1.0)
        link.on_command([2.0, 0.0, 0.0], 1.05)
        clock.t = 1.1
        np.testing.assert_allclose(_enu(link.commanded_ned_m_s(clock.t)), [2.0, 0.0, 0.0])
        assert link.stats.command_ages == 0
    finally:
        link.close()


def test_a_malformed_command_is_counted_and_the_last_good_one_kept() -> None:
    link, clock = _link()
    try:
        link.on_command([1.0, 2.0, 0.5], 1.000, 0.990)
        bad = (
            [np.nan, 0.0, 0.0], [0.0, np.inf, 0.0], [1.0, 2.0], [1.0, 2.0, 3.0, 4.0], "abc", "123",
            [[1.0, 2.0, 3.0]], None,
        )  # fmt: skip
        for command in bad:
            link.on_command(command, 1.010, 1.000)  # type: ignore[arg-type]
        assert link.stats.dropped["command_invalid"] == len(bad)
        assert link.stats.commands_received == 1
        clock.t = 1.02
        sent = link.commanded_ned_m_s(clock.t)
        assert all(type(v) is float for v in sent)
        np.testing.assert_allclose(_enu(sent), [1.0, 2.0, 0.5], atol=1e-12)
    finally:
        link.close()


def _streaming_link() -> tuple[VehicleLink, Clock]:
    link, clock = _link()
    v = link.sequence.vehicle
    v.autopilot, v.armed, v.custom_mode = "ardupilot", True, link.sequence._wanted_mode
    return link, clock


def _run(link: VehicleLink, clock: Clock, until_s: float, commands_at: list[float]) -> list[float]:
    """Drive the link as the bridge's loop does (tick when due, or at once on a command); the
    times at which it sent a setpoint."""
    sent: list[float] = []
    pending = sorted(commands_at)
    due = 0.0
    for _ in range(100_000):  # bounded: a link whose next due time stops advancing fails, not hangs
        if clock.t >= until_s:
            break
        # a real clock has moved on by the next pass (a due time rounded to now is met then)
        clock.t = max(clock.t + 1e-6, min([due, *pending[:1]]))
        if pending and clock.t >= pending[0]:
            link.on_command([1.0, 0.0, 0.0], t_received=clock.t, t_sent=clock.t)
            pending.pop(0)
        link.sequence.vehicle.last_heartbeat_t = clock.t  # the vehicle is heard
        before = link.stats.setpoints_sent
        due = link.tick(clock.t)
        if link.stats.setpoints_sent > before:
            sent.append(clock.t)
    else:
        raise AssertionError(f"the link's due times stopped advancing at t = {clock.t}")
    return sent


def test_commands_at_the_stream_rate_with_jitter_go_out_once_each_and_at_once() -> None:
    link, clock = _streaming_link()
    try:
        rng = np.random.default_rng(3)
        # 20 Hz commands (the stream's rate), each up to 10 ms late or early
        commands = [1.0 + 0.05 * k + float(rng.uniform(-0.01, 0.01)) for k in range(40)]
        sent = _run(link, clock, commands[-1] + 0.001, commands)
        after = [t for t in sent if t >= commands[0]]
        assert after == commands  # no repeat in between, and none held behind one
    finally:
        link.close()


def test_without_new_commands_the_latest_is_repeated_after_one_and_a_half_periods_then_every_period() -> None:
    link, clock = _streaming_link()
    try:
        sent = _run(link, clock, 1.5, [1.0])
        after = [t - 1.0 for t in sent if t >= 1.0]
        assert after[0] == 0.0 and after[1] == pytest.approx(0.075)  # the command, its first repeat
        assert len(after) >= 10
        np.testing.assert_allclose(np.diff(after[1:]), 0.05, atol=1e-9)  # then 20 Hz
    finally:
        link.close()
