"""The ``[mavlink]`` section: vehicles speaking MAVLink 2, and its defaults, in one place.

The scenario loader, the simhost and the bridge all read these defaults from
:class:`MavlinkConfig`; a flag of ``cgvf-simhost`` or ``cgvf-bridge`` left unset falls back to
the same value a scenario without ``[mavlink]`` gets.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

from swarm.fields import (
    ScenarioError,
    Table,
    array_of_tables,
    boolean,
    id_range,
    number,
    render,
    string,
    vector,
)

MAVLINK_PROFILES = ("ardupilot", "px4")
DYNAMICS = ("autopilot", "ideal-lag")
"""Simhost vehicle models: "autopilot" flies the profile's GUIDED / OFFBOARD velocity loop with its
parameters' acceleration and jerk limits, delay and arming / take-off times (as slow as the real
copter); "ideal-lag" is a first-order lag of ``velocity_lag_s`` at ``max_accel_m_s2``."""
MAX_COMMAND_LAG_S = 10.0
"""Real copters on stock parameters lag seconds, not tenths (issue 10: ArduCopter 1.6 s + 3.9 s)."""
URL_PLACEHOLDERS = ("id", "port", "sitl")
MIN_BASE_PORT = 1024
"""Below this the ports are privileged; vehicle i listens on base_port + i."""


@dataclass(frozen=True)
class MavlinkVehicle:
    """One ``[[mavlink.vehicle]]`` entry: a per-vehicle autopilot profile."""

    id: int
    profile: str
    url: str | None = None
    """pymavlink connection string of this vehicle (None: ``[mavlink] url`` or the simhost)."""
    origin_enu_m: tuple[float, float, float] | None = None
    """Where the swarm frame's origin sits in this vehicle's local ENU frame (None: the shared one,
    or measured from its home against ``[mavlink] home`` when vehicle URLs are given)."""
    unsigned: bool = False
    """Fly this vehicle without MAVLink signing (it has no key and none is installed)."""


@dataclass(frozen=True)
class MavlinkConfig:
    """``[mavlink]``; the field defaults are the defaults of every process that speaks MAVLink."""

    profile: str = "ardupilot"
    base_port: int = 14560
    physics_rate_hz: float = 200.0
    telemetry_rate_hz: float = 20.0
    setpoint_rate_hz: float = 20.0
    velocity_lag_s: float = 0.1
    max_speed_m_s: float = 15.0
    max_accel_m_s2: float = 20.0
    origin_enu_m: tuple[float, float, float] = (0.0, 0.0, 10.0)
    home: tuple[float, float, float] = (47.397742, 8.545594, 488.0)
    """Latitude [deg], longitude [deg], altitude [m] of the vehicles' local origin."""
    signing: bool = True
    vehicle: tuple[MavlinkVehicle, ...] = ()
    url: str | None = None
    """Template of the vehicles' connection strings (``{id}``, ``{port}`` = base_port + id,
    ``{sitl}`` = 5760 + 10 id); set, or per vehicle in ``[[mavlink.vehicle]] url``, no simhost runs."""
    setup_signing: bool = False
    """Install the run's key on each signed vehicle with SETUP_SIGNING before signing (only over a
    link you trust: the key crosses it in clear)."""
    dynamics: str = "autopilot"
    """The simhost's vehicle model (see DYNAMICS): the profile's autopilot by default, so that a
    scenario that a real copter cannot fly fails on the simhost too; "ideal-lag" is the fast one."""
    command_lag_s: float | None = None
    """The velocity lag the agents' command compensates (agent.agent.AgentConfig.vehicle_lag_s)
    [s]; None: ``velocity_lag_s``, the simulated vehicles' own. Set it for real vehicles."""
    command_delay_s: float = 0.0
    """The dead time the agents' command also compensates (agent.agent.AgentConfig.vehicle_delay_s)
    [s]: an autopilot acts on a setpoint that late (bench/README.md "SITL": on the autopilot model
    compensating delay and lag apart beats a pure lag of their sum)."""

    @property
    def lag_compensated_s(self) -> float:
        """The lag the agents compensate [s]."""
        return self.velocity_lag_s if self.command_lag_s is None else self.command_lag_s

    @property
    def real_vehicles(self) -> bool:
        """True when vehicles are named by URL: ``cgvf up`` starts no simhost."""
        return self.url is not None or any(v.url is not None for v in self.vehicle)

    def _entry(self, robot_id: int) -> MavlinkVehicle | None:
        for v in self.vehicle:
            if v.id == robot_id:
                return v
        return None

    def url_of(self, robot_id: int) -> str | None:
        """Connection string of one vehicle, placeholders filled (None: the simhost's layout)."""
        entry = self._entry(robot_id)
        template = entry.url if entry is not None and entry.url is not None else self.url
        if template is None:
            return None
        return template.format(id=robot_id, port=self.base_port + robot_id, sitl=5760 + 10 * robot_id)

    def origin_of(self, robot_id: int) -> tuple[float, float, float] | None:
        """The vehicle's own ``origin_enu_m`` if the scenario gives one, else None."""
        entry = self._entry(robot_id)
        return entry.origin_enu_m if entry is not None else None

    def signed(self, robot_id: int) -> bool:
        """Whether the bridge signs its link to this vehicle."""
        entry = self._entry(robot_id)
        return self.signing and not (entry is not None and entry.unsigned)

    def profile_of(self, robot_id: int) -> str:
        """The profile of one vehicle: its ``[[mavlink.vehicle]]`` entry or the default."""
        for v in self.vehicle:
            if v.id == robot_id:
                return v.profile
        return self.profile

    def as_dict(self) -> dict[str, Any]:
        """A TOML-friendly mapping that :func:`parse_mavlink_config` reads back to an equal config."""
        out = asdict(self)
        if self.command_lag_s is None:
            del out["command_lag_s"]  # TOML has no null: absent means "the vehicles' own lag"
        if not self.vehicle:
            del out["vehicle"]
        else:
            for entry in out["vehicle"]:
                for key in ("url", "origin_enu_m"):
                    if entry[key] is None:
                        del entry[key]
                    elif key == "origin_enu_m":
                        entry[key] = list(entry[key])
        if self.url is None:
            del out["url"]
        out["origin_enu_m"] = list(self.origin_enu_m)
        out["home"] = list(self.home)
        return out


