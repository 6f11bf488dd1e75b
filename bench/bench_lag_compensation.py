"""Lag compensation on the ``autopilot`` vehicle model: pure lag vs delay plus lag (issue 10, part 3).

One robot of the paper's torus moving with the target's drift (``[target] time_scale`` of
``scenarios/paper-torus-arducopter.toml``), the law's own feedback u = F r - k phi, the command made
by ``cgvf.law.lag_compensated_velocity`` at 20 Hz, flown by the simhost's ``Fleet`` with the
ArduPilot profile's stock ``autopilot_loop`` parameters (delay, time constant, acceleration and
jerk limits) at 200 Hz. What it prints is max|phi| and mean|phi| over the last half of the run for
each compensation, side by side: an offline model of one agent, without neighbours, network or
the machine's stalls (the system run's numbers are in bench/README.md "SITL").

Run: ``python -m bench.bench_lag_compensation [--time-scale S] [--duration S]``.
"""

from __future__ import annotations

import argparse

import numpy as np

from bridge.frames import enu_ned_swap
from cgvf.law import lag_compensated_velocity, target_rate
from simhost.profiles import autopilot_loop, make_profile
from simhost.vehicle import AutopilotParams, Fleet, VehicleParams
from swarm.scenario import build_surface, load_scenario

SCENARIO = "scenarios/paper-torus-arducopter.toml"
ALTITUDE_M = 20.0  # the torus flown well above the model's ground
CONTROL_HZ = 20.0
PHYSICS_HZ = 200.0


def fly(
    time_scale: float, lag_s: float, delay_s: float, duration_s: float, profile: str = "ardupilot"
) -> tuple:
    """(max|phi|, mean|phi|) [m] over the second half of ``duration_s``."""
    scenario = load_scenario(SCENARIO)
    surface = build_surface(scenario)
    m = scenario.law.m_unscaled or scenario.law.m
    drift = np.asarray(target_rate(3, (m[0] * time_scale, m[1] * time_scale)), dtype=float)
    k = float(np.asarray(scenario.law.k, dtype=float).ravel()[0])
    loop = autopilot_loop(make_profile(profile))
    omega0 = np.array([[0.3, -0.2]])
    lift = np.array([0.0, 0.0, ALTITUDE_M])
    x0 = surface.evaluate(omega0).f[0] + lift
    fleet = Fleet(
        enu_ned_swap(x0)[None, :], VehicleParams.uniform(1, 0.1, 15.0, 20.0), AutopilotParams.stack([loop])
    )
    dt, hold = 1.0 / PHYSICS_HZ, 0.5 / CONTROL_HZ
    per_tick = round(PHYSICS_HZ / CONTROL_HZ)
    command_ned = np.zeros((1, 3))
    errors = []
    for step in range(round(duration_s * PHYSICS_HZ)):
        t = step * dt
        omega = omega0 + t * drift
        point = surface.evaluate(omega)
        x = enu_ned_swap(fleet.pos_ned_m[0]) - lift
        phi = x - point.f[0]
        if step % per_tick == 0:
            u = (point.f1 * drift[0] + point.f2 * drift[1]) - k * phi[None, :]
            command = lag_compensated_velocity(u, omega, drift, point, surface, hold, lag_s, delay_s)
            command_ned = enu_ned_swap(command)
        if t >= duration_s / 2:
            errors.append(float(np.linalg.norm(phi)))
        fleet.step(t, command_ned, dt)
    return max(errors), float(np.mean(errors))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--time-scale", type=float, default=0.4)
    parser.add_argument("--duration", type=float, default=40.0, metavar="S")
    args = parser.parse_args(argv)
    loop = autopilot_loop(make_profile("ardupilot"))
    print(
        f"ArduPilot autopilot model: delay {loop['delay_s']} s, time constant {loop['time_constant_s']} s, "
        f"{loop['max_accel_xy_m_s2']:.2f} m/s^2, {loop['max_jerk_xy_m_s3']} m/s^3; "
        f"time_scale {args.time_scale}"
    )
    print("| compensation | lag_s | delay_s | max abs phi m | mean abs phi m |")
    print("|---|---:|---:|---:|---:|")
    cases = [("none", 0.0, 0.0)]
    cases += [("pure lag", lag, 0.0) for lag in (0.5, 0.7, 0.9, 1.2)]
    cases += [("delay + lag", lag, delay) for lag, delay in ((0.5, 0.2), (0.5, 0.3), (0.7, 0.2))]
    for name, lag, delay in cases:
        worst, mean = fly(args.time_scale, lag, delay, args.duration)
        print(f"| {name} | {lag:.1f} | {delay:.1f} | {worst:.3f} | {mean:.3f} |")


if __name__ == "__main__":
    main()
