"""Scenario files (TOML) -> one frozen :class:`Scenario`, and back.

The schema is ``docs/SCENARIO.md``. Every process of the swarm and ``cgvf sim`` read the
same file through :func:`load_scenario`, so a typo or a bad value is caught once, before
anything starts, with a one-line :class:`ScenarioError` naming the field::

    law.safe_radius: must be < law.sensing_radius (0.6), got 0.7

Unknown keys are errors (a misspelt key must not silently fall back to a default).
:func:`scenario_to_toml` writes the *resolved* scenario - every default filled in, the
selected case merged - which a run directory keeps so a run can be reproduced and
reported without the original file.

Named variants: ``[cases.NAME]`` tables are partial scenarios deep-merged over the top
level (tables merge key by key; arrays, including arrays of tables, are replaced).
The case used is the ``case`` argument, else the top-level ``case = "NAME"`` key, else the
first case in the file. CLI flags become ``overrides`` (dotted keys), applied last.
"""

from __future__ import annotations

import difflib
import json
import math
import re
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from cgvf.law import LawParams
from cgvf.networked import SafetyConfig
from cgvf.surfaces import SURFACE_KINDS, Surface
from cgvf.types import FloatArray

ESTIMATOR_GRAPHS = ("ring", "complete", "path")
VEHICLE_KINDS = ("ideal", "mavlink")
MAVLINK_PROFILES = ("ardupilot", "px4")
SIM_METHODS = ("RK45", "RK23", "DOP853", "Radau", "BDF", "LSODA", "fixed")
_SWARM_ID = re.compile(r"^[A-Za-z0-9_-]+$")


class ScenarioError(ValueError):
    """A scenario that cannot be used; the message is one line naming the field."""


# ---------------------------------------------------------------------------------------
# The frozen configuration


@dataclass(frozen=True)
class SurfaceConfig:
    """``[surface]``: a kind and its kind-specific parameters (passed to ``make_surface``)."""

    kind: str
    params: Mapping[str, Any]


@dataclass(frozen=True)
class LawConfig:
    """``[law]``: gains and radii of eq. (desired_law), (sening_neighbor), (exam_poten_func).

    ``k`` has shape (1, n) (the same gains for every robot) or (N, n); ``c`` length 1 or N.
    """

    k: tuple[tuple[float, ...], ...]
    c: tuple[float, ...]
    sensing_radius: float
    safe_radius: float
    m: tuple[float, float]


@dataclass(frozen=True)
class TargetConfig:
    """``[target]``: the virtual target of eq. (dynamic_virtual_target)."""

    omega0: tuple[float, float]
    rate_hz: float
    heard_by: str | tuple[int, ...]

    @property
    def heard_by_all(self) -> bool:
        return self.heard_by == "all"


@dataclass(frozen=True)
class EstimatorConfig:
    """``[estimator]``: the distributed Omega* estimator used when not every robot hears the target."""

    graph: str | tuple[tuple[int, int], ...]
    gain: float


@dataclass(frozen=True)
class RobotInitial:
    """One ``[[robots.initial]]`` entry: a robot's id, position [m] and virtual coordinates [rad]."""

    id: int
    x: tuple[float, ...]
    omega: tuple[float, float]


@dataclass(frozen=True)
class RobotsConfig:
    """``[robots]``: either generated (count, seed, spreads) or explicit ``initial`` states."""

    count: int
    seed: int
    position_spread_m: float
    omega_spread_rad: float
    initial: tuple[RobotInitial, ...] = ()

    @property
    def ids(self) -> tuple[int, ...]:
        """Robot ids: those of ``initial`` when explicit, else 0..count-1."""
        return tuple(r.id for r in self.initial) if self.initial else tuple(range(self.count))


@dataclass(frozen=True)
class RunConfig:
    """``[run]``: horizon, sampling, the metrics window and the reference simulator's integrator."""

    duration_s: float
    sample_dt_s: float
    metrics_window_s: float
    method: str
    fixed_step_s: float
    rtol: float
    atol: float


@dataclass(frozen=True)
class SwarmConfig:
    """``[swarm]``: the multi-process swarm (issue 3)."""

    id: str
    control_rate_hz: float
    publish_rate_hz: float
    neighbour_timeout_s: float
    vehicles: str
    substep_s: float = 0.02
    """The agents' integration sub-step of their own Omega (cgvf.networked.SafetyConfig) [s]."""
    diagnostics_rate_hz: float = 10.0
    """How often each agent reports to the recorder [Hz]; the recorder interpolates linearly
    between reports, which cuts the corners of fast curved motion (pair distances read up to
    ~0.02 rad low at 10 Hz on the reference trajectory; a quarter of that at twice the rate)."""


@dataclass(frozen=True)
class MavlinkVehicle:
    """One ``[[mavlink.vehicle]]`` entry: a per-vehicle autopilot profile."""

    id: int
    profile: str


@dataclass(frozen=True)
class MavlinkConfig:
    """``[mavlink]``: vehicles speaking MAVLink 2 (issue 4)."""

    profile: str
    base_port: int
    physics_rate_hz: float
    telemetry_rate_hz: float
    setpoint_rate_hz: float
    velocity_lag_s: float
    max_speed_m_s: float
    max_accel_m_s2: float
    origin_enu_m: tuple[float, float, float]
    home: tuple[float, float, float]
    signing: bool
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


