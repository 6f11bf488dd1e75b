"""``cgvf check SCENARIO``: can the vehicles fly what the scenario demands?

The reference simulator (``cgvf.simulate``, exact neighbours, single integrators) gives the
velocity every robot is asked to fly; its horizontal and vertical speed and acceleration, once
the formation moves with the target (the second half of a short run; the start-up transient is
reported apart, it is set by the gains and the initial spread), are compared with the vehicle
profile's limits: ArduPilot WPNAV_SPEED / WPNAV_ACCEL / WPNAV_SPEED_UP / _DN / WPNAV_ACCEL_Z,
PX4 MPC_XY_VEL_MAX / MPC_ACC_HOR / MPC_Z_VEL_MAX_UP / _DN, the simhost's ``max_speed_m_s`` /
``max_accel_m_s2`` under ``dynamics = "ideal-lag"``.

A target slowed by s (``[target] time_scale``, m -> s m) leaves the objectives unchanged and
scales the formation's speeds by s and its accelerations by s^2 (the path is the same, flown
slower); the suggested s leaves ``HEADROOM`` of every limit for the law's own corrections and is
checked by simulating again with it.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

HEADROOM = 0.8
"""The suggested time scale asks at most this fraction of each limit once formed."""
CHECK_DURATION_S = 20.0
"""Simulated time: long enough for the paper's formation to form and move with the target."""
PERCENTILE = 99.0
"""Demands are the 99th percentile over robots and samples (a maximum follows one sample)."""


@dataclass(frozen=True)
class Demands:
    """What the formation asks of the vehicles [m/s, m/s^2]: p99 over robots and samples."""

    speed_xy_m_s: float
    accel_xy_m_s2: float
    speed_z_m_s: float
    accel_z_m_s2: float


@dataclass(frozen=True)
class Limits:
    """A vehicle profile's limits; each with the parameter it comes from, for the message."""

    name: str
    speed_xy: tuple[float, str]
    accel_xy: tuple[float, str]
    speed_z: tuple[float, str]
    accel_z: tuple[float, str] | None


def profile_limits(mavlink: Any, profile: str) -> Limits:
    """The limits of ``profile`` as flown: stock parameters for real vehicles and the
    ``autopilot`` simhost model, the simhost's own caps under ``dynamics = "ideal-lag"``."""
    from simhost.params import ARDUPILOT_PARAMS, PX4_PARAMS, defaults

    if not mavlink.real_vehicles and mavlink.dynamics == "ideal-lag":
        speed = (mavlink.max_speed_m_s, "[mavlink] max_speed_m_s")
        accel = (mavlink.max_accel_m_s2, "[mavlink] max_accel_m_s2")
        return Limits("the simhost's ideal-lag vehicle", speed, accel, speed, accel)
    if profile == "px4":
        p = defaults(PX4_PARAMS)
        return Limits(
            "PX4 stock",
            (p["MPC_XY_VEL_MAX"], "MPC_XY_VEL_MAX"),
            (p["MPC_ACC_HOR"], "MPC_ACC_HOR"),
            (min(p["MPC_Z_VEL_MAX_UP"], p["MPC_Z_VEL_MAX_DN"]), "MPC_Z_VEL_MAX_DN"),
            None,
        )
    p = defaults(ARDUPILOT_PARAMS)
    return Limits(
        "ArduCopter stock",
        (p["WPNAV_SPEED"] / 100, "WPNAV_SPEED"),
        (p["WPNAV_ACCEL"] / 100, "WPNAV_ACCEL"),
        (min(p["WPNAV_SPEED_UP"], p["WPNAV_SPEED_DN"]) / 100, "WPNAV_SPEED_DN"),
        (p["WPNAV_ACCEL_Z"] / 100, "WPNAV_ACCEL_Z"),
    )


def demands(scenario: Any, duration_s: float = CHECK_DURATION_S) -> tuple[Demands, Demands]:
    """(once formed, start-up) demands of ``scenario`` from the reference simulator."""
    from cgvf.simulate import simulate
    from swarm.scenario import build_law_params, build_surface, initial_state

    x0, omega0, _ = initial_state(scenario)
    sample_dt_s = 0.05
    result = simulate(
        build_surface(scenario),
        build_law_params(scenario),
        x0,
        omega0,
        min(duration_s, scenario.run.duration_s),
        target_omega0=np.array(scenario.target.omega0),
        sample_dt_s=sample_dt_s,
        rtol=1e-5,
        atol=1e-7,
    )
    u = np.asarray(result.u, dtype=np.float64)  # (T, N, n): dx/dt of every robot [m/s]
    accel = np.diff(u, axis=0) / sample_dt_s
    half = len(u) // 2

    def summary(vel: np.ndarray, acc: np.ndarray) -> Demands:
        def p(values: np.ndarray) -> float:
            return float(np.percentile(values, PERCENTILE)) if values.size else 0.0

        vertical = vel.shape[-1] == 3
        return Demands(
            p(np.linalg.norm(vel[..., :2], axis=-1)),
            p(np.linalg.norm(acc[..., :2], axis=-1)),
            p(np.abs(vel[..., 2])) if vertical else 0.0,
            p(np.abs(acc[..., 2])) if vertical else 0.0,
        )

    return summary(u[half:], accel[half:]), summary(u[:half], accel[:half])


