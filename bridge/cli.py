"""``cgvf-bridge``: Zenoh <-> MAVLink for one vehicle (``--id 3``) or many (``--ids 0-21``).

Vehicle i is reached at ``--mavlink-url`` with ``{port}`` = base_port + i and ``{id}`` = i
substituted (default ``udpout:127.0.0.1:{port}``, the simhost's layout; ArduPilot SITL instance i
is ``tcp:127.0.0.1:{sitl}`` with ``{sitl}`` = 5760 + 10 i). With ``--scenario`` the ``[mavlink]``
section and the robots' initial heights give the rates, limits, origin and take-off altitudes;
flags override them. Each vehicle's MAVLink traffic goes to ``--tlog-dir/vehicle_<id>.tlog``.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any

from swarm.ids import parse_ids
from swarm.mavlink_config import DEFAULTS as MAVLINK_DEFAULTS

from .bridge import Bridge, VehicleLinkConfig
from .frames import VehicleTransform
from .startup import StartupConfig

log = logging.getLogger("bridge")

MIN_TAKEOFF_ALT_M = 2.0


@dataclass(frozen=True)
class BridgeConfig:
    """A bridge process: which vehicles, where, and the swarm it serves."""

    swarm_id: str
    epoch: float | None
    """None: learnt at the start barrier (``swarm.barrier``)."""
    links: tuple[VehicleLinkConfig, ...]
    start_timeout_s: float = 300.0
    measure_target_clock: bool = True
    """False (``--shared-clock``): the target's clock is this machine's, nothing to measure."""


def build_parser() -> argparse.ArgumentParser:
    """Command line; numeric flags default to None so the scenario's values show through."""
    from swarm.cli_common import OneLineParser, plain_text

    p = OneLineParser(prog="cgvf-bridge", description=plain_text(__doc__.split("\n")[0]))
    add_arguments(p)
    return p


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags, shared by ``cgvf-bridge`` and ``cgvf bridge``."""
    from swarm.cli_common import add_common_arguments, add_epoch_arguments, add_flag, add_scenario_arguments
    from swarm.zenoh_session import add_zenoh_arguments

    add_scenario_arguments(
        p, required=False, scenario_help="scenario TOML ([mavlink], [swarm], robots' initial positions)"
    )
    add_epoch_arguments(p)
    ids = p.add_mutually_exclusive_group()
    ids.add_argument("--id", type=int, help="one vehicle (a companion computer's bridge)")
    ids.add_argument("--ids", help="many vehicles, e.g. 0-21 or 0,3,5")
    p.add_argument(
        "--mavlink-url", metavar="URL",
        help="pymavlink connection string template, with {port}, {id} and {sitl}"
        " (default: the scenario's [mavlink] url or per-vehicle urls, else udpout:127.0.0.1:{port})",
    )  # fmt: skip
    p.add_argument(
        "--base-port", type=int, help=f"{{port}} = base_port + id (default {MAVLINK_DEFAULTS.base_port})"
    )
    p.add_argument("--setpoint-rate-hz", type=float, metavar="HZ",
                   help="velocity setpoints sent per second [Hz] "
                        f"(default {MAVLINK_DEFAULTS.setpoint_rate_hz:g})")
    p.add_argument("--telemetry-rate-hz", type=float, metavar="HZ",
                   help="pose and velocity asked of each vehicle per second [Hz] "
                        f"(default {MAVLINK_DEFAULTS.telemetry_rate_hz:g})")
    p.add_argument("--max-speed-m-s", type=float, metavar="M_S",
                   help="horizontal speed limit of a setpoint [m/s] "
                        f"(default {MAVLINK_DEFAULTS.max_speed_m_s:g})")
    p.add_argument("--max-climb-m-s", type=float, default=5.0, metavar="M_S",
                   help="vertical speed limit of a setpoint [m/s] (default 5)")
    p.add_argument(
        "--origin-enu-m", metavar="X,Y,Z",
        help="swarm origin in the vehicles' local ENU frame [m] (default 0,0,10)",
    )  # fmt: skip
    p.add_argument("--takeoff-alt-m", type=float, metavar="M",
                   help="take-off height [m] (default: origin z + initial z)")
    add_flag(p, "--agent-timeout-s", type=float, default=0.5, metavar="S",
             help="an agent command older than this is replaced by zero velocity [s] (default 0.5)")
    add_flag(p, "--vehicle-timeout-s", type=float, default=5.0, metavar="S",
             help="a vehicle silent this long is reported lost [s] (default 5)")
    p.add_argument(
        "--no-latency-compensation", action="store_true",
        help="stream the agent's command as received (default: extrapolated over its age)",
    )  # fmt: skip
    p.add_argument("--tlog-dir", metavar="DIR", help="write vehicle_<id>.tlog here")
    p.add_argument(
        "--signing-key-file", metavar="FILE",
        help="file (mode 0600) holding the MAVLink 2 signing key as 64 hex digits",
    )  # fmt: skip
    p.add_argument(
        "--mavlink-bind", metavar="HOST",
        help="local address for udpout links (default: the one that routes to each vehicle, never 0.0.0.0)",
    )  # fmt: skip
    p.add_argument("--no-zenoh", action="store_true", help="MAVLink only (no agent): streams zero velocity")
    p.add_argument(
        "--shared-clock", action="store_true",
        help="the target shares this machine's clock (cgvf up on one machine): do not measure it",
    )  # fmt: skip
    add_common_arguments(p)
    add_zenoh_arguments(p)


def config_from_args(args: argparse.Namespace) -> BridgeConfig:
    """Merge scenario and flags into a :class:`BridgeConfig`; bad input raises ValueError naming the flag."""
    from swarm.keyfile import read_signing_key_file

    swarm_id = "demo"
    ids: tuple[int, ...] = (0,)
    base_port = MAVLINK_DEFAULTS.base_port
    setpoint_rate_hz = MAVLINK_DEFAULTS.setpoint_rate_hz
    telemetry_rate_hz = MAVLINK_DEFAULTS.telemetry_rate_hz
    max_speed_m_s = MAVLINK_DEFAULTS.max_speed_m_s
    origin = MAVLINK_DEFAULTS.origin_enu_m
    initial_up: dict[int, float] = {}
    starts: dict[int, tuple[float, float, float]] = {}
    mav = None
    if args.scenario:
        from swarm.scenario import initial_state, load_scenario

        scenario = load_scenario(args.scenario, case=args.case)
        mav = scenario.mavlink
        swarm_id, ids, base_port = scenario.swarm.id, scenario.robots.ids, mav.base_port
        setpoint_rate_hz, telemetry_rate_hz = mav.setpoint_rate_hz, mav.telemetry_rate_hz
        max_speed_m_s = mav.max_speed_m_s
        origin = tuple(float(v) for v in mav.origin_enu_m)  # type: ignore[assignment]
        x0, _, _ = initial_state(scenario)
        if x0.shape[1] == 3:
            initial_up = {robot_id: float(x0[row, 2]) for row, robot_id in enumerate(ids)}
            starts = {robot_id: tuple(float(v) for v in x0[row]) for row, robot_id in enumerate(ids)}  # type: ignore[misc]
    if args.swarm:
        swarm_id = args.swarm
    if args.id is not None:
        ids = (args.id,)
    elif args.ids:
        ids = parse_ids(args.ids)
    base_port = args.base_port if args.base_port is not None else base_port
    setpoint_rate_hz = args.setpoint_rate_hz or setpoint_rate_hz
    telemetry_rate_hz = args.telemetry_rate_hz or telemetry_rate_hz
    max_speed_m_s = args.max_speed_m_s or max_speed_m_s
    if args.origin_enu_m:
        try:
            origin = tuple(float(v) for v in args.origin_enu_m.split(","))  # type: ignore[assignment]
        except ValueError:
            raise ValueError(f"--origin-enu-m: expected x,y,z, got {args.origin_enu_m!r}") from None
        if len(origin) != 3:
            raise ValueError(f"--origin-enu-m: expected 3 numbers, got {args.origin_enu_m!r}")
    key = read_signing_key_file(args.signing_key_file) if args.signing_key_file else None
    real = mav is not None and mav.real_vehicles
    links = []
    for robot_id in ids:
        # A per-vehicle origin from the scenario wins; vehicles named by URL without one are
        # measured from their HOME_POSITION against [mavlink] home (each SITL has its own home).
        own_origin = None if (mav is None or args.origin_enu_m) else mav.origin_of(robot_id)
        vehicle_origin = own_origin if own_origin is not None else origin
        measure = real and own_origin is None and not args.origin_enu_m
        takeoff = args.takeoff_alt_m
        if takeoff is None:
            # Take off to the robot's scenario start height in the vehicle's frame.
            takeoff = max(MIN_TAKEOFF_ALT_M, vehicle_origin[2] + initial_up.get(robot_id, 0.0))
        template = args.mavlink_url
        if template is None and mav is not None and mav.url_of(robot_id) is not None:
            url = str(mav.url_of(robot_id))
        else:
            template = template or "udpout:127.0.0.1:{port}"
            try:
                url = template.format(id=robot_id, port=base_port + robot_id, sitl=5760 + 10 * robot_id)
            except (KeyError, IndexError, ValueError):
                raise ValueError(f"--mavlink-url: unknown placeholder in {template!r}") from None
        signed_key = key if (mav is None or mav.signed(robot_id)) else None
        links.append(
            VehicleLinkConfig(
                robot_id=robot_id,
                url=url,
                transform=VehicleTransform(vehicle_origin),
                startup=StartupConfig(takeoff_alt_m=takeoff, telemetry_rate_hz=telemetry_rate_hz),
                setpoint_rate_hz=setpoint_rate_hz,
                max_speed_m_s=max_speed_m_s,
                max_climb_m_s=args.max_climb_m_s,
                agent_timeout_s=args.agent_timeout_s,
                vehicle_timeout_s=args.vehicle_timeout_s,
                latency_compensation=not args.no_latency_compensation,
                tlog_path=Path(args.tlog_dir) / f"vehicle_{robot_id}.tlog" if args.tlog_dir else None,
                signing_key=signed_key,
                bind_host=args.mavlink_bind,
                setup_signing=bool(mav is not None and mav.setup_signing and signed_key is not None),
                swarm_home_geo=mav.home if (measure and mav is not None) else None,
                initial_up_m=initial_up.get(robot_id, 0.0) if args.takeoff_alt_m is None else None,
                start_enu_m=starts.get(robot_id) if args.takeoff_alt_m is None else None,
            )
        )
    epoch = args.epoch
    if epoch is None and args.no_zenoh:
        epoch = time.time()  # no swarm to meet: swarm time starts now
    return BridgeConfig(
        swarm_id=swarm_id, epoch=epoch, links=tuple(links), start_timeout_s=args.start_timeout_s,
        measure_target_clock=not args.shared_clock,
    )


def run(cfg: BridgeConfig, session: Any | None, stop: threading.Event) -> Bridge:
    """Serve until ``stop`` is set; returns the bridge for its statistics.

    Without an epoch the vehicles start up at once (the barrier waits for them) and the epoch
    is learnt from the target's announcement while they hold.
    """
    from swarm.barrier import EpochFollower
    from swarm.clock import PendingEpochClock, SwarmClock
    from swarm.clock_sync import TargetClockFollower

    if cfg.epoch is not None or session is None:
        clock = SwarmClock(cfg.epoch if cfg.epoch is not None else time.time())
        bridge = Bridge(cfg.links, cfg.swarm_id, clock.now, session)
        bridge.run(stop)
        return bridge
    pending = PendingEpochClock(cfg.start_timeout_s)
    follower = EpochFollower(session, cfg.swarm_id, pending)
    # the target's clock is swarm time (swarm.clock): pose stamps out and command ages in on it
    target_clock = (
        TargetClockFollower(session, cfg.swarm_id, "bridge", pending).start() if cfg.measure_target_clock else None
    )
    if target_clock is not None:
        pending.hold_steps_once_known()
    bridge = Bridge(cfg.links, cfg.swarm_id, pending.now, session, local_clock=time.monotonic)

    def give_up() -> None:
        if not pending.wait_epoch(cfg.start_timeout_s, stop) and not stop.is_set():
            log.error("start barrier: no epoch announced within %g s: stopping", cfg.start_timeout_s)
            bridge.start_timed_out = True
            stop.set()

    watchdog = threading.Thread(target=give_up, name="start-timeout", daemon=True)
    watchdog.start()
    try:
        bridge.run(stop)
    finally:
        if target_clock is not None:
            target_clock.close()
        follower.close()
    return bridge


def register(subparsers: Any) -> None:
    """Add ``cgvf bridge`` (the same process as ``cgvf-bridge``) to the ``cgvf`` CLI."""
    parser = subparsers.add_parser("bridge", help="Zenoh <-> MAVLink bridge for vehicles")
    add_arguments(parser)
    parser.set_defaults(func=run_from_args)


def run_from_args(args: argparse.Namespace) -> int:
    """Wire signals and run from parsed arguments; returns the exit status."""
    from swarm.cli_common import setup_logging

    setup_logging(args, "%(name)s")
    from swarm.zenoh_session import init_zenoh_logging

    init_zenoh_logging()  # Zenoh's own warnings and errors into this process's log
    try:
        cfg = config_from_args(args)
    except ValueError as exc:
        print(f"cgvf-bridge: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        log.info("signal %d: stopping", signum)
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    print(f"bridge ready: vehicles {[link.robot_id for link in cfg.links]}", flush=True)
    if args.no_zenoh:
        bridge = run(cfg, None, stop)
    else:
        import zenoh

        from swarm.zenoh_session import zenoh_config_from_args

        with zenoh.open(zenoh_config_from_args(args)) as session:
            bridge = run(cfg, session, stop)
    for robot_id, link in bridge.links.items():
        log.info(
            "vehicle %d: %s phase=%s command age mean %.1f ms max %.1f ms",
            robot_id, link.stats, link.sequence.phase.value,
            1e3 * link.stats.command_age_mean_s, 1e3 * link.stats.command_age_max_s,
        )  # fmt: skip
    if bridge.start_timed_out:
        timeout = cfg.start_timeout_s
        print(f"cgvf-bridge: start barrier: no epoch announced within {timeout:g} s", file=sys.stderr)
        return 1
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``cgvf-bridge``."""
    from swarm.procs import enable_stack_dumps

    enable_stack_dumps()
    return run_from_args(build_parser().parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
