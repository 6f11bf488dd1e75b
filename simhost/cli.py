"""``cgvf-simhost``: N kinematic vehicles speaking MAVLink 2 over UDP, one process.

Vehicle with robot id i is MAVLink system ``sysid_base + i`` (default i + 1), component 1, and
listens on UDP ``base_port + i`` (default 14560 + i, i.e. 14560..14581 for the paper's 22; with
``--base-port 0`` every vehicle takes an ephemeral port, printed in the ready line); with
``--udpout HOST:PORT`` it also sends to a ground station at PORT + i (``--udpout-shared``: PORT for
all), as PX4 / ArduPilot SITL do, so MAVProxy or QGroundControl can wait for it there. Settings come
from the scenario's ``[mavlink]`` section when ``--scenario`` is given; flags override them.
It starts each vehicle on the ground below its scenario initial position (in its local frame,
shifted by ``origin_enu_m``) and prints ``simhost ready: ...`` once the sockets are bound.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from types import FrameType
from typing import Any

import numpy as np

from swarm.ids import parse_ids
from swarm.mavlink_config import DEFAULTS as MAVLINK_DEFAULTS

from .host import EndpointConfig, MavlinkEndpoint, SimHost
from .profiles import ARMING_DELAY_S, PROFILES, autopilot_loop, make_profile
from .vehicle import AutopilotParams, Fleet, VehicleParams

log = logging.getLogger("simhost")


@dataclass(frozen=True)
class SimhostConfig:
    """Everything a simhost process needs (frozen; built from flags and/or the scenario).

    Parameters
    ----------
    ids : tuple of int
        Robot ids hosted.
    profiles : tuple of str
        Autopilot profile per id ("ardupilot" | "px4").
    start_ned_m : tuple of (north, east, down) per id
        Initial local NED positions [m].
    """

    ids: tuple[int, ...]
    profiles: tuple[str, ...]
    start_ned_m: tuple[tuple[float, float, float], ...]
    sysid_base: int = 1
    base_port: int = MAVLINK_DEFAULTS.base_port
    bind_host: str = "127.0.0.1"
    physics_rate_hz: float = MAVLINK_DEFAULTS.physics_rate_hz
    telemetry_rate_hz: float = MAVLINK_DEFAULTS.telemetry_rate_hz
    velocity_lag_s: float = MAVLINK_DEFAULTS.velocity_lag_s
    max_speed_m_s: float = MAVLINK_DEFAULTS.max_speed_m_s
    max_accel_m_s2: float = MAVLINK_DEFAULTS.max_accel_m_s2
    home: tuple[float, float, float] = MAVLINK_DEFAULTS.home
    signing_key: bytes | None = None
    prearm_delay_s: float = 1.0
    udpout: tuple[str, int] | None = None
    udpout_shared: bool = False
    dynamics: str = MAVLINK_DEFAULTS.dynamics
    """"autopilot" (the profile's velocity loop, delays and limits) or "ideal-lag"."""
    prearm_delay_by_id_s: tuple[tuple[int, float], ...] = ()
    """(id, delay) pairs overriding ``prearm_delay_s`` for some vehicles: a slow take-off (tests)."""

    def __post_init__(self) -> None:
        if not self.ids:
            raise ValueError("ids: at least one vehicle is needed")
        if len(set(self.ids)) != len(self.ids):
            raise ValueError(f"ids: duplicates in {self.ids}")
        if not (len(self.profiles) == len(self.start_ned_m) == len(self.ids)):
            raise ValueError("profiles, start_ned_m: need one entry per id")
        for profile in self.profiles:
            if profile not in PROFILES:
                raise ValueError(f"profile: must be one of {sorted(PROFILES)}, got {profile!r}")
        if not 0 <= self.base_port <= 65535 - max(self.ids):
            raise ValueError(f"base_port: {self.base_port} + ids must stay within 0..65535")
        if any(not 1 <= self.sysid_base + i <= 254 for i in self.ids):
            raise ValueError(f"sysid_base: {self.sysid_base} + ids must stay within 1..254")
        if self.udpout is not None and not self.udpout_shared and self.udpout[1] + max(self.ids) > 65535:
            raise ValueError(f"udpout: port {self.udpout[1]} + ids must stay within 1..65535")

    def port_of(self, robot_id: int) -> int:
        """UDP port of one vehicle (0 = ephemeral)."""
        return 0 if self.base_port == 0 else self.base_port + robot_id

    def udpout_of(self, robot_id: int) -> tuple[str, int] | None:
        """The ground-station address one vehicle sends to (port + robot id unless shared), or None."""
        if self.udpout is None:
            return None
        host, port = self.udpout
        return (host, port if self.udpout_shared else port + robot_id)


def parse_udpout(text: str | None) -> tuple[str, int] | None:
    """ "HOST:PORT" -> (host, port); None stays None; raises ValueError naming ``--udpout``."""
    if text is None:
        return None
    host, sep, port_text = text.rpartition(":")
    try:
        port = int(port_text)
    except ValueError:
        port = -1
    if not sep or not host or not 1 <= port <= 65535:
        raise ValueError(f"--udpout: expected HOST:PORT with PORT in 1..65535, got {text!r}")
    return host, port


def build_parser() -> argparse.ArgumentParser:
    """The command line; every numeric flag defaults to None so the scenario's value shows through."""
    from swarm.cli_common import OneLineParser, plain_text

    p = OneLineParser(prog="cgvf-simhost", description=plain_text(__doc__.split("\n")[0]))
    add_arguments(p)
    return p


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags, shared by ``cgvf-simhost`` and ``cgvf simhost``."""
    from swarm.cli_common import add_common_arguments, add_scenario_arguments

    add_scenario_arguments(
        p, required=False, swarm=False,
        scenario_help="scenario TOML; its [mavlink] section and robots' initial positions",
    )  # fmt: skip
    p.add_argument("--ids", help="robot ids hosted, e.g. 0-21 or 0,2,5 (default: the scenario's, or 0)")
    p.add_argument("--profile", choices=sorted(PROFILES), help="autopilot profile for every vehicle")
    p.add_argument("--px4-ids", metavar="IDS", help="ids that use the px4 profile (the others use --profile)")
    p.add_argument("--sysid-base", type=int, default=1, help="MAVLink system id = sysid_base + robot id")
    p.add_argument("--base-port", type=int, help="vehicle i listens on UDP base_port + i (0: ephemeral)")
    p.add_argument("--bind", default="127.0.0.1", metavar="HOST", help="address to bind the UDP sockets to")
    d = MAVLINK_DEFAULTS
    p.add_argument("--physics-rate-hz", type=float, metavar="HZ",
                   help=f"vehicle integration steps per second [Hz] (default {d.physics_rate_hz:g})")
    p.add_argument("--telemetry-rate-hz", type=float, metavar="HZ",
                   help=f"default telemetry stream rate [Hz] (default {d.telemetry_rate_hz:g})")
    p.add_argument("--velocity-lag-s", type=float, metavar="S",
                   help=f"first-order lag of the velocity response [s] (default {d.velocity_lag_s:g})")
    p.add_argument("--dynamics", choices=("autopilot", "ideal-lag"),
                   help="vehicle model (default: the scenario's [mavlink] dynamics)")
    p.add_argument("--max-speed-m-s", type=float, metavar="M_S",
                   help=f"speed limit of every vehicle [m/s] (default {d.max_speed_m_s:g})")
    p.add_argument("--max-accel-m-s2", type=float, metavar="M_S2",
                   help=f"acceleration limit of every vehicle [m/s^2] (default {d.max_accel_m_s2:g})")
    p.add_argument("--home", metavar="LAT,LON,ALT_M", help="latitude, longitude [deg] and altitude [m] of "
                                                           "the local origin")
    p.add_argument(
        "--prearm-delay-s", type=float, default=1.0, metavar="S",
        help="arming refused until this long after boot [s] (default 1)",
    )  # fmt: skip
    p.add_argument(
        "--signing-key-file", metavar="FILE",
        help="file (mode 0600) with the MAVLink 2 signing key, 64 hex digits; unsigned input is rejected",
    )
    p.add_argument(
        "--udpout",
        metavar="HOST:PORT",
        help="also send every vehicle's MAVLink to a ground station from boot on, as SITL's udpout:"
        " vehicle i sends to PORT + i (e.g. MAVProxy --master=udpin:0.0.0.0:14550 for vehicle 0)",
    )
    p.add_argument(
        "--udpout-shared",
        action="store_true",
        help="with --udpout, every vehicle sends to PORT itself (one ground station sees them all)",
    )
    p.add_argument(
        "--prearm-delay-for",
        action="append",
        default=[],
        metavar="ID=S",
        help="vehicle ID refuses arming for S seconds after boot (a slow take-off; repeatable)",
    )
    add_common_arguments(p)


def config_from_args(args: argparse.Namespace) -> SimhostConfig:
    """Merge the scenario (if any) and the flags into a :class:`SimhostConfig`."""
    from swarm.keyfile import read_signing_key_file

    values: dict[str, object] = {}
    ids: tuple[int, ...] = (0,)
    profile_of: Callable[[int], str] = lambda _i: "ardupilot"  # noqa: E731
    start: dict[int, tuple[float, float, float]] = {}
    if args.scenario:
        from swarm.scenario import initial_state, load_scenario

        scenario = load_scenario(args.scenario, case=args.case)
        mav = scenario.mavlink
        ids = scenario.robots.ids
        profile_of = mav.profile_of
        values.update(
            base_port=mav.base_port,
            physics_rate_hz=mav.physics_rate_hz,
            telemetry_rate_hz=mav.telemetry_rate_hz,
            velocity_lag_s=mav.velocity_lag_s,
            max_speed_m_s=mav.max_speed_m_s,
            max_accel_m_s2=mav.max_accel_m_s2,
            home=tuple(mav.home),
            dynamics=mav.dynamics,
        )
        x0, _, _ = initial_state(scenario)
        origin = np.asarray(mav.origin_enu_m, dtype=float)
        for row, robot_id in enumerate(ids):
            local_enu = np.asarray(x0[row][:3], dtype=float) + origin if x0.shape[1] == 3 else origin
            # On the ground below its start: ENU (e, n, u) -> NED (n, e, 0).
            start[robot_id] = (float(local_enu[1]), float(local_enu[0]), 0.0)
    if args.ids:
        ids = parse_ids(args.ids)
    if args.profile:
        chosen = args.profile
        profile_of = lambda _i: chosen  # noqa: E731
    px4_ids = set(parse_ids(args.px4_ids, "--px4-ids")) if args.px4_ids else set()
    profiles = tuple("px4" if i in px4_ids else profile_of(i) for i in ids)
    flag_map = {
        "base_port": args.base_port,
        "physics_rate_hz": args.physics_rate_hz,
        "telemetry_rate_hz": args.telemetry_rate_hz,
        "velocity_lag_s": args.velocity_lag_s,
        "max_speed_m_s": args.max_speed_m_s,
        "max_accel_m_s2": args.max_accel_m_s2,
    }
    flag_map["dynamics"] = args.dynamics
    values.update({k: v for k, v in flag_map.items() if v is not None})
    if args.home:
        try:
            lat, lon, alt = (float(v) for v in args.home.split(","))
        except ValueError:
            raise ValueError(f"--home: expected lat,lon,alt_m, got {args.home!r}") from None
        values["home"] = (lat, lon, alt)
    return SimhostConfig(
        ids=ids,
        profiles=profiles,
        # Vehicles without a scenario start on the ground 5 m apart so they never overlap.
        start_ned_m=tuple(start.get(i, (0.0, 5.0 * i, 0.0)) for i in ids),
        sysid_base=args.sysid_base,
        bind_host=args.bind,
        signing_key=read_signing_key_file(args.signing_key_file) if args.signing_key_file else None,
        prearm_delay_s=args.prearm_delay_s,
        udpout=parse_udpout(args.udpout),
        udpout_shared=args.udpout_shared,
        prearm_delay_by_id_s=tuple(_parse_delay(text) for text in args.prearm_delay_for),
        **values,  # type: ignore[arg-type]
    )


def _parse_delay(text: str) -> tuple[int, float]:
    try:
        robot_id, _, seconds = text.partition("=")
        pair = (int(robot_id), float(seconds))
    except ValueError:
        raise ValueError(f"--prearm-delay-for: expected ID=SECONDS, got {text!r}") from None
    if pair[0] < 0 or not pair[1] >= 0:
        raise ValueError(f"--prearm-delay-for: expected ID >= 0 and SECONDS >= 0, got {text!r}")
    return pair


def build_host(cfg: SimhostConfig) -> SimHost:
    """Bind the sockets and build the fleet and endpoints (not yet serving)."""
    params = VehicleParams.uniform(len(cfg.ids), cfg.velocity_lag_s, cfg.max_speed_m_s, cfg.max_accel_m_s2)
    delays = dict(cfg.prearm_delay_by_id_s)
    realistic = cfg.dynamics == "autopilot"

    def prearm_s(robot_id: int, profile: str) -> float:
        if robot_id in delays:
            return delays[robot_id]
        return max(cfg.prearm_delay_s, ARMING_DELAY_S[profile]) if realistic else cfg.prearm_delay_s

    endpoints = [
        MavlinkEndpoint(
            EndpointConfig(
                system_id=cfg.sysid_base + robot_id,
                home_lat_lon_alt=cfg.home,
                telemetry_rate_hz=cfg.telemetry_rate_hz,
                signing_key=cfg.signing_key,
            ),
            make_profile(profile, prearm_s(robot_id, profile), cfg.max_speed_m_s, cfg.velocity_lag_s),
        )
        for robot_id, profile in zip(cfg.ids, cfg.profiles, strict=True)
    ]
    autopilot = AutopilotParams.stack([autopilot_loop(ep.profile) for ep in endpoints]) if realistic else None
    fleet = Fleet(np.array(cfg.start_ned_m, dtype=float), params, autopilot)
    ports = [cfg.port_of(i) for i in cfg.ids]
    udpout = [cfg.udpout_of(i) for i in cfg.ids]
    return SimHost(fleet, endpoints, ports, cfg.physics_rate_hz, cfg.bind_host, udpout=udpout)


def run(
    cfg: SimhostConfig, stop: threading.Event, on_ready: Callable[[SimHost], None] | None = None
) -> SimHost:
    """Serve ``cfg``'s vehicles until ``stop`` is set; returns the (closed) host for its statistics."""
    host = build_host(cfg)
    try:
        if on_ready is not None:
            on_ready(host)
        host.run(stop)
    finally:
        host.close()
    return host


def register(subparsers: Any) -> None:
    """Add ``cgvf simhost`` (the same process as ``cgvf-simhost``) to the ``cgvf`` CLI."""
    parser = subparsers.add_parser("simhost", help="kinematic vehicles speaking MAVLink 2 over UDP")
    add_arguments(parser)
    parser.set_defaults(func=run_from_args)


def run_from_args(args: argparse.Namespace) -> int:
    """Wire signals and run from parsed arguments; returns the exit status."""
    from swarm.cli_common import setup_logging

    setup_logging(args, "%(name)s")
    try:
        cfg = config_from_args(args)
    except ValueError as exc:
        print(f"cgvf-simhost: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        log.info("signal %d: stopping", signum)
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)

    def sends_to(robot_id: int) -> str:
        address = cfg.udpout_of(robot_id)
        return "" if address is None else f"->{address[0]}:{address[1]}"

    bound = threading.Event()

    def ready(host: SimHost) -> None:
        bound.set()
        listing = " ".join(
            f"{i}:sys{cfg.sysid_base + i}:{prof}:udp/{cfg.bind_host}:{port}{sends_to(i)}"
            for i, prof, port in zip(cfg.ids, cfg.profiles, host.ports, strict=True)
        )
        print(f"simhost ready: {len(cfg.ids)} vehicles {listing}", flush=True)

    try:
        host = run(cfg, stop, ready)
    except OSError as exc:
        if bound.is_set():
            raise  # not a user error: the sockets were bound
        # a port in use, an address this machine does not have
        first, last = cfg.port_of(min(cfg.ids)), cfg.port_of(max(cfg.ids))
        ports = f"port {first}" if first == last else f"ports {first}..{last}"
        print(f"cgvf-simhost: --base-port/--bind: cannot bind UDP {ports} on {cfg.bind_host}: "
              f"{exc.strerror or exc}", file=sys.stderr)
        return 2
    log.info("stopped: %s", host.stats)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``cgvf-simhost``."""
    from swarm.procs import enable_stack_dumps

    enable_stack_dumps()
    return run_from_args(build_parser().parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