@dataclass(frozen=True)
class Scenario:
    """A whole resolved scenario. ``n`` is the surface's ambient dimension.

    ``link`` is the validated ``[link]`` table with defaults filled (a read-only mapping);
    :func:`build_link_config` turns it into ``swarm.link.LinkConfig``.
    """

    name: str
    description: str
    case: str | None
    surface: SurfaceConfig
    law: LawConfig
    target: TargetConfig
    estimator: EstimatorConfig
    robots: RobotsConfig
    run: RunConfig
    swarm: SwarmConfig
    link: Mapping[str, Any]
    mavlink: MavlinkConfig
    n: int


# ---------------------------------------------------------------------------------------
# Reading tables with field names in every error

_MISSING: Any = object()


def _render(value: Any) -> str:
    """A value as the user wrote it (TOML-like), for error messages."""
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, Mapping):
        return "a table"
    if isinstance(value, list | tuple):
        inner = ", ".join(_render(v) for v in value[:6])
        return f"[{inner}{', ...' if len(value) > 6 else ''}]"
    return repr(value)


class _Table:
    """One TOML table being read: remembers which keys were used, so leftovers are errors."""

    def __init__(self, data: Any, path: str) -> None:
        if not isinstance(data, Mapping):
            raise ScenarioError(f"{path or 'scenario'}: must be a table, got {_render(data)}")
        self.data = data
        self.path = path
        self.used: set[str] = set()

    def name(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def get(self, key: str, default: Any = _MISSING) -> Any:
        self.used.add(key)
        if key in self.data:
            return self.data[key]
        if default is _MISSING:
            raise ScenarioError(f"{self.name(key)}: required key is missing")
        return default

    def has(self, key: str) -> bool:
        return key in self.data

    def finish(self, allowed: Sequence[str] = ()) -> None:
        known = self.used | set(allowed)
        for key in self.data:
            if key not in known:
                close = difflib.get_close_matches(key, sorted(known), n=1)
                hint = f" (did you mean {close[0]}?)" if close else ""
                raise ScenarioError(f"{self.name(key)}: unknown key{hint}")


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _number(
    value: Any,
    name: str,
    *,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
    integer: bool = False,
) -> Any:
    kind = "an integer" if integer else "a number"
    bounds = [f"{op} {b:g}" for op, b in ((">", gt), (">=", ge), ("<", lt), ("<=", le)) if b is not None]
    need = kind + (" " + " and ".join(bounds) if bounds else "")
    ok_type = isinstance(value, int) and not isinstance(value, bool) if integer else _is_number(value)
    if not ok_type or (not integer and not math.isfinite(value)):
        raise ScenarioError(f"{name}: must be {need}, got {_render(value)}")
    if (
        (gt is not None and not value > gt)
        or (ge is not None and not value >= ge)
        or (lt is not None and not value < lt)
        or (le is not None and not value <= le)
    ):
        raise ScenarioError(f"{name}: must be {need}, got {_render(value)}")
    return int(value) if integer else float(value)


def _string(value: Any, name: str, choices: Sequence[str] | None = None) -> str:
    if not isinstance(value, str):
        raise ScenarioError(f"{name}: must be a string, got {_render(value)}")
    if choices is not None and value not in choices:
        raise ScenarioError(f"{name}: must be one of {' | '.join(choices)}, got {_render(value)}")
    return value


def _boolean(value: Any, name: str) -> bool:
    if not isinstance(value, bool):
        raise ScenarioError(f"{name}: must be true or false, got {_render(value)}")
    return value


def _vector(value: Any, name: str, length: int | None = None) -> tuple[float, ...]:
    what = f"a list of {length} numbers" if length is not None else "a list of numbers"
    if not isinstance(value, list | tuple) or not all(_is_number(v) and math.isfinite(v) for v in value):
        raise ScenarioError(f"{name}: must be {what}, got {_render(value)}")
    if length is not None and len(value) != length:
        raise ScenarioError(f"{name}: must be {what}, got {len(value)}")
    if not value:
        raise ScenarioError(f"{name}: must be {what}, got an empty list")
    return tuple(float(v) for v in value)


def _freeze(value: Any) -> Any:
    if isinstance(value, Mapping):
        return MappingProxyType({k: _freeze(v) for k, v in value.items()})
    if isinstance(value, list | tuple):
        return tuple(_freeze(v) for v in value)
    return value


def _thaw(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {k: _thaw(v) for k, v in value.items()}
    if isinstance(value, tuple | list):
        return [_thaw(v) for v in value]
    return value


# ---------------------------------------------------------------------------------------
# Sections


def _make_surface(kind: str, params: Mapping[str, Any]) -> Surface:
    from cgvf.surfaces import make_surface

    return make_surface(kind, **_thaw(params))


def _surface_error(exc: Exception) -> ScenarioError:
    """A surface library error as a one-line scenario error under ``surface.``."""
    message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    if message.startswith("surface"):
        return ScenarioError(message)
    return ScenarioError(f"surface: {message}")


def _read_surface(raw: Any) -> tuple[SurfaceConfig, int]:
    table = _Table(raw, "surface")
    kind = _string(table.get("kind"), "surface.kind", SURFACE_KINDS)
    params = {k: v for k, v in table.data.items() if k != "kind"}
    config = SurfaceConfig(kind, _freeze(params))
    try:
        surface = _make_surface(kind, config.params)
    except ScenarioError:
        raise
    except (ValueError, TypeError, KeyError, ImportError, AttributeError, SyntaxError) as exc:
        raise _surface_error(exc) from exc
    n = int(surface.n)
    if n < 2:
        raise ScenarioError(f"surface: must live in R^n with n >= 2, got n = {n}")
    return config, n


def _read_gains(value: Any, name: str, width: int, count: int) -> tuple[tuple[float, ...], ...]:
    if _is_number(value):
        row = (_number(value, name, gt=0),) * width
        return (row,)
    if isinstance(value, list) and value and all(isinstance(v, list) for v in value):
        if len(value) != count:
            raise ScenarioError(f"{name}: per-robot gains need {count} rows (robots.count), got {len(value)}")
        rows = tuple(_vector(v, f"{name}[{i}]", width) for i, v in enumerate(value))
    else:
        rows = (_vector(value, name, width),)
    for i, row in enumerate(rows):
        for j, gain in enumerate(row):
            if gain <= 0:
                where = f"{name}[{i}][{j}]" if len(rows) > 1 else f"{name}[{j}]"
                raise ScenarioError(f"{where}: must be a number > 0, got {_render(gain)}")
    return rows


def _read_law(raw: Any, n: int, count: int) -> LawConfig:
    table = _Table(raw, "law")
    k = _read_gains(table.get("k", 0.6), "law.k", n, count)
    c_raw = table.get("c", 3.0)
    if isinstance(c_raw, list):
        c = _vector(c_raw, "law.c", count)
        for i, value in enumerate(c):
            if value <= 0:
                raise ScenarioError(f"law.c[{i}]: must be a number > 0, got {_render(value)}")
    else:
        c = (_number(c_raw, "law.c", gt=0),)
    big_r = _number(table.get("sensing_radius", 0.6), "law.sensing_radius", gt=0)
    small_r = _number(table.get("safe_radius", 0.4), "law.safe_radius", gt=0)
    if not small_r < big_r:
        raise ScenarioError(
            f"law.safe_radius: must be < law.sensing_radius ({big_r:g}), got {_render(small_r)}"
        )
    m = _vector(table.get("m", [-1.0, 1.0]), "law.m", 2)
    for j, value in enumerate(m):
        if value == 0:
            raise ScenarioError(f"law.m[{j}]: must be non-zero (m_(n+{j + 1})), got 0.0")
    table.finish()
    return LawConfig(k, c, big_r, small_r, (m[0], m[1]))


def _read_ids(value: Any, name: str, ids: Sequence[int]) -> tuple[int, ...]:
    if not isinstance(value, list) or not value:
        raise ScenarioError(f'{name}: must be "all" or a non-empty list of robot ids, got {_render(value)}')
    out = []
    for i, item in enumerate(value):
        robot = _number(item, f"{name}[{i}]", integer=True)
        if robot not in ids:
            raise ScenarioError(f"{name}[{i}]: no robot with id {robot} (robots have ids {_id_range(ids)})")
        if robot in out:
            raise ScenarioError(f"{name}[{i}]: robot id {robot} listed twice")
        out.append(robot)
    return tuple(out)


def _id_range(ids: Sequence[int]) -> str:
    if list(ids) == list(range(len(ids))):
        return f"0..{len(ids) - 1}"
    return ", ".join(str(i) for i in ids)


def _read_target(raw: Any, ids: Sequence[int]) -> TargetConfig:
    table = _Table(raw, "target")
    omega0 = _vector(table.get("omega0", [0.0, 0.0]), "target.omega0", 2)
    rate = _number(table.get("rate_hz", 20.0), "target.rate_hz", gt=0)
    heard = table.get("heard_by", "all")
    heard_by: str | tuple[int, ...]
    if isinstance(heard, str):
        if heard != "all":
            raise ScenarioError(
                f'target.heard_by: must be "all" or a list of robot ids, got {_render(heard)}'
            )
        heard_by = "all"
    else:
        heard_by = _read_ids(heard, "target.heard_by", ids)
    table.finish()
    return TargetConfig((omega0[0], omega0[1]), rate, heard_by)


def _read_estimator(raw: Any, ids: Sequence[int]) -> EstimatorConfig:
    table = _Table(raw, "estimator")
    graph_raw = table.get("graph", "ring")
    graph: str | tuple[tuple[int, int], ...]
    if isinstance(graph_raw, str):
        graph = _string(graph_raw, "estimator.graph", ESTIMATOR_GRAPHS)
    elif isinstance(graph_raw, list) and graph_raw:
        edges = []
        for e, edge in enumerate(graph_raw):
            name = f"estimator.graph[{e}]"
            if not isinstance(edge, list) or len(edge) != 2:
                raise ScenarioError(f"{name}: must be an edge [i, j] of two robot ids, got {_render(edge)}")
            i, j = (_number(v, name, integer=True) for v in edge)
            for v in (i, j):
                if v not in ids:
                    raise ScenarioError(f"{name}: no robot with id {v} (robots have ids {_id_range(ids)})")
            if i == j:
                raise ScenarioError(f"{name}: an edge must join two different robots, got [{i}, {j}]")
            edges.append((i, j))
        graph = tuple(edges)
    else:
        raise ScenarioError(
            f"estimator.graph: must be one of {' | '.join(ESTIMATOR_GRAPHS)} or a list of [i, j] edges, "
            f"got {_render(graph_raw)}"
        )
    gain = _number(table.get("gain", 5.0), "estimator.gain", gt=0)
    table.finish()
    return EstimatorConfig(graph, gain)


def _read_robots(raw: Any, n: int) -> RobotsConfig:
    table = _Table(raw, "robots")
    seed = _number(table.get("seed", 1), "robots.seed", ge=0, integer=True)
    spread_x = _number(table.get("position_spread_m", 3.0), "robots.position_spread_m", ge=0)
    spread_w = _number(table.get("omega_spread_rad", 2.0), "robots.omega_spread_rad", gt=0)
    initial_raw = table.get("initial", [])
    initial: list[RobotInitial] = []
    if not isinstance(initial_raw, list):
        raise ScenarioError(
            f"robots.initial: must be an array of tables [[robots.initial]], got {_render(initial_raw)}"
        )
    for i, item in enumerate(initial_raw):
        entry = _Table(item, f"robots.initial[{i}]")
        robot_id = _number(entry.get("id"), f"robots.initial[{i}].id", ge=0, integer=True)
        if any(r.id == robot_id for r in initial):
            raise ScenarioError(f"robots.initial[{i}].id: robot id {robot_id} used twice")
        x = _vector(entry.get("x"), f"robots.initial[{i}].x", n)
        omega = _vector(entry.get("omega"), f"robots.initial[{i}].omega", 2)
        entry.finish()
        initial.append(RobotInitial(robot_id, x, (omega[0], omega[1])))
    if initial:
        count_raw = table.get("count", len(initial))
        count = _number(count_raw, "robots.count", ge=1, integer=True)
        if count != len(initial):
            raise ScenarioError(
                f"robots.count: must equal the number of [[robots.initial]] entries ({len(initial)}), "
                f"got {count}"
            )
    else:
        count = _number(table.get("count", 22), "robots.count", ge=1, integer=True)
    table.finish()
    return RobotsConfig(count, seed, spread_x, spread_w, tuple(initial))


def _check_assumption_2(robots: RobotsConfig, safe_radius: float) -> None:
    """Explicit initial Omega must satisfy Assumption 2: all pairwise distances > r."""
    if len(robots.initial) < 2:
        return
    w = np.array([r.omega for r in robots.initial])
    diff = w[:, None, :] - w[None, :, :]
    dist = np.linalg.norm(diff, axis=2) + np.diag(np.full(len(w), np.inf))
    i, j = np.unravel_index(np.argmin(dist), dist.shape)
    if dist[i, j] <= safe_radius:
        lo, hi = sorted((int(i), int(j)))
        raise ScenarioError(
            f"robots.initial[{hi}].omega: Assumption 2 needs every pairwise Omega distance > law.safe_radius "
            f"({safe_radius:g}), got {float(dist[i, j]):.6g} to robots.initial[{lo}]"
        )


def _read_run(raw: Any) -> RunConfig:
    table = _Table(raw, "run")
    duration = _number(table.get("duration_s", 60.0), "run.duration_s", gt=0)
    sample = _number(table.get("sample_dt_s", 0.05), "run.sample_dt_s", gt=0, le=duration)
    # a window longer than the run (e.g. a short --duration) simply means the whole run
    window = _number(table.get("metrics_window_s", 5.0), "run.metrics_window_s", gt=0)
    # BDF: the barrier makes the loop stiff; an implicit method is 6x faster than RK45 on the
    # paper's case and leaves no solver chatter in the rates (bench/README.md)
    method = _string(table.get("method", "BDF"), "run.method", SIM_METHODS)
    fixed = _number(table.get("fixed_step_s", 1e-3), "run.fixed_step_s", gt=0, le=sample)
    rtol = _number(table.get("rtol", 1e-8), "run.rtol", gt=0, lt=1)
    atol = _number(table.get("atol", 1e-10), "run.atol", gt=0)
    table.finish()
    return RunConfig(duration, sample, window, method, fixed, rtol, atol)


def _read_swarm(raw: Any) -> SwarmConfig:
    table = _Table(raw, "swarm")
    swarm_id = _string(table.get("id", "demo"), "swarm.id")
    if not _SWARM_ID.match(swarm_id):
        raise ScenarioError(
            "swarm.id: must be letters, digits, '_' or '-' (it is part of Zenoh keys), "
            f"got {_render(swarm_id)}"
        )
    control = _number(table.get("control_rate_hz", 50.0), "swarm.control_rate_hz", gt=0)
    # 25 Hz: every agent hears every other (N^2 deliveries), which costs more CPU than the law;
    # the speed promises keep stale neighbours safe (docs/NETWORKED.md)
    publish = _number(table.get("publish_rate_hz", 25.0), "swarm.publish_rate_hz", gt=0)
    timeout = _number(table.get("neighbour_timeout_s", 0.5), "swarm.neighbour_timeout_s", gt=0)
    vehicles = _string(table.get("vehicles", "ideal"), "swarm.vehicles", VEHICLE_KINDS)
    substep = _number(table.get("substep_s", 0.02), "swarm.substep_s", gt=0)
    gap_rate = SafetyConfig().gap_rate
    if not 2.0 * substep * gap_rate < 1.0:
        # the safety rule's discrete guarantee (docs/NETWORKED.md, section 3)
        raise ScenarioError(
            f"swarm.substep_s: must be < {0.5 / gap_rate:g} s (2 h gap_rate < 1), got {_render(substep)}"
        )
    diagnostics = _number(table.get("diagnostics_rate_hz", 10.0), "swarm.diagnostics_rate_hz", gt=0)
    table.finish()
    return SwarmConfig(swarm_id, control, publish, timeout, vehicles, substep, diagnostics)


_LINK_DEFAULTS: dict[str, Any] = {
    "loss": 0.0,
    "delay_s": 0.0,
    "jitter_s": 0.0,
    "reorder": False,
    "seed": 0,
}
_BURST_KEYS = ("p_good_to_bad", "p_bad_to_good", "loss_good", "loss_bad")


def _read_link_values(table: _Table, *, defaults: bool) -> dict[str, Any]:
    """The per-link keys (loss, delay, jitter, reorder, burst) of ``[link]`` or an override."""
    out: dict[str, Any] = {}

    def take(key: str, read: Callable[[Any, str], Any]) -> None:
        if table.has(key) or defaults:
            out[key] = read(table.get(key, _LINK_DEFAULTS.get(key)), table.name(key))

    take("loss", lambda v, nm: _number(v, nm, ge=0, le=1))
    take("delay_s", lambda v, nm: _number(v, nm, ge=0))
    take("jitter_s", lambda v, nm: _number(v, nm, ge=0))
    take("reorder", _boolean)
    if table.has("burst"):
        burst = _Table(table.get("burst"), table.name("burst"))
        out["burst"] = {k: _number(burst.get(k), burst.name(k), ge=0, le=1) for k in _BURST_KEYS}
        burst.finish()
    return out


def _read_link(raw: Any, ids: Sequence[int]) -> Mapping[str, Any]:
    table = _Table(raw, "link")
    out = _read_link_values(table, defaults=True)
    out["seed"] = _number(table.get("seed", 0), "link.seed", ge=0, integer=True)
    overrides_raw = table.get("override", [])
    if not isinstance(overrides_raw, list):
        raise ScenarioError(
            f"link.override: must be an array of tables [[link.override]], got {_render(overrides_raw)}"
        )
    overrides = []
    for o, item in enumerate(overrides_raw):
        entry = _Table(item, f"link.override[{o}]")
        rule: dict[str, Any] = {}
        for end in ("from", "to"):
            value = entry.get(end, "*")
            if isinstance(value, str):
                rule[end] = _string(value, entry.name(end), ("target", "*"))
            else:
                robot = _number(value, entry.name(end), ge=0, integer=True)
                if robot not in ids:
                    raise ScenarioError(
                        f"{entry.name(end)}: no robot with id {robot} (robots have ids {_id_range(ids)})"
                    )
                rule[end] = robot
        rule.update(_read_link_values(entry, defaults=False))
        entry.finish(("loss", "delay_s", "jitter_s", "reorder", "burst"))
        overrides.append(rule)
    if overrides:
        out["override"] = overrides
    table.finish()
    try:
        from swarm.link import parse_link_config
    except ImportError:
        pass
    else:
        try:
            parse_link_config(out, where="link")
        except ValueError as exc:
            raise ScenarioError(str(exc).splitlines()[0]) from exc
    return _freeze(out)


def _read_mavlink(raw: Any, ids: Sequence[int]) -> MavlinkConfig:
    table = _Table(raw, "mavlink")
    profile = _string(table.get("profile", "ardupilot"), "mavlink.profile", MAVLINK_PROFILES)
    top = 65535 - (max(ids) if ids else 0)
    base_port = _number(table.get("base_port", 14560), "mavlink.base_port", ge=1024, le=top, integer=True)
    physics = _number(table.get("physics_rate_hz", 200.0), "mavlink.physics_rate_hz", gt=0)
    telemetry = _number(table.get("telemetry_rate_hz", 20.0), "mavlink.telemetry_rate_hz", gt=0)
    setpoint = _number(table.get("setpoint_rate_hz", 20.0), "mavlink.setpoint_rate_hz", gt=0)
    lag = _number(table.get("velocity_lag_s", 0.1), "mavlink.velocity_lag_s", ge=0)
    speed = _number(table.get("max_speed_m_s", 15.0), "mavlink.max_speed_m_s", gt=0)
    accel = _number(table.get("max_accel_m_s2", 20.0), "mavlink.max_accel_m_s2", gt=0)
    origin = _vector(table.get("origin_enu_m", [0.0, 0.0, 10.0]), "mavlink.origin_enu_m", 3)
    home = _vector(table.get("home", [47.397742, 8.545594, 488.0]), "mavlink.home", 3)
    if not -90 <= home[0] <= 90:
        raise ScenarioError(f"mavlink.home[0]: latitude must be in [-90, 90] degrees, got {_render(home[0])}")
    if not -180 <= home[1] <= 180:
        raise ScenarioError(
            f"mavlink.home[1]: longitude must be in [-180, 180] degrees, got {_render(home[1])}"
        )
    signing = _boolean(table.get("signing", True), "mavlink.signing")
    lag_raw = table.get("command_lag_s", None)
    command_lag = None if lag_raw is None else _number(lag_raw, "mavlink.command_lag_s", ge=0, le=1.0)
    vehicles_raw = table.get("vehicle", [])
    if not isinstance(vehicles_raw, list):
        raise ScenarioError(
            f"mavlink.vehicle: must be an array of tables [[mavlink.vehicle]], got {_render(vehicles_raw)}"
        )
    vehicles: list[MavlinkVehicle] = []
    for v, item in enumerate(vehicles_raw):
        entry = _Table(item, f"mavlink.vehicle[{v}]")
        robot = _number(entry.get("id"), entry.name("id"), ge=0, integer=True)
        if robot not in ids:
            raise ScenarioError(
                f"{entry.name('id')}: no robot with id {robot} (robots have ids {_id_range(ids)})"
            )
        if any(x.id == robot for x in vehicles):
            raise ScenarioError(f"{entry.name('id')}: vehicle {robot} listed twice")
        vehicle_profile = _string(entry.get("profile", profile), entry.name("profile"), MAVLINK_PROFILES)
        entry.finish()
        vehicles.append(MavlinkVehicle(robot, vehicle_profile))
    table.finish()
    return MavlinkConfig(
        profile,
        base_port,
        physics,
        telemetry,
        setpoint,
        lag,
        speed,
        accel,
        (origin[0], origin[1], origin[2]),
        (home[0], home[1], home[2]),
        signing,
        tuple(vehicles),
        command_lag,
    )


def _check_estimator_graph(estimator: EstimatorConfig, target: TargetConfig, ids: Sequence[int]) -> None:
    """When some robots do not hear the target, the estimator's graph condition must hold."""
    if target.heard_by_all:
        return
    try:
        from cgvf.estimator import build_graph, check_estimator_graph
    except ImportError:
        return
    index = {robot: i for i, robot in enumerate(ids)}
    spec: Any = estimator.graph
    if not isinstance(spec, str):
        spec = [(index[i], index[j]) for i, j in spec]
    pinned = np.zeros(len(ids), dtype=bool)
    pinned[[index[i] for i in target.heard_by]] = True
    try:
        adjacency = build_graph(spec, len(ids))
        check_estimator_graph(adjacency, pinned)
    except ValueError as exc:
        raise ScenarioError(f"estimator.graph: {str(exc).splitlines()[0]}") from exc


# ---------------------------------------------------------------------------------------
# Cases, overrides, loading

_TOP_KEYS = (
    "name",
    "description",
    "case",
    "cases",
    "surface",
    "law",
    "target",
    "estimator",
    "robots",
    "run",
    "swarm",
    "link",
    "mavlink",
)


def _deep_merge(base: Mapping[str, Any], patch: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in patch.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def _select_case(data: Mapping[str, Any], case: str | None) -> tuple[dict[str, Any], str | None]:
    cases = data.get("cases")
    body = {k: v for k, v in data.items() if k != "cases"}
    default = data.get("case")
    if default is not None and not isinstance(default, str):
        raise ScenarioError(f"case: must be a string naming a case, got {_render(default)}")
    if cases is None:
        # A resolved scenario records its case; asking for that same case again is fine.
        if case is not None and case != default:
            raise ScenarioError(f"case: the scenario defines no [cases], got {_render(case)}")
        return body, default
    if not isinstance(cases, Mapping) or not cases:
        raise ScenarioError(f"cases: must be a table of named partial scenarios, got {_render(cases)}")
    chosen = case if case is not None else default if default is not None else next(iter(cases))
    if chosen not in cases:
        raise ScenarioError(f"case: no case named {_render(chosen)} (available: {', '.join(cases)})")
    patch = cases[chosen]
    if not isinstance(patch, Mapping):
        raise ScenarioError(f"cases.{chosen}: must be a table, got {_render(patch)}")
    for key in patch:
        if key in ("case", "cases"):
            raise ScenarioError(f"cases.{chosen}.{key}: a case cannot contain {key}")
    merged = _deep_merge(body, patch)
    merged["case"] = chosen
    return merged, chosen


def _apply_overrides(data: dict[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    out = _deep_merge(data, {})
    for dotted, value in overrides.items():
        parts = dotted.split(".")
        if parts[0] not in _TOP_KEYS or parts[0] in ("case", "cases"):
            raise ScenarioError(f"{dotted}: unknown scenario field")
        node = out
        for part in parts[:-1]:
            child = node.get(part, {})
            if not isinstance(child, Mapping):
                raise ScenarioError(f"{dotted}: {part} is not a table")
            node[part] = dict(child)
            node = node[part]
        node[parts[-1]] = value
    return out


def parse_scenario(
    data: Mapping[str, Any],
    case: str | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> Scenario:
    """Validate a parsed TOML document (a mapping) into a :class:`Scenario`.

    Parameters
    ----------
    data : the TOML document.
    case : the ``[cases.NAME]`` variant to merge; default: ``case`` key, else the first case.
    overrides : dotted keys -> values applied last, e.g. ``{"run.duration_s": 5.0}``.

    Raises
    ------
    ScenarioError
        One line naming the first bad field.
    """
    merged, chosen = _select_case(data, case)
    if overrides:
        merged = _apply_overrides(merged, overrides)
    top = _Table(merged, "")
    top.finish(_TOP_KEYS)  # a misspelt section must be reported as such, not as missing defaults
    name = _string(top.get("name", "scenario"), "name")
    description = _string(top.get("description", ""), "description")
    surface, n = _read_surface(top.get("surface", {"kind": "torus"}))
    robots = _read_robots(top.get("robots", {}), n)
    ids = robots.ids
    law = _read_law(top.get("law", {}), n, robots.count)
    _check_assumption_2(robots, law.safe_radius)
    target = _read_target(top.get("target", {}), ids)
    estimator = _read_estimator(top.get("estimator", {}), ids)
    _check_estimator_graph(estimator, target, ids)
    run = _read_run(top.get("run", {}))
    swarm = _read_swarm(top.get("swarm", {}))
    link = _read_link(top.get("link", {}), ids)
    mavlink = _read_mavlink(top.get("mavlink", {}), ids)
    return Scenario(
        name, description, chosen, surface, law, target, estimator, robots, run, swarm, link, mavlink, n
    )


_TOML_LINE = re.compile(r"\(at line (\d+), column (\d+)\)")


def loads_scenario(
    text: str,
    case: str | None = None,
    overrides: Mapping[str, Any] | None = None,
    source: str = "<string>",
) -> Scenario:
    """Parse TOML text into a :class:`Scenario`; syntax errors read ``source:line: ...``."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        message = str(exc)
        where = _TOML_LINE.search(message)
        if where:
            message = _TOML_LINE.sub("", message).strip()
            raise ScenarioError(
                f"{source}:{where.group(1)}: invalid TOML: {message} (column {where.group(2)})"
            ) from exc
        if "end of document" in message:
            last = text.rstrip("\n").count("\n") + 1
            raise ScenarioError(f"{source}:{last}: invalid TOML: {message}") from exc
        raise ScenarioError(f"{source}: invalid TOML: {message}") from exc
    return parse_scenario(data, case=case, overrides=overrides)


def load_scenario(
    path: str | Path,
    case: str | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> Scenario:
    """Read and validate a scenario file (see :func:`parse_scenario`)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError as exc:
        raise ScenarioError(f"{path}: no such scenario file") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: cannot read scenario: {exc}") from exc
    return loads_scenario(text, case=case, overrides=overrides, source=str(path))


# ---------------------------------------------------------------------------------------
# Writing TOML (resolved scenarios), by hand: the value set is small and known


def _toml_key(key: str) -> str:
    return key if re.fullmatch(r"[A-Za-z0-9_-]+", key) else json.dumps(key)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        text = repr(value)
        return text if any(ch in text for ch in ".en") else text + ".0"
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{ " + ", ".join(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in value.items()) + " }"
    raise TypeError(f"cannot write {type(value).__name__} as TOML")


def _is_table_array(value: Any) -> bool:
    return isinstance(value, list | tuple) and bool(value) and all(isinstance(v, Mapping) for v in value)


def _toml_table(lines: list[str], path: str, table: Mapping[str, Any]) -> None:
    scalars = [(k, v) for k, v in table.items() if not isinstance(v, Mapping) and not _is_table_array(v)]
    tables = [(k, v) for k, v in table.items() if isinstance(v, Mapping)]
    arrays = [(k, v) for k, v in table.items() if _is_table_array(v)]
    if path and (scalars or not (tables or arrays)):
        lines.extend(["", f"[{path}]"])
    lines.extend(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in scalars)
    for key, sub in tables:
        _toml_table(lines, f"{path}.{_toml_key(key)}" if path else _toml_key(key), sub)
    for key, items in arrays:
        full = f"{path}.{_toml_key(key)}" if path else _toml_key(key)
        for item in items:
            lines.extend(["", f"[[{full}]]"])
            nested = [(k, v) for k, v in item.items()]
            lines.extend(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in nested)


def dumps_toml(document: Mapping[str, Any]) -> str:
    """Write a mapping of TOML values as TOML text (tables, arrays of tables, inline for deeper)."""
    lines: list[str] = []
    _toml_table(lines, "", document)
    return "\n".join(lines).lstrip("\n") + "\n"


def scenario_to_dict(scenario: Scenario) -> dict[str, Any]:
    """The resolved scenario as a plain TOML-ready mapping (every default filled in)."""
    law = scenario.law
    robots = scenario.robots
    out: dict[str, Any] = {"name": scenario.name, "description": scenario.description}
    if scenario.case is not None:
        out["case"] = scenario.case
    out["surface"] = {"kind": scenario.surface.kind, **_thaw(scenario.surface.params)}
    out["law"] = {
        "k": list(law.k[0]) if len(law.k) == 1 else [list(row) for row in law.k],
        "c": law.c[0] if len(law.c) == 1 else list(law.c),
        "sensing_radius": law.sensing_radius,
        "safe_radius": law.safe_radius,
        "m": list(law.m),
    }
    heard = scenario.target.heard_by
    out["target"] = {
        "omega0": list(scenario.target.omega0),
        "rate_hz": scenario.target.rate_hz,
        "heard_by": heard if isinstance(heard, str) else list(heard),
    }
    graph = scenario.estimator.graph
    out["estimator"] = {
        "graph": graph if isinstance(graph, str) else [list(e) for e in graph],
        "gain": scenario.estimator.gain,
    }
    out["robots"] = {
        "count": robots.count,
        "seed": robots.seed,
        "position_spread_m": robots.position_spread_m,
        "omega_spread_rad": robots.omega_spread_rad,
    }
    if robots.initial:
        out["robots"]["initial"] = [
            {"id": r.id, "x": list(r.x), "omega": list(r.omega)} for r in robots.initial
        ]
    run = scenario.run
    out["run"] = {
        "duration_s": run.duration_s,
        "sample_dt_s": run.sample_dt_s,
        "metrics_window_s": run.metrics_window_s,
        "method": run.method,
        "fixed_step_s": run.fixed_step_s,
        "rtol": run.rtol,
        "atol": run.atol,
    }
    sw = scenario.swarm
    out["swarm"] = {
        "id": sw.id,
        "control_rate_hz": sw.control_rate_hz,
        "publish_rate_hz": sw.publish_rate_hz,
        "neighbour_timeout_s": sw.neighbour_timeout_s,
        "vehicles": sw.vehicles,
        "substep_s": sw.substep_s,
        "diagnostics_rate_hz": sw.diagnostics_rate_hz,
    }
    out["link"] = _thaw(scenario.link)
    mv = scenario.mavlink
    out["mavlink"] = {
        "profile": mv.profile,
        "base_port": mv.base_port,
        "physics_rate_hz": mv.physics_rate_hz,
        "telemetry_rate_hz": mv.telemetry_rate_hz,
        "setpoint_rate_hz": mv.setpoint_rate_hz,
        "velocity_lag_s": mv.velocity_lag_s,
        "max_speed_m_s": mv.max_speed_m_s,
        "max_accel_m_s2": mv.max_accel_m_s2,
        "origin_enu_m": list(mv.origin_enu_m),
        "home": list(mv.home),
        "signing": mv.signing,
    }
    if mv.command_lag_s is not None:
        out["mavlink"]["command_lag_s"] = mv.command_lag_s
    if mv.vehicle:
        out["mavlink"]["vehicle"] = [{"id": v.id, "profile": v.profile} for v in mv.vehicle]
    return out


def scenario_to_toml(scenario: Scenario) -> str:
    """The resolved scenario as TOML text; :func:`loads_scenario` reads it back to an equal Scenario."""
    header = f"# Resolved scenario {scenario.name!r}" + (f", case {scenario.case!r}" if scenario.case else "")
    return (
        header
        + " (every default filled in; written by swarm.scenario)\n"
        + dumps_toml(scenario_to_dict(scenario))
    )


# ---------------------------------------------------------------------------------------
# Building the mathematics from a scenario


def build_surface(scenario: Scenario) -> Surface:
    """The scenario's surface f: R^2 -> R^n (``cgvf.surfaces.make_surface``)."""
    try:
        return _make_surface(scenario.surface.kind, scenario.surface.params)
    except (ValueError, TypeError) as exc:
        raise _surface_error(exc) from exc


def build_law_params(scenario: Scenario) -> LawParams:
    """``cgvf.law.LawParams`` from ``[law]``: k shape (n,) or (N, n), c a float or (N,)."""
    law = scenario.law
    k = np.array(law.k[0] if len(law.k) == 1 else law.k, dtype=float)
    c: FloatArray | float = law.c[0] if len(law.c) == 1 else np.array(law.c, dtype=float)
    return LawParams(k=k, c=c, sensing_radius=law.sensing_radius, safe_radius=law.safe_radius, m=law.m)


def build_link_config(scenario: Scenario) -> Any:
    """``swarm.link.LinkConfig`` from the validated ``[link]`` table (needs swarm.link)."""
    from swarm.link import parse_link_config

    return parse_link_config(_thaw(scenario.link), where="link")


def initial_state(scenario: Scenario) -> tuple[FloatArray, FloatArray, str]:
    """Initial positions x0 (N, n) [m], virtual coordinates omega0 (N, 2) [rad] and a report line.

    Explicit ``[[robots.initial]]`` are used as given (Assumption 2 was checked on load);
    otherwise ``cgvf.simulate.generate_initial_state`` draws them from ``robots.seed`` so
    that Assumption 2 holds, and says so in the report.
    """
    robots = scenario.robots
    if robots.initial:
        x0 = np.array([r.x for r in robots.initial], dtype=float)
        omega0 = np.array([r.omega for r in robots.initial], dtype=float)
        w = omega0
        if len(w) > 1:
            dist = np.linalg.norm(w[:, None] - w[None, :], axis=2) + np.diag(np.full(len(w), np.inf))
            gap = f"min pairwise Omega distance {float(dist.min()):.3g} > r = {scenario.law.safe_radius:g}"
        else:
            gap = "a single robot"
        return x0, omega0, f"explicit initial states ({robots.count} robots); Assumption 2 holds: {gap}"
    from cgvf.simulate import generate_initial_state

    try:
        x0, omega0, report = generate_initial_state(
            robots.count,
            scenario.n,
            robots.seed,
            build_surface(scenario),
            robots.position_spread_m,
            robots.omega_spread_rad,
            scenario.law.safe_radius,
            omega_center=np.array(scenario.target.omega0),
        )
    except ValueError as exc:
        raise ScenarioError(f"robots: cannot generate initial states: {str(exc).splitlines()[0]}") from exc
    return np.asarray(x0, dtype=float), np.asarray(omega0, dtype=float), str(report)