def suggested_time_scale(formed: Demands, limits: Limits) -> float:
    """The largest s <= 1 (two digits, rounded down) with s v <= HEADROOM v_max, s^2 a <= HEADROOM a_max."""
    scale = 1.0
    pairs = [(formed.speed_xy_m_s, limits.speed_xy, 1), (formed.accel_xy_m_s2, limits.accel_xy, 2)]
    pairs.append((formed.speed_z_m_s, limits.speed_z, 1))
    if limits.accel_z is not None:
        pairs.append((formed.accel_z_m_s2, limits.accel_z, 2))
    for demand, (limit, _), power in pairs:
        if demand > 0:
            scale = min(scale, (HEADROOM * limit / demand) ** (1.0 / power))
    return math.floor(scale * 100) / 100


def excesses(formed: Demands, limits: Limits) -> list[str]:
    """One phrase per limit the formed demands exceed ("demands 10 m/s^2, ... WPNAV_ACCEL allows 2.5")."""
    out = []
    checks = [
        ("horizontal speed", formed.speed_xy_m_s, limits.speed_xy, "m/s"),
        ("horizontal acceleration", formed.accel_xy_m_s2, limits.accel_xy, "m/s^2"),
        ("vertical speed", formed.speed_z_m_s, limits.speed_z, "m/s"),
    ]
    if limits.accel_z is not None:
        checks.append(("vertical acceleration", formed.accel_z_m_s2, limits.accel_z, "m/s^2"))
    for what, demand, (limit, param), unit in checks:
        if demand > limit:
            out.append(f"{what} {demand:.3g} {unit}, {limits.name} {param} allows {limit:.3g}")
    return out


def check_lines(
    scenario: Any, simulate_demands: Callable[[Any], tuple[Demands, Demands]] = demands
) -> list[str]:
    """The verdict, one line per vehicle profile in use; the first word is ``ok`` or ``infeasible``."""
    formed, startup = simulate_demands(scenario)
    mavlink = scenario.mavlink
    profiles = sorted({mavlink.profile_of(i) for i in scenario.robots.ids})
    lines = [
        f"demands once formed: {formed.speed_xy_m_s:.3g} m/s, {formed.accel_xy_m_s2:.3g} m/s^2 horizontally, "
        f"{formed.speed_z_m_s:.3g} m/s, {formed.accel_z_m_s2:.3g} m/s^2 vertically; start-up up to "
        f"{startup.speed_xy_m_s:.3g} m/s, {startup.accel_xy_m_s2:.3g} m/s^2 (p{PERCENTILE:g} over robots)"
    ]
    if scenario.swarm.vehicles != "mavlink":
        return ["ok: ideal vehicles have no limits", *lines]
    verdicts = []
    for profile in profiles:
        limits = profile_limits(mavlink, profile)
        over = excesses(formed, limits)
        if not over:
            verdicts.append(f"ok: {limits.name} flies it")
            continue
        scale = suggested_time_scale(formed, limits) * scenario.target.time_scale
        params = " and ".join(phrase.split(" allows ")[0].rsplit(" ", 1)[1] for phrase in over)
        verdicts.append(
            f"infeasible: demands {'; '.join(over)}: set [target] time_scale = {scale:.2f} or raise {params}"
        )
    return [*verdicts, *lines]


def verify_time_scale(scenario: Any, scale: float) -> Demands:
    """The formed demands with ``[target] time_scale = scale`` (simulated again)."""
    law = scenario.law
    m = law.m if law.m_unscaled is None else law.m_unscaled
    scaled = replace(
        scenario,
        law=replace(law, m=(m[0] * scale, m[1] * scale), m_unscaled=m),
        target=replace(scenario.target, time_scale=scale),
    )
    return demands(scaled)[0]


def register(subparsers: Any) -> None:
    """Add ``cgvf check`` to the ``cgvf`` CLI."""
    from swarm.cli_common import CASE_HELP, add_common_arguments

    parser = subparsers.add_parser(
        "check", help="speeds and accelerations the scenario demands vs the vehicles"
    )
    parser.add_argument("scenario", help="scenario TOML")
    parser.add_argument("--case", default=None, metavar="NAME", help=CASE_HELP)
    parser.add_argument("--no-verify", action="store_true", help="do not simulate the suggested time scale")
    add_common_arguments(parser)
    parser.set_defaults(func=run_from_args)


def run_from_args(args: argparse.Namespace) -> int:
    """Print the verdict; 0 feasible, 1 infeasible, 2 bad input."""
    from swarm.scenario import ScenarioError, load_scenario

    try:
        scenario = load_scenario(args.scenario, case=args.case)
    except ScenarioError as exc:
        print(f"cgvf check: {exc}", file=sys.stderr)
        return 2
    lines = check_lines(scenario)
    for line in lines:
        print(f"cgvf check: {line}")
    infeasible = [line for line in lines if line.startswith("infeasible")]
    if infeasible and not args.no_verify:
        scale = float(infeasible[0].split("time_scale = ")[1].split()[0])
        d = verify_time_scale(scenario, scale)
        print(
            f"cgvf check: with time_scale = {scale:.2f}: {d.speed_xy_m_s:.3g} m/s, "
            f"{d.accel_xy_m_s2:.3g} m/s^2 horizontally once formed"
        )
    return 1 if infeasible else 0
