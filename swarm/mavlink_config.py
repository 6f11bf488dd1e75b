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
MIN_BASE_PORT = 1024
"""Below this the ports are privileged; vehicle i listens on base_port + i."""


@dataclass(frozen=True)
class MavlinkVehicle:
    """One ``[[mavlink.vehicle]]`` entry: a per-vehicle autopilot profile."""

    id: int
    profile: str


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
    command_lag_s: float | None = None
    """The velocity lag the agents' command compensates (agent.agent.AgentConfig.vehicle_lag_s)
    [s]; None: ``velocity_lag_s``, the simulated vehicles' own. Set it for real vehicles."""

    @property
    def lag_compensated_s(self) -> float:
        """The lag the agents compensate [s]."""
        return self.velocity_lag_s if self.command_lag_s is None else self.command_lag_s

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
    command_lag = None if lag_raw is None else number(lag_raw, "mavlink.command_lag_s", ge=0, le=1.0)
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
        entry.finish()
        vehicles.append(MavlinkVehicle(robot, vehicle_profile))
    table.finish()
    return MavlinkConfig(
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
        command_lag_s=command_lag,
    )
