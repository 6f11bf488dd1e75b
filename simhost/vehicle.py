"""Kinematic multicopters: velocity tracking with a first-order lag, speed and acceleration limits.

One dynamics signature, ``f(t, x, u, params)`` (as python-control's ``nlsys``), vectorized over
the fleet: ``x`` is (N, 6) = local NED position [m] and velocity [m/s], ``u`` (N, 3) the velocity
each vehicle's autopilot is tracking [m/s, NED]. :class:`Fleet` steps every vehicle from one
snapshot into a second buffer and then swaps them, so no vehicle sees a half-updated world.
The ground is the plane down = 0 of each vehicle's local frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cgvf.types import FloatArray


@dataclass(frozen=True)
class VehicleParams:
    """Per-vehicle limits, arrays of shape (N,).

    Parameters
    ----------
    velocity_lag_s : array (N,)
        Time constant tau of the velocity loop, dv/dt = (u - v) / tau [s].
    max_speed_m_s : array (N,)
        Commanded velocities are scaled down to this norm [m/s].
    max_accel_m_s2 : array (N,)
        Norm limit of dv/dt [m/s^2].
    """

    velocity_lag_s: FloatArray
    max_speed_m_s: FloatArray
    max_accel_m_s2: FloatArray

    @classmethod
    def uniform(
        cls, count: int, velocity_lag_s: float, max_speed_m_s: float, max_accel_m_s2: float
    ) -> VehicleParams:
        """The same limits for ``count`` vehicles; rejects non-positive values naming the field."""
        for name, value in (
            ("velocity_lag_s", velocity_lag_s),
            ("max_speed_m_s", max_speed_m_s),
            ("max_accel_m_s2", max_accel_m_s2),
        ):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be a finite number > 0, got {value!r}")
        full = np.full(count, 1.0)
        return cls(full * velocity_lag_s, full * max_speed_m_s, full * max_accel_m_s2)


def _clip_norm(vec: FloatArray, limit: FloatArray) -> FloatArray:
    norm = np.linalg.norm(vec, axis=1, keepdims=True)
    return vec * np.minimum(1.0, limit[:, None] / np.maximum(norm, 1e-300))


def dynamics(t: float, x: FloatArray, u: FloatArray, params: VehicleParams) -> FloatArray:
    """dx/dt of the fleet: first-order velocity lag with speed and acceleration limits.

    Parameters
    ----------
    t : float
        Time [s] (the model is time-invariant; kept for the shared signature).
    x : array (N, 6)
        Local NED position [m] and velocity [m/s].
    u : array (N, 3)
        Velocity setpoint the autopilot tracks [m/s, NED]; non-finite rows are treated as 0.
    params : VehicleParams

    Returns
    -------
    array (N, 6)
        (velocity, acceleration).
    """
    del t
    u_safe = np.where(np.isfinite(u), u, 0.0)
    u_sat = _clip_norm(u_safe, params.max_speed_m_s)
    vel = x[:, 3:6]
    accel = _clip_norm((u_sat - vel) / params.velocity_lag_s[:, None], params.max_accel_m_s2)
    return np.concatenate([vel, accel], axis=1)


class Fleet:
    """State of N vehicles, double-buffered: read one snapshot, write the other, swap.

    Parameters
    ----------
    pos_ned_m : array (N, 3)
        Initial local NED positions [m] (down <= 0: on or above the ground).
    params : VehicleParams
    """

    def __init__(self, pos_ned_m: FloatArray, params: VehicleParams) -> None:
        pos = np.asarray(pos_ned_m, dtype=np.float64)
        if pos.ndim != 2 or pos.shape[1] != 3 or not np.all(np.isfinite(pos)):
            raise ValueError(f"pos_ned_m: must be a finite (N, 3) array, got shape {pos.shape}")
        self.params = params
        self._x = np.zeros((len(pos), 6))
        self._x[:, :3] = pos
        self._x[:, 2] = np.minimum(self._x[:, 2], 0.0)
        self._x_next = np.empty_like(self._x)
        self.accel_ned_m_s2 = np.zeros((len(pos), 3))

    @property
    def count(self) -> int:
        """Number of vehicles."""
        return len(self._x)

    @property
    def pos_ned_m(self) -> FloatArray:
        """(N, 3) local NED positions [m] of the current snapshot (read-only view)."""
        view = self._x[:, :3]
        view.flags.writeable = False
        return view

    @property
    def vel_ned_m_s(self) -> FloatArray:
        """(N, 3) local NED velocities [m/s] of the current snapshot (read-only view)."""
        view = self._x[:, 3:6]
        view.flags.writeable = False
        return view

    def step(self, t: float, u_ned_m_s: FloatArray, dt_s: float) -> None:
        """Advance all vehicles by ``dt_s`` from the current snapshot (semi-implicit Euler), then swap.

        The ground (down = 0) stops descent: a vehicle on it keeps down = 0 and no downward speed.
        """
        xdot = dynamics(t, self._x, u_ned_m_s, self.params)
        nxt = self._x_next
        nxt[:, 3:6] = self._x[:, 3:6] + dt_s * xdot[:, 3:6]
        nxt[:, 0:3] = self._x[:, 0:3] + dt_s * nxt[:, 3:6]
        grounded = nxt[:, 2] >= 0.0
        nxt[grounded, 2] = 0.0
        nxt[grounded, 3:6] = np.where(
            np.arange(3) == 2, np.minimum(nxt[grounded, 3:6], 0.0), nxt[grounded, 3:6]
        )
        self.accel_ned_m_s2 = xdot[:, 3:6]
        self._x, self._x_next = nxt, self._x


def position_hold_velocity(
    target_ned_m: FloatArray, pos_ned_m: FloatArray, gain_1_s: float, max_speed_m_s: float
) -> FloatArray:
    """Velocity that flies to a position target: v = gain (target - pos), capped at ``max_speed_m_s``.

    Shapes (3,) -> (3,); units m, 1/s, m/s.
    """
    vel = gain_1_s * (np.asarray(target_ned_m) - np.asarray(pos_ned_m))
    speed = float(np.linalg.norm(vel))
    return vel * min(1.0, max_speed_m_s / speed) if speed > 0 else vel
