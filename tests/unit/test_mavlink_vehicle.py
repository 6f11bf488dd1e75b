"""Kinematics of the simhost vehicles: lag, limits, ground, one-snapshot stepping (simhost/vehicle.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from simhost.vehicle import Fleet, VehicleParams, dynamics

DT = 0.001


def fleet(count: int = 1, lag: float = 0.2, vmax: float = 15.0, amax: float = 1000.0) -> Fleet:
    start = np.zeros((count, 3))
    start[:, 2] = -10.0  # airborne
    return Fleet(start, VehicleParams.uniform(count, lag, vmax, amax))


def test_first_order_lag_time_constant() -> None:
    f = fleet(lag=0.2)
    u = np.array([[1.0, 0.0, 0.0]])
    for k in range(int(0.2 / DT)):
        f.step(k * DT, u, DT)
    assert f.vel_ned_m_s[0, 0] == pytest.approx(1 - math.exp(-1), abs=0.01)


def test_speed_and_accel_limits() -> None:
    f = fleet(vmax=3.0, amax=2.0, lag=0.01)
    u = np.array([[100.0, 0.0, 0.0]])
    for k in range(int(0.5 / DT)):
        f.step(k * DT, u, DT)
    assert f.vel_ned_m_s[0, 0] == pytest.approx(1.0, abs=0.01)  # accel-limited: 2 m/s^2 * 0.5 s
    for k in range(int(3.0 / DT)):
        f.step(k * DT, u, DT)
    assert f.vel_ned_m_s[0, 0] == pytest.approx(3.0, abs=1e-6)  # speed-limited


def test_ground_stops_descent() -> None:
    f = Fleet(np.array([[0.0, 0.0, -0.5]]), VehicleParams.uniform(1, 0.05, 5.0, 50.0))
    for k in range(2000):
        f.step(k * DT, np.array([[0.0, 0.0, 5.0]]), DT)
    assert f.pos_ned_m[0, 2] == 0.0 and f.vel_ned_m_s[0, 2] == 0.0


def test_non_finite_command_is_treated_as_zero() -> None:
    x = np.zeros((1, 6))
    xdot = dynamics(0.0, x, np.array([[np.nan, np.inf, 1.0]]), VehicleParams.uniform(1, 0.1, 5.0, 50.0))
    assert np.all(np.isfinite(xdot)) and xdot[0, 3] == 0.0 and xdot[0, 5] > 0


def test_every_vehicle_steps_from_the_same_snapshot() -> None:
    # Vehicle 1's command depends on vehicle 0's position: it must see the pre-step value.
    f = fleet(count=2, lag=0.01)
    f.step(0.0, np.array([[10.0, 0.0, 0.0], [0.0, 0.0, 0.0]]), 0.01)
    before = f.pos_ned_m[0, 0]
    u = np.array([[10.0, 0.0, 0.0], [before, 0.0, 0.0]])
    f.step(0.01, u, 0.01)
    assert f.vel_ned_m_s[1, 0] == pytest.approx(before, rel=1e-9)
    assert f.pos_ned_m[0, 0] > before


def test_snapshot_views_are_read_only() -> None:
    f = fleet()
    with pytest.raises(ValueError):
        f.pos_ned_m[0, 0] = 1.0


def test_params_validated() -> None:
    with pytest.raises(ValueError, match="velocity_lag_s"):
        VehicleParams.uniform(1, 0.0, 5.0, 5.0)
    with pytest.raises(ValueError, match="pos_ned_m"):
        Fleet(np.zeros((2, 2)), VehicleParams.uniform(2, 0.1, 5.0, 5.0))


def _host(rate_hz: float = 100.0):
    from simhost.cli import SimhostConfig, build_host

    cfg = SimhostConfig(
        dynamics="ideal-lag",  # protocol, not flight: the fast model
        ids=(0,), profiles=("ardupilot",), start_ned_m=((0.0, 0.0, 0.0),), base_port=0,
        physics_rate_hz=rate_hz,
    )  # fmt: skip
    return build_host(cfg)


def test_a_host_that_fell_behind_replays_the_missed_steps() -> None:
    # vehicles must stay on the wall clock the bridge and agents see: a 0.3 s stall at 100 Hz
    # is 30 physics steps done late, not one long step nor 0.25 s lost
    host = _host()
    try:
        t = host.t0
        nxt = host.advance(t, t)
        assert host.stats.steps == 1
        nxt = host.advance(t + 0.3 + 1e-9, nxt)
        assert host.stats.steps == 31
        assert host.stats.overruns == 29
        assert host.stats.time_lost_s == 0.0
        assert nxt == pytest.approx(t + 0.31)
    finally:
        host.close()


def test_a_stall_beyond_the_replay_limit_is_counted_as_time_lost() -> None:
    from simhost.host import MAX_CATCH_UP_S

    host = _host()
    try:
        t = host.t0
        nxt = host.advance(t, t)
        nxt = host.advance(t + MAX_CATCH_UP_S + 2.0, nxt)
        assert host.stats.steps == 1 + int(MAX_CATCH_UP_S / 0.01) + 1
        assert host.stats.time_lost_s == pytest.approx(2.0 - 0.01, abs=0.011)
        assert nxt == pytest.approx(t + MAX_CATCH_UP_S + 2.0, abs=0.011)
    finally:
        host.close()
