"""The start-up sequence's fly-to-start phase on the virtual clock, bytes in / bytes out."""

from __future__ import annotations

import numpy as np
import pytest
from mavlink_harness import SimVehicle, pump_startup

from bridge.startup import Phase, StartupConfig, StartupSequence
from swarm.barrier import describe_missing

CFG = StartupConfig(takeoff_alt_m=5.0, fly_to_start=True, start_speed_xy_m_s=4.0, start_gain_1_s=1.5)
PATH_NED = np.array([[0.0, 0.0, -6.0], [8.0, 0.0, -6.0], [8.0, 0.0, -4.0]])  # climb, leg north, descend


@pytest.mark.parametrize("profile", ["ardupilot", "px4"])
def test_no_arming_before_the_path_then_ready_only_at_the_start_point(profile: str) -> None:
    v = SimVehicle(profile, prearm_delay_s=0.0)
    seq = pump_startup(v, CFG, 4.0)
    assert seq.phase == Phase.ARM and not v.profile.armed  # no path yet: stays on the ground
    seq.set_start_path(PATH_NED, takeoff_alt_m=6.0)
    seq = pump_startup(v, CFG, 30.0, agent_vel_ned=(0.0, 5.0, 0.0), seq=seq)
    phases = [e.text for e in seq.events if e.text.startswith("->")]
    assert phases[-2:] == ["-> fly_to_start", "-> stream"]
    assert seq.phase == Phase.STREAM
    # The agent's east 5 m/s streams after the hold: the vehicle left the start point eastwards.
    assert v.fleet.pos_ned_m[0, 0] == pytest.approx(8.0, abs=0.3)
    assert v.fleet.pos_ned_m[0, 1] > 1.0


def test_the_hold_is_what_makes_it_ready() -> None:
    v = SimVehicle("ardupilot", prearm_delay_s=0.0)
    seq = StartupSequence(CFG)
    seq.set_start_path(PATH_NED, takeoff_alt_m=6.0)
    seq = pump_startup(v, CFG, 60.0, seq=seq)
    start_t = next(e.t for e in seq.events if e.text == "-> fly_to_start")
    ready_t = next(e.t for e in seq.events if e.text == "-> stream")
    # 8 m at <= 4 m/s and 2 m down at <= 1 m/s, then the 1 s hold
    assert ready_t - start_t >= 8.0 / 4.0 + 2.0 / 1.0 + CFG.start_hold_s
    assert np.linalg.norm(v.fleet.pos_ned_m[0] - PATH_NED[-1]) < CFG.start_tolerance_m


def test_a_vehicle_found_in_the_air_resumes_without_flying_back() -> None:
    v = SimVehicle("ardupilot", prearm_delay_s=0.0)
    first = StartupSequence(CFG)
    first.set_start_path(PATH_NED, takeoff_alt_m=6.0)
    pump_startup(v, CFG, 40.0, agent_vel_ned=(0.0, 3.0, 0.0), seq=first)
    assert first.phase == Phase.STREAM
    # A restarted bridge: a new sequence, the vehicle flying elsewhere.
    again = StartupSequence(CFG)
    again.set_start_path(PATH_NED, takeoff_alt_m=6.0)
    again = pump_startup(v, CFG, 3.0, agent_vel_ned=(0.0, 3.0, 0.0), seq=again)
    assert "-> fly_to_start" not in [e.text for e in again.events]
    assert again.phase == Phase.STREAM


def test_the_progress_line_says_flying_to_start() -> None:
    text = describe_missing({("vehicle", 3), ("vehicle", 2)}, {3: "fly_to_start (12 m)", 2: "takeoff"})
    assert text == "bridge: vehicle 2 in takeoff, vehicle 3: flying to start (12 m)"
