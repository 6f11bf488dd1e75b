"""``cgvf check`` (lab.check) and ``[target] time_scale``: demands against the vehicles' limits."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cgvf.law import target_rate
from lab.check import Demands, check_lines, demands, profile_limits, suggested_time_scale
from swarm.scenario import loads_scenario, scenario_to_toml

ROOT = Path(__file__).resolve().parents[2]
MAVLINK = (ROOT / "scenarios/paper-torus-mavlink.toml").read_text().replace("count = 22", "count = 3")
SITL = MAVLINK.replace(
    '[mavlink]\nprofile = "ardupilot"', '[mavlink]\nprofile = "ardupilot"\nurl = "tcp:127.0.0.1:{sitl}"'
)
PAPER_FORMED = Demands(8.0, 10.0, 2.0, 2.0)  # what the reference simulator gives for the paper's torus


def test_stock_arducopter_cannot_fly_the_papers_pace_and_is_told_what_to_change() -> None:
    lines = check_lines(loads_scenario(SITL), lambda s: (PAPER_FORMED, PAPER_FORMED))
    assert lines[0].startswith(
        "infeasible: demands horizontal acceleration 10 m/s^2, ArduCopter stock WPNAV_ACCEL allows 2.5"
    )
    # s^2 10 <= 0.8 * 2.5 and s^2 2 <= 0.8 * 1 (WPNAV_ACCEL_Z) and s 2 <= 0.8 * 1.5: s = 0.44
    assert (
        "set [target] time_scale = 0.44 or raise WPNAV_ACCEL and WPNAV_SPEED_DN and WPNAV_ACCEL_Z" in lines[0]
    )


def test_the_simhosts_ideal_lag_flies_it_and_ideal_vehicles_have_no_limits() -> None:
    ideal_lag = loads_scenario(MAVLINK)  # the shipped scenario: dynamics = "ideal-lag"
    autopilot = loads_scenario(MAVLINK.replace('dynamics = "ideal-lag"', 'dynamics = "autopilot"'))
    assert check_lines(autopilot, lambda s: (PAPER_FORMED, PAPER_FORMED))[0].startswith("infeasible")
    assert (
        check_lines(ideal_lag, lambda s: (PAPER_FORMED, PAPER_FORMED))[0]
        == "ok: the simhost's ideal-lag vehicle flies it"
    )
    ideal = loads_scenario((ROOT / "scenarios/paper-torus.toml").read_text())
    assert check_lines(ideal, lambda s: (PAPER_FORMED, PAPER_FORMED))[0].startswith("ok")


def test_px4_limits_come_from_its_parameters() -> None:
    scenario = loads_scenario(SITL.replace('profile = "ardupilot"', 'profile = "px4"'))
    limits = profile_limits(scenario.mavlink, "px4")
    assert limits.accel_xy == (3.0, "MPC_ACC_HOR") and limits.speed_xy == (12.0, "MPC_XY_VEL_MAX")
    assert suggested_time_scale(PAPER_FORMED, limits) == pytest.approx(0.48)


def test_time_scale_slows_the_target_and_round_trips() -> None:
    scenario = loads_scenario(SITL + "\n")  # default time_scale 1
    slow = loads_scenario(SITL.replace('heard_by = "all"', 'heard_by = "all"\ntime_scale = 0.4'))
    assert slow.law.m == pytest.approx((-0.4, 0.4)) and slow.law.m_unscaled == (-1.0, 1.0)
    assert np.allclose(target_rate(3, slow.law.m), 0.4 * np.asarray(target_rate(3, scenario.law.m)))
    assert loads_scenario(scenario_to_toml(slow)) == slow
    with pytest.raises(Exception, match="target.time_scale: must be a number > 0"):
        loads_scenario(SITL.replace('heard_by = "all"', 'heard_by = "all"\ntime_scale = 0'))


def test_a_slower_target_lowers_the_formed_demands_by_its_square() -> None:
    # The reference simulator itself, 3 robots: speeds scale by s, accelerations by s^2.
    fast, _ = demands(loads_scenario(SITL))
    slow, _ = demands(loads_scenario(SITL.replace('heard_by = "all"', 'heard_by = "all"\ntime_scale = 0.5')))
    assert fast.accel_xy_m_s2 > 2.5  # the paper's pace is beyond stock ArduCopter
    assert slow.speed_xy_m_s == pytest.approx(0.5 * fast.speed_xy_m_s, rel=0.1)
    assert slow.accel_xy_m_s2 == pytest.approx(0.25 * fast.accel_xy_m_s2, rel=0.15)


ARDUCOPTER = (ROOT / "scenarios/paper-torus-arducopter.toml").read_text()


def test_the_papers_pace_on_the_default_simhost_fails_cgvf_check_with_one_line_of_advice() -> None:
    # The shipped scenario names no dynamics: the default is the autopilot model.
    shipped = loads_scenario(ARDUCOPTER)
    assert shipped.mavlink.dynamics == "autopilot" and shipped.target.time_scale == 0.4
    stock_pace = ARDUCOPTER.replace("time_scale = 0.4", "time_scale = 1.0").replace("count = 22", "count = 3")
    lines = check_lines(loads_scenario(stock_pace))  # the reference simulator, 3 robots
    verdict = lines[0]
    assert verdict.startswith("infeasible: demands horizontal acceleration"), verdict
    assert "ArduCopter stock WPNAV_ACCEL allows 2.5" in verdict and "\n" not in verdict
    scale = float(verdict.split("time_scale = ")[1].split()[0])
    assert 0.3 <= scale <= 0.5 and "raise WPNAV_ACCEL" in verdict
    # The shipped pace is what that advice asks, and the check says so.
    assert check_lines(loads_scenario(ARDUCOPTER.replace("count = 22", "count = 3")))[0].startswith("ok")