DEFAULTS = MavlinkConfig()


def parse_mavlink_config(raw: Mapping[str, Any] | None, ids: Sequence[int]) -> MavlinkConfig:
    """Read ``[mavlink]`` for the robots ``ids``; bad values raise a ScenarioError naming the field."""
    table = Table({} if raw is None else raw, "mavlink")
    d = DEFAULTS

    def get(key: str) -> Any:
        default = getattr(d, key)
        return table.get(key, list(default) if isinstance(default, tuple) else default)

    profile = string(get("profile"), "mavlink.profile", MAVLINK_PROFILES)
    top = 65535 - min(max(ids) if ids else 0, 253)  # vehicle ids stop at 253 (system ids at 254)
    base_port = number(get("base_port"), "mavlink.base_port", ge=MIN_BASE_PORT, le=top, integer=True)
    physics = number(get("physics_rate_hz"), "mavlink.physics_rate_hz", gt=0, le=10_000.0)
    telemetry = number(get("telemetry_rate_hz"), "mavlink.telemetry_rate_hz", gt=0, le=1000.0)
    setpoint = number(get("setpoint_rate_hz"), "mavlink.setpoint_rate_hz", gt=0, le=1000.0)
    lag = number(get("velocity_lag_s"), "mavlink.velocity_lag_s", ge=0)
    speed = number(get("max_speed_m_s"), "mavlink.max_speed_m_s", gt=0)
    accel = number(get("max_accel_m_s2"), "mavlink.max_accel_m_s2", gt=0)
    origin = vector(get("origin_enu_m"), "mavlink.origin_enu_m", 3)
    home = vector(get("home"), "mavlink.home", 3)
    if not -90 <= home[0] <= 90:
        raise ScenarioError(f"mavlink.home[0]: latitude must be in [-90, 90] degrees, got {render(home[0])}")
    if not -180 <= home[1] <= 180:
        raise ScenarioError(
            f"mavlink.home[1]: longitude must be in [-180, 180] degrees, got {render(home[1])}"
        )
    signing = boolean(get("signing"), "mavlink.signing")
    lag_raw = table.get("command_lag_s", None)
    command_lag = (
        None if lag_raw is None else number(lag_raw, "mavlink.command_lag_s", ge=0, le=MAX_COMMAND_LAG_S)
    )
    command_delay = number(get("command_delay_s"), "mavlink.command_delay_s", ge=0, le=MAX_COMMAND_LAG_S)
    url_raw = table.get("url", None)
    url = None if url_raw is None else _url(url_raw, "mavlink.url")
    setup_signing = boolean(get("setup_signing"), "mavlink.setup_signing")
    dynamics = string(get("dynamics"), "mavlink.dynamics", DYNAMICS)
    vehicles: list[MavlinkVehicle] = []
    for v, item in enumerate(array_of_tables(table.get("vehicle", []), "mavlink.vehicle")):
        entry = Table(item, f"mavlink.vehicle[{v}]")
        robot = number(entry.get("id"), entry.name("id"), ge=0, integer=True)
        if robot not in ids:
            raise ScenarioError(
                f"{entry.name('id')}: no robot with id {robot} (robots have ids {id_range(ids)})"
            )
        if any(x.id == robot for x in vehicles):
            raise ScenarioError(f"{entry.name('id')}: vehicle {robot} listed twice")
        vehicle_profile = string(entry.get("profile", profile), entry.name("profile"), MAVLINK_PROFILES)
        vehicle_url_raw = entry.get("url", None)
        vehicle_url = None if vehicle_url_raw is None else _url(vehicle_url_raw, entry.name("url"))
        origin_raw = entry.get("origin_enu_m", None)
        vehicle_origin = None
        if origin_raw is not None:
            o = vector(origin_raw, entry.name("origin_enu_m"), 3)
            vehicle_origin = (o[0], o[1], o[2])
        unsigned = boolean(entry.get("unsigned", False), entry.name("unsigned"))
        entry.finish()
        vehicles.append(MavlinkVehicle(robot, vehicle_profile, vehicle_url, vehicle_origin, unsigned))
    table.finish()
    config = MavlinkConfig(
        profile=profile,
        base_port=base_port,
        physics_rate_hz=physics,
        telemetry_rate_hz=telemetry,
        setpoint_rate_hz=setpoint,
        velocity_lag_s=lag,
        max_speed_m_s=speed,
        max_accel_m_s2=accel,
        origin_enu_m=(origin[0], origin[1], origin[2]),
        home=(home[0], home[1], home[2]),
        signing=signing,
        vehicle=tuple(vehicles),
        url=url,
        setup_signing=setup_signing,
        dynamics=dynamics,
        command_lag_s=command_lag,
        command_delay_s=command_delay,
    )
    if config.real_vehicles:
        seen: dict[str, int] = {}
        for robot in ids:
            vehicle_url = config.url_of(robot)
            if vehicle_url is None:
                raise ScenarioError(
                    f"mavlink.url: robot {robot} has no vehicle URL (give [mavlink] url or one per vehicle)"
                )
            if vehicle_url in seen:
                raise ScenarioError(
                    f"mavlink.vehicle: robots {seen[vehicle_url]} and {robot} share the URL {vehicle_url!r}"
                )
            seen[vehicle_url] = robot
    return config


def _url(value: Any, name: str) -> str:
    """A pymavlink connection string, or a template of one with only the known placeholders."""
    text = string(value, name)
    try:
        text.format(**{key: 0 for key in URL_PLACEHOLDERS})
    except (KeyError, IndexError, ValueError):
        raise ScenarioError(
            f"{name}: placeholders may be {{id}}, {{port}}, {{sitl}}, got {render(text)}"
        ) from None
    if ":" not in text:
        raise ScenarioError(
            f"{name}: expected a connection string like tcp:127.0.0.1:{{sitl}}, got {render(text)}"
        )
    return text
