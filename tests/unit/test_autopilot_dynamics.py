"""The ``autopilot`` vehicle model (simhost.vehicle.autopilot_dynamics): delay, acceleration and
jerk limits from the profiles' parameters, as slow as the real copter."""

from __future__ import annotations

import numpy as np
import pytest

from simhost.profiles import autopilot_loop, make_profile
from simhost.vehicle import AutopilotParams, Fleet, VehicleParams

DT_S = 0.005


def _step_response(
    profile: str, command_e_m_s: float, seconds: float, **params: float
) -> tuple[np.ndarray, ...]:
    prof = make_profile(profile)
    prof.params.update(params)
    loop = autopilot_loop(prof)
    fleet = Fleet(
        np.array([[0.0, 0.0, -10.0]]),
        VehicleParams.uniform(1, 0.1, 15.0, 20.0),
        AutopilotParams.stack([loop]),
    )
    times, vel, acc = [], [], []
    for k in range(int(seconds / DT_S)):
        fleet.step(k * DT_S, np.array([[0.0, command_e_m_s, 0.0]]), DT_S)
        times.append((k + 1) * DT_S)
        vel.append(fleet.vel_ned_m_s[0, 1])
        acc.append(fleet.accel_ned_m_s2[0, 1])
    return np.array(times), np.array(vel), np.array(acc)


def test_stock_arducopter_accelerates_at_wpnav_accel_after_its_delay_at_psc_jerk_xy() -> None:
    t, vel, acc = _step_response("ardupilot", 8.0, 8.0)
    assert np.all(vel[t <= 0.2 - DT_S] == 0.0)  # the setpoint acts after the loop delay
    assert acc.max() == pytest.approx(2.5, abs=0.01)  # WPNAV_ACCEL 250 cm/s/s
    jerk = np.diff(acc) / DT_S
    assert jerk.max() <= 5.0 + 1e-6  # PSC_JERK_XY 5 m/s^3
    # 8 m/s at 2.5 m/s^2 takes > 3.2 s: the ideal-lag simhost (20 m/s^2) takes 0.4 s
    assert vel[t <= 3.2].max() < 8.0 * 0.95
    assert vel[-1] == pytest.approx(8.0, abs=0.05)


def test_raised_limits_make_it_faster_and_angle_max_caps_the_acceleration() -> None:
    t, vel, acc = _step_response("ardupilot", 8.0, 4.0, WPNAV_ACCEL=500.0, PSC_JERK_XY=30.0, ANGLE_MAX=1500)
    # ANGLE_MAX 15 deg: g tan 15 = 2.63 m/s^2 caps WPNAV_ACCEL's 5
    assert acc.max() == pytest.approx(9.80665 * np.tan(np.radians(15.0)), abs=0.01)
    _, _, acc_wide = _step_response(
        "ardupilot", 8.0, 4.0, WPNAV_ACCEL=500.0, PSC_JERK_XY=30.0, ANGLE_MAX=4500
    )
    assert acc_wide.max() == pytest.approx(5.0, abs=0.01)


def test_px4_reads_mpc_acc_hor_and_mpc_jerk_auto() -> None:
    _, _, acc = _step_response("px4", 8.0, 6.0)
    assert acc.max() == pytest.approx(3.0, abs=0.01)
    assert (np.diff(acc) / DT_S).max() <= 4.0 + 1e-6


def test_bad_parameters_are_rejected_naming_the_field() -> None:
    row = autopilot_loop(make_profile("ardupilot"))
    with pytest.raises(ValueError, match="max_jerk_xy_m_s3: must be finite and > 0"):
        AutopilotParams.stack([{**row, "max_jerk_xy_m_s3": 0.0}])
