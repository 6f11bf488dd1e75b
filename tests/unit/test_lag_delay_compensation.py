"""cgvf.law.lag_compensated_velocity with a dead time: a vehicle that acts on each command
``delay_s`` late and follows it through a first-order lag flies the surface velocity when the
command is compensated for both, and a pure lag of their sum (the first-order lead) does worse."""

from __future__ import annotations

import numpy as np

from cgvf.law import lag_compensated_velocity
from cgvf.surfaces import Torus

DRIFT = np.array([0.4, -0.4])  # the paper's m = +-1 slowed by time_scale 0.4 [rad/s]
OMEGA0 = np.array([[0.3, -0.2]])
TAU_S, DELAY_S, RATE_HZ = 0.5, 0.2, 20.0


def _fly(lag_s: float, delay_s: float, duration_s: float = 12.0) -> float:
    """Mean |v - wanted| over the last 4 s [m/s]: 1 kHz, exact zero-order hold, exact delay."""
    surface = Torus(6.0, 2.0)

    def wanted(t: float) -> np.ndarray:
        p = surface.evaluate(OMEGA0 + t * DRIFT)
        return p.f1 * DRIFT[0] + p.f2 * DRIFT[1]

    dt, per_tick = 1e-3, round(1e-3**-1 / RATE_HZ)
    hold = 0.5 / RATE_HZ
    lag_steps = round(DELAY_S / dt)
    sent: list[np.ndarray] = []
    v = wanted(0.0)[0]
    command = v.copy()
    errors = []
    for k in range(round(duration_s / dt)):
        t = k * dt
        if k % per_tick == 0:
            omega = OMEGA0 + t * DRIFT
            out = lag_compensated_velocity(
                wanted(t), omega, DRIFT, surface.evaluate(omega), surface, hold, lag_s, delay_s
            )
            command = out[0]
        sent.append(command)
        acting = sent[k - lag_steps] if k >= lag_steps else sent[0]
        if t > duration_s - 4.0:
            errors.append(np.linalg.norm(v - wanted(t)[0]))
        v = v + (acting - v) * (-np.expm1(-dt / TAU_S))
    return float(np.mean(errors))


def test_delay_and_lag_apart_beat_a_pure_lag_of_their_sum() -> None:
    none = _fly(0.0, 0.0)
    pure = _fly(TAU_S + DELAY_S, 0.0)
    apart = _fly(TAU_S, DELAY_S)
    assert apart < 0.2 * pure, (apart, pure)
    assert pure < none
    assert apart < 0.01, apart  # [m/s] on a ~3 m/s path


def test_no_delay_is_the_pure_lag_formula() -> None:
    surface = Torus(6.0, 2.0)
    point = surface.evaluate(OMEGA0)
    u = np.array([[1.0, 2.0, 3.0]])
    a = lag_compensated_velocity(u, OMEGA0, DRIFT, point, surface, 0.025, 0.5)
    b = lag_compensated_velocity(u, OMEGA0, DRIFT, point, surface, 0.025, 0.5, 0.0)
    np.testing.assert_array_equal(a, b)
    # The delay moves the lead's point along the drift: the same as a longer hold.
    c = lag_compensated_velocity(u, OMEGA0, DRIFT, point, surface, 0.025, 0.5, 0.2)
    d = lag_compensated_velocity(u, OMEGA0, DRIFT, point, surface, 0.225, 0.5)
    np.testing.assert_allclose(c, d)
