"""Kinematic multicopters: velocity tracking with a first-order lag, speed and acceleration limits.

One dynamics signature, ``f(t, x, u, params)`` (as python-control's ``nlsys``), vectorized over
the fleet: ``x`` is (N, 6) = local NED position [m] and velocity [m/s], ``u`` (N, 3) the velocity
each vehicle's autopilot is tracking [m/s, NED]. Two models:

- ``dynamics`` ("ideal-lag"): a first-order velocity lag at an acceleration cap; far kinder than
  a real copter, kept for fast tests and as the explicit ``[mavlink] dynamics = "ideal-lag"``.
- ``autopilot_dynamics`` ("autopilot"): the GUIDED / OFFBOARD velocity loop of a real autopilot
  on its parameters: the setpoint acts after a transport and estimator delay, the velocity error
  asks for an acceleration through a time constant, capped horizontally (ArduPilot WPNAV_ACCEL
  and ANGLE_MAX's tilt, PX4 MPC_ACC_HOR) and vertically (WPNAV_ACCEL_Z), and the acceleration
  slews at the jerk limit (PSC_JERK_XY, MPC_JERK_AUTO). ``x`` is then (N, 9): position,
  velocity and acceleration. :class:`Fleet` steps every vehicle from one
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


@dataclass(frozen=True)
class AutopilotParams:
    """Per-vehicle parameters of :func:`autopilot_dynamics`, arrays of shape (N,).

    Parameters
    ----------
    delay_s : array (N,)
        Pure delay between a setpoint's arrival and the loop acting on it [s].
    time_constant_s : array (N,)
        Velocity loop: desired acceleration = (u - v) / time_constant [s].
    max_speed_m_s : array (N,)
        Setpoints are scaled down to this norm [m/s].
    max_accel_xy_m_s2, max_accel_z_m_s2 : array (N,)
        Horizontal norm / vertical limits of the acceleration [m/s^2].
    max_jerk_xy_m_s3, max_jerk_z_m_s3 : array (N,)
        Limits of d(acceleration)/dt [m/s^3].
    """

    delay_s: FloatArray
    time_constant_s: FloatArray
    max_speed_m_s: FloatArray
    max_accel_xy_m_s2: FloatArray
    max_accel_z_m_s2: FloatArray
    max_jerk_xy_m_s3: FloatArray
    max_jerk_z_m_s3: FloatArray

    @classmethod
    def stack(cls, rows: list[dict[str, float]]) -> AutopilotParams:
        """From one mapping per vehicle (the field names as keys); rejects bad values naming the field."""
        values: dict[str, FloatArray] = {}
        for name in cls.__dataclass_fields__:
            column = np.array([row[name] for row in rows], dtype=np.float64)
            low_ok = column >= 0 if name == "delay_s" else column > 0
            if not np.all(np.isfinite(column) & low_ok):
                raise ValueError(
                    f"{name}: must be finite and {'>= 0' if name == 'delay_s' else '> 0'}, got {column}"
                )
            values[name] = column
        return cls(**values)


JERK_SETTLE_S = 0.02
"""The acceleration follows its demand this fast where the jerk limit does not bind [s]."""


def autopilot_dynamics(t: float, x: FloatArray, u: FloatArray, params: AutopilotParams) -> FloatArray:
    """dx/dt of the fleet under a real autopilot's velocity loop (see the module docstring).

    Parameters
    ----------
    t : float
        Time [s] (time-invariant; the delay is applied to ``u`` by :class:`Fleet`).
    x : array (N, 9)
        Local NED position [m], velocity [m/s], acceleration [m/s^2].
    u : array (N, 3)
        The (already delayed) velocity setpoint [m/s, NED]; non-finite rows are treated as 0.
    params : AutopilotParams

    Returns
    -------
    array (N, 9)
        (velocity, acceleration, jerk).
    """
    del t
    u_safe = _clip_norm(np.where(np.isfinite(u), u, 0.0), params.max_speed_m_s)
    vel, accel = x[:, 3:6], x[:, 6:9]
    wanted = (u_safe - vel) / params.time_constant_s[:, None]
    wanted[:, :2] = _clip_norm(wanted[:, :2], params.max_accel_xy_m_s2)
    wanted[:, 2] = np.clip(wanted[:, 2], -params.max_accel_z_m_s2, params.max_accel_z_m_s2)
    jerk = (wanted - accel) / JERK_SETTLE_S
    jerk[:, :2] = _clip_norm(jerk[:, :2], params.max_jerk_xy_m_s3)
    jerk[:, 2] = np.clip(jerk[:, 2], -params.max_jerk_z_m_s3, params.max_jerk_z_m_s3)
    return np.concatenate([vel, accel, jerk], axis=1)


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
        The ideal-lag model's limits (used when ``autopilot`` is None).
    autopilot : AutopilotParams, optional
        Fly :func:`autopilot_dynamics` instead; setpoints are held back by each vehicle's delay.
    """

    def __init__(
        self, pos_ned_m: FloatArray, params: VehicleParams, autopilot: AutopilotParams | None = None
    ) -> None:
        pos = np.asarray(pos_ned_m, dtype=np.float64)
        if pos.ndim != 2 or pos.shape[1] != 3 or not np.all(np.isfinite(pos)):
            raise ValueError(f"pos_ned_m: must be a finite (N, 3) array, got shape {pos.shape}")
        self.params = params
        self.autopilot = autopilot
        # (time, setpoints) in arrival order: what each vehicle acts on after its delay
        self._pending: list[tuple[float, FloatArray]] = []
        self._acting = np.zeros((len(pos), 3))
        self._x = np.zeros((len(pos), 9 if autopilot is not None else 6))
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
        if self.autopilot is not None:
            self._step_autopilot(t, u_ned_m_s, dt_s)
            return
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

    def _delayed(self, t: float, u_ned_m_s: FloatArray) -> FloatArray:
        """The setpoint each vehicle acts on at ``t``: the latest one older than its delay."""
        assert self.autopilot is not None
        self._pending.append((t, np.array(u_ned_m_s, dtype=np.float64)))
        delay = self.autopilot.delay_s
        keep = 0
        for k, (t_k, u_k) in enumerate(self._pending):
            due = t - t_k >= delay - 1e-9
            self._acting[due] = u_k[due]
            if np.all(due):
                keep = k
        del self._pending[:keep]  # older entries than the last one every vehicle acts on
        return self._acting

    def _step_autopilot(self, t: float, u_ned_m_s: FloatArray, dt_s: float) -> None:
        assert self.autopilot is not None
        xdot = autopilot_dynamics(t, self._x, self._delayed(t, u_ned_m_s), self.autopilot)
        nxt = self._x_next
        nxt[:, 6:9] = self._x[:, 6:9] + dt_s * xdot[:, 6:9]
        nxt[:, 3:6] = self._x[:, 3:6] + dt_s * nxt[:, 6:9]
        nxt[:, 0:3] = self._x[:, 0:3] + dt_s * nxt[:, 3:6]
        grounded = nxt[:, 2] >= 0.0
        nxt[grounded, 2] = 0.0
        for column in (5, 8):  # no downward speed or acceleration on the ground
            nxt[grounded, column] = np.minimum(nxt[grounded, column], 0.0)
        self.accel_ned_m_s2 = nxt[:, 6:9].copy()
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
