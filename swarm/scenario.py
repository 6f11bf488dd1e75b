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

import logging
import math
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cgvf.law import LawParams, OneRobotLaw
from cgvf.lazy import numpy_on_first_use
from cgvf.networked import SafetyConfig
from cgvf.surfaces import SURFACE_KINDS, Surface
from cgvf.types import FloatArray
from swarm.fields import (
    ScenarioError,
    Table,
    boolean,
    freeze,
    id_range,
    is_number,
    number,
    render,
    string,
    thaw,
    vector,
)
from swarm.link import LinkConfig, parse_link_config
from swarm.mavlink_config import MavlinkConfig, parse_mavlink_config

if TYPE_CHECKING:
    import numpy as np
else:
    np = numpy_on_first_use(globals())

ESTIMATOR_GRAPHS = ("ring", "complete", "path")
VEHICLE_KINDS = ("ideal", "mavlink")
TICK_PHASES = ("aligned", "random")
SIM_METHODS = ("RK45", "RK23", "DOP853", "Radau", "BDF", "LSODA", "fixed")
_SWARM_ID = re.compile(r"^[A-Za-z0-9_-]+$")
MAX_ROBOTS = 10_000
"""Robots in one scenario: beyond this the all-pairs diagnostics of a run no longer fit memory."""
MAX_MAVLINK_ROBOTS = 254
"""MAVLink system ids are 1..255 (255 by convention the ground station's) and vehicle i is id i + 1."""
MAX_RATE_HZ = 1000.0
"""Control, publish, diagnostics, target and MAVLink stream rates: no process here keeps up beyond."""
MAX_PHYSICS_RATE_HZ = 10_000.0

log = logging.getLogger("cgvf.scenario")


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
    """The target's rates m_(n+1), m_(n+2) the law and the target use: ``[law] m`` times
    ``[target] time_scale``."""
    m_unscaled: tuple[float, float] | None = None
    """``[law] m`` as written when ``[target] time_scale`` != 1 (None: equal to ``m``)."""


@dataclass(frozen=True)
class TargetConfig:
    """``[target]``: the virtual target of eq. (dynamic_virtual_target)."""

    omega0: tuple[float, float]
    rate_hz: float
    heard_by: str | tuple[int, ...]
    time_scale: float = 1.0
    """Multiplies ``[law] m``: a slower target for vehicles that cannot fly the paper's pace. The
    objectives (on the surface, coordinated, following Omega*) hold for any m; speeds scale by
    it and the formation's accelerations by its square (``cgvf check``)."""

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
    between reports, which cuts the corners of fast curved motion, so pair distances read low
    between reports by an error that falls with the square of the rate."""
    neighbourhood_cell_rad: float = 0.0
    """Side L of the cells that key RobotStates (agent/neighbourhood.py, docs/NETWORKED.md section 5)
    [rad]; 0: every agent hears every state (all-to-all). Absent from a scenario file it is
    ``NEIGHBOURHOOD_CELL_FACTOR`` x the sensing radius for ``NEIGHBOURHOOD_MIN_ROBOTS`` robots or
    more, else 0."""
    neighbourhood_slow_rate_hz: float = 0.0
    """Rate of the copies every robot hears on the all-robots slow key [Hz]; its period must be
    below the neighbour timeout. Absent: ``NEIGHBOURHOOD_SLOW_PER_TIMEOUT`` / timeout, at most the
    publish rate."""
    clock_offset_bound_s: float = 0.005
    """What an agent assumes of a peer's clock offset until it has measured it (swarm.clock_sync)
    [s]: added to the age of every message of that peer. One machine: its processes share one
    clock (a few microseconds); across machines, what their time sync guarantees (chrony over a
    LAN: well under a millisecond; PTP with hardware stamps: microseconds)."""
    max_clock_offset_s: float = 0.05
    """A peer whose measured |offset| + error exceeds this is warned about and counted [s] (its
    ages still carry the whole bound: safe, but the rule grows cautious, docs/NETWORKED.md)."""
    tick_phase: str = "aligned"
    """When the agents' control ticks fall in the period: ``aligned``, every agent at k / rate on
    the swarm clock, and every state and diagnostics publication in the same ticks; ``random``, each
    agent at a phase of its own. Aligned, the states of one tick reach the router together and it
    forwards them to each client in a few batches instead of one TCP segment each: every client's
    Zenoh receive thread wakes a few times a tick instead of once per sample (bench/README.md,
    "Aligned ticks"). Absent from a scenario file: ``aligned`` for ideal vehicles, ``random`` for
    MAVLink ones (whose paper case measured worse aligned, same place)."""


NEIGHBOURHOOD_CELL_FACTOR = 2.0
"""Default cell side in sensing radii: the 3 x 3 block around a robot then reaches L = 2 R, so a
robot may close (L - R) = R at twice its promise during a re-subscription's delay and still be
heard at the full rate before it is within R (docs/NETWORKED.md section 5)."""
NEIGHBOURHOOD_MIN_ROBOTS = 40
"""Below this many robots an absent ``neighbourhood_cell_rad`` means all-to-all: at the paper's
density a 3 x 3 block of 2 R cells holds nearly the whole formation, so the cells would filter
nothing and the slow copies would only add deliveries (bench/README.md, "Hear only the
neighbourhood"); a smaller side, which keeps the liveness margin by hearing a wider block, cuts
only a few per cent of the paper case's deliveries (bench/README.md, "Cell side, Zenoh knobs and
memory at N = 22")."""
NEIGHBOURHOOD_SLOW_PER_TIMEOUT = 2.5
"""Default slow rate: this many slow copies per neighbour timeout (a period of T / 2.5)."""


@dataclass(frozen=True)
class Scenario:
    """A whole resolved scenario. ``n`` is the surface's ambient dimension.

    ``link`` and ``mavlink`` are read by the modules that own those sections
    (``swarm.link``, ``swarm.mavlink_config``).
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
    link: LinkConfig
    mavlink: MavlinkConfig
    n: int


# ---------------------------------------------------------------------------------------
# Reading tables with field names in every error

# ---------------------------------------------------------------------------------------
# Sections


def _make_surface(kind: str, params: Mapping[str, Any]) -> Surface:
    from cgvf.surfaces import make_surface

    return make_surface(kind, **{k: v for k, v in thaw(params).items() if k != "allow_hook"})


def _surface_error(exc: Exception) -> ScenarioError:
    """A surface library error as a one-line scenario error under ``surface.``."""
    message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    if message.startswith("surface"):
        return ScenarioError(message)
    return ScenarioError(f"surface: {message}")


def _read_surface(raw: Any) -> tuple[SurfaceConfig, int]:
    table = Table(raw, "surface")
    kind = string(table.get("kind"), "surface.kind", SURFACE_KINDS)
    params = {k: v for k, v in table.data.items() if k != "kind"}
    allowed = boolean(params.get("allow_hook", False), "surface.allow_hook")
    if kind == "hook":
        from cgvf.surfaces import SurfaceError, check_hook_path

        try:
            check_hook_path(params.get("hook"))
        except SurfaceError as exc:
            raise ScenarioError(str(exc)) from None
        if not allowed:
            raise ScenarioError(
                f"surface.hook: {params['hook']} is Python code; run it only if you trust it: "
                "set surface.allow_hook = true or pass --allow-hooks"
            )
        log.warning("surface.hook: running Python code %s (surface.allow_hook is true)", params["hook"])
    config = SurfaceConfig(kind, freeze(params))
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
    if is_number(value):
        row = (number(value, name, gt=0),) * width
        return (row,)
    if isinstance(value, list) and value and all(isinstance(v, list) for v in value):
        if len(value) != count:
            raise ScenarioError(f"{name}: per-robot gains need {count} rows (robots.count), got {len(value)}")
        rows = tuple(vector(v, f"{name}[{i}]", width) for i, v in enumerate(value))
    else:
        rows = (vector(value, name, width),)
    for i, row in enumerate(rows):
        for j, gain in enumerate(row):
            if gain <= 0:
                where = f"{name}[{i}][{j}]" if len(rows) > 1 else f"{name}[{j}]"
                raise ScenarioError(f"{where}: must be a number > 0, got {render(gain)}")
    return rows


def _read_law(raw: Any, n: int, count: int) -> LawConfig:
    table = Table(raw, "law")
    k = _read_gains(table.get("k", 0.6), "law.k", n, count)
    c_raw = table.get("c", 3.0)
    if isinstance(c_raw, list):
        c = vector(c_raw, "law.c", count)
        for i, value in enumerate(c):
            if value <= 0:
                raise ScenarioError(f"law.c[{i}]: must be a number > 0, got {render(value)}")
    else:
        c = (number(c_raw, "law.c", gt=0),)
    big_r = number(table.get("sensing_radius", 0.6), "law.sensing_radius", gt=0)
    small_r = number(table.get("safe_radius", 0.4), "law.safe_radius", gt=0)
    if not small_r < big_r:
        raise ScenarioError(
            f"law.safe_radius: must be < law.sensing_radius ({big_r:g}), got {render(small_r)}"
        )
    m = vector(table.get("m", [-1.0, 1.0]), "law.m", 2)
    for j, value in enumerate(m):
        if value == 0:
            raise ScenarioError(f"law.m[{j}]: must be non-zero (m_(n+{j + 1})), got 0.0")
    table.finish()
    return LawConfig(k, c, big_r, small_r, (m[0], m[1]))


def _read_ids(value: Any, name: str, ids: Sequence[int]) -> tuple[int, ...]:
    if not isinstance(value, list) or not value:
        raise ScenarioError(f'{name}: must be "all" or a non-empty list of robot ids, got {render(value)}')
    out = []
    for i, item in enumerate(value):
        robot = number(item, f"{name}[{i}]", integer=True)
        if robot not in ids:
            raise ScenarioError(f"{name}[{i}]: no robot with id {robot} (robots have ids {id_range(ids)})")
        if robot in out:
            raise ScenarioError(f"{name}[{i}]: robot id {robot} listed twice")
        out.append(robot)
    return tuple(out)


def _read_target(raw: Any, ids: Sequence[int]) -> TargetConfig:
    table = Table(raw, "target")
    omega0 = vector(table.get("omega0", [0.0, 0.0]), "target.omega0", 2)
    rate = number(table.get("rate_hz", 20.0), "target.rate_hz", gt=0, le=MAX_RATE_HZ)
    heard = table.get("heard_by", "all")
    heard_by: str | tuple[int, ...]
    if isinstance(heard, str):
        if heard != "all":
            raise ScenarioError(
                f'target.heard_by: must be "all" or a list of robot ids, got {render(heard)}'
            )
        heard_by = "all"
    else:
        heard_by = _read_ids(heard, "target.heard_by", ids)
    time_scale = number(table.get("time_scale", 1.0), "target.time_scale", gt=0, le=10.0)
    table.finish()
    return TargetConfig((omega0[0], omega0[1]), rate, heard_by, time_scale)


def _read_estimator(raw: Any, ids: Sequence[int]) -> EstimatorConfig:
    table = Table(raw, "estimator")
    graph_raw = table.get("graph", "ring")
    graph: str | tuple[tuple[int, int], ...]
    if isinstance(graph_raw, str):
        graph = string(graph_raw, "estimator.graph", ESTIMATOR_GRAPHS)
    elif isinstance(graph_raw, list) and graph_raw:
        edges = []
        for e, edge in enumerate(graph_raw):
            name = f"estimator.graph[{e}]"
            if not isinstance(edge, list) or len(edge) != 2:
                raise ScenarioError(f"{name}: must be an edge [i, j] of two robot ids, got {render(edge)}")
            i, j = (number(v, name, integer=True) for v in edge)
            for v in (i, j):
                if v not in ids:
                    raise ScenarioError(f"{name}: no robot with id {v} (robots have ids {id_range(ids)})")
            if i == j:
                raise ScenarioError(f"{name}: an edge must join two different robots, got [{i}, {j}]")
            edges.append((i, j))
        graph = tuple(edges)
    else:
        raise ScenarioError(
            f"estimator.graph: must be one of {' | '.join(ESTIMATOR_GRAPHS)} or a list of [i, j] edges, "
            f"got {render(graph_raw)}"
        )
    gain = number(table.get("gain", 5.0), "estimator.gain", gt=0)
    table.finish()
    return EstimatorConfig(graph, gain)


def _read_robots(raw: Any, n: int) -> RobotsConfig:
    table = Table(raw, "robots")
    seed = number(table.get("seed", 1), "robots.seed", ge=0, integer=True)
    spread_x = number(table.get("position_spread_m", 3.0), "robots.position_spread_m", ge=0)
    spread_w = number(table.get("omega_spread_rad", 2.0), "robots.omega_spread_rad", gt=0)
    initial_raw = table.get("initial", [])
    initial: list[RobotInitial] = []
    if not isinstance(initial_raw, list):
        raise ScenarioError(
            f"robots.initial: must be an array of tables [[robots.initial]], got {render(initial_raw)}"
        )
    for i, item in enumerate(initial_raw):
        entry = Table(item, f"robots.initial[{i}]")
        robot_id = number(entry.get("id"), f"robots.initial[{i}].id", ge=0, integer=True)
        if any(r.id == robot_id for r in initial):
            raise ScenarioError(f"robots.initial[{i}].id: robot id {robot_id} used twice")
        x = vector(entry.get("x"), f"robots.initial[{i}].x", n)
        omega = vector(entry.get("omega"), f"robots.initial[{i}].omega", 2)
        entry.finish()
        initial.append(RobotInitial(robot_id, x, (omega[0], omega[1])))
    if initial:
        count_raw = table.get("count", len(initial))
        count = number(count_raw, "robots.count", ge=1, integer=True)
        if count != len(initial):
            raise ScenarioError(
                f"robots.count: must equal the number of [[robots.initial]] entries ({len(initial)}), "
                f"got {count}"
            )
    else:
        count = number(table.get("count", 22), "robots.count", ge=1, integer=True)
    table.finish()
    return RobotsConfig(count, seed, spread_x, spread_w, tuple(initial))


def _check_robot_count(raw: Any, vehicles: str) -> None:
    """The limits on the number of robots, first, so that nothing is built for a swarm too large."""
    if not isinstance(raw, Mapping):
        return  # _read_robots reports it
    initial = raw.get("initial", [])
    count = raw.get("count", len(initial) if isinstance(initial, list) and initial else 22)
    if vehicles == "mavlink":
        number(count, "robots.count", ge=1, le=MAX_MAVLINK_ROBOTS, integer=True)
        if isinstance(initial, list):
            for i, item in enumerate(initial):
                robot = item.get("id") if isinstance(item, Mapping) else None
                if isinstance(robot, int) and robot >= MAX_MAVLINK_ROBOTS:
                    raise ScenarioError(
                        f"robots.initial[{i}].id: at most {MAX_MAVLINK_ROBOTS - 1} in MAVLink mode "
                        f"(system id = robot id + 1 <= {MAX_MAVLINK_ROBOTS}), got {robot}"
                    )
    else:
        number(count, "robots.count", ge=1, le=MAX_ROBOTS, integer=True)


def _check_assumption_2(robots: RobotsConfig, safe_radius: float) -> None:
    """Explicit initial Omega must satisfy Assumption 2: all pairwise distances > r."""
    if len(robots.initial) < 2:
        return
    # in floats, not numpy: every agent loads its scenario, and the paper's case runs no numpy
    # (cgvf.lazy). A sweep in w1 order; of equally close pairs the first in (i, j) order is named.
    w = [r.omega for r in robots.initial]
    order = sorted(range(len(w)), key=lambda k: w[k][0])
    best, lo, hi = math.inf, 0, 0
    for a, i in enumerate(order):
        for j in order[a + 1 :]:
            d1, d2 = w[j][0] - w[i][0], w[j][1] - w[i][1]
            if d1 > best:
                break
            dist = math.sqrt(d1 * d1 + d2 * d2)
            if (dist, min(i, j), max(i, j)) < (best, lo, hi):
                best, lo, hi = dist, min(i, j), max(i, j)
    if best <= safe_radius:
        raise ScenarioError(
            f"robots.initial[{hi}].omega: Assumption 2 needs every pairwise Omega distance > law.safe_radius "
            f"({safe_radius:g}), got {best:.6g} to robots.initial[{lo}]"
        )


def _read_run(raw: Any) -> RunConfig:
    table = Table(raw, "run")
    duration = number(table.get("duration_s", 60.0), "run.duration_s", gt=0)
    sample = number(table.get("sample_dt_s", 0.05), "run.sample_dt_s", gt=0, le=duration)
    # a window longer than the run (e.g. a short --duration) simply means the whole run
    window = number(table.get("metrics_window_s", 5.0), "run.metrics_window_s", gt=0)
    # BDF: the barrier makes the loop stiff; an implicit method is 6x faster than RK45 on the
    # paper's case and leaves no solver chatter in the rates (bench/README.md)
    method = string(table.get("method", "BDF"), "run.method", SIM_METHODS)
    fixed = number(table.get("fixed_step_s", 1e-3), "run.fixed_step_s", gt=0, le=sample)
    rtol = number(table.get("rtol", 1e-8), "run.rtol", gt=0, lt=1)
    atol = number(table.get("atol", 1e-10), "run.atol", gt=0)
    table.finish()
    return RunConfig(duration, sample, window, method, fixed, rtol, atol)


def _read_swarm(raw: Any) -> SwarmConfig:
    table = Table(raw, "swarm")
    swarm_id = string(table.get("id", "demo"), "swarm.id")
    if not _SWARM_ID.match(swarm_id):
        raise ScenarioError(
            "swarm.id: must be letters, digits, '_' or '-' (it is part of Zenoh keys), "
            f"got {render(swarm_id)}"
        )
    control = number(table.get("control_rate_hz", 50.0), "swarm.control_rate_hz", gt=0, le=MAX_RATE_HZ)
    # 25 Hz: every agent hears every other (N^2 deliveries), which costs more CPU than the law;
    # the speed promises keep stale neighbours safe (docs/NETWORKED.md)
    publish = number(table.get("publish_rate_hz", 25.0), "swarm.publish_rate_hz", gt=0, le=MAX_RATE_HZ)
    timeout = number(table.get("neighbour_timeout_s", 0.5), "swarm.neighbour_timeout_s", gt=0)
    vehicles = string(table.get("vehicles", "ideal"), "swarm.vehicles", VEHICLE_KINDS)
    substep = number(table.get("substep_s", 0.02), "swarm.substep_s", gt=0)
    gap_rate = SafetyConfig().gap_rate
    if not 2.0 * substep * gap_rate < 1.0:
        # the safety rule's discrete guarantee (docs/NETWORKED.md, section 3)
        raise ScenarioError(
            f"swarm.substep_s: must be < {0.5 / gap_rate:g} s (2 h gap_rate < 1), got {render(substep)}"
        )
    diagnostics = number(
        table.get("diagnostics_rate_hz", 10.0), "swarm.diagnostics_rate_hz", gt=0, le=MAX_RATE_HZ
    )
    cell = table.get("neighbourhood_cell_rad", None)
    cell = None if cell is None else number(cell, "swarm.neighbourhood_cell_rad", ge=0)
    slow_default = min(NEIGHBOURHOOD_SLOW_PER_TIMEOUT / timeout, publish)
    slow = number(table.get("neighbourhood_slow_rate_hz", slow_default), "swarm.neighbourhood_slow_rate_hz",
                  gt=0, le=MAX_RATE_HZ)
    if slow > publish:
        raise ScenarioError(
            f"swarm.neighbourhood_slow_rate_hz: must be <= swarm.publish_rate_hz ({publish:g}),"
            f" got {render(slow)}"
        )
    if 1.0 / slow >= timeout:
        # every robot must be heard well within the promise window (docs/NETWORKED.md section 5)
        raise ScenarioError(
            "swarm.neighbourhood_slow_rate_hz: its period must be < swarm.neighbour_timeout_s"
            f" ({timeout:g} s),"
            f" got {render(slow)} Hz"
        )
    offset_bound = number(
        table.get("clock_offset_bound_s", 0.005), "swarm.clock_offset_bound_s", ge=0, le=10.0
    )
    max_offset = number(table.get("max_clock_offset_s", 0.05), "swarm.max_clock_offset_s", gt=0, le=10.0)
    # aligned by default for ideal vehicles; with MAVLink vehicles the aligned bursts of commands
    # and poses through the one bridge measured worse than phases of their own (bench/README.md,
    # "Aligned ticks")
    phase_default = "aligned" if vehicles == "ideal" else "random"
    tick_phase = string(table.get("tick_phase", phase_default), "swarm.tick_phase", TICK_PHASES)
    table.finish()
    return SwarmConfig(swarm_id, control, publish, timeout, vehicles, substep, diagnostics,
                       -1.0 if cell is None else cell, slow, offset_bound, max_offset, tick_phase)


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
        raise ScenarioError(f"case: must be a string naming a case, got {render(default)}")
    if cases is None:
        # A resolved scenario records its case; asking for that same case again is fine.
        if case is not None and case != default:
            raise ScenarioError(f"case: the scenario defines no [cases], got {render(case)}")
        return body, default
    if not isinstance(cases, Mapping) or not cases:
        raise ScenarioError(f"cases: must be a table of named partial scenarios, got {render(cases)}")
    chosen = case if case is not None else default if default is not None else next(iter(cases))
    if chosen not in cases:
        raise ScenarioError(f"case: no case named {render(chosen)} (available: {', '.join(cases)})")
    patch = cases[chosen]
    if not isinstance(patch, Mapping):
        raise ScenarioError(f"cases.{chosen}: must be a table, got {render(patch)}")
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
    top = Table(merged, "")
    top.finish(_TOP_KEYS)  # a misspelt section must be reported as such, not as missing defaults
    name = string(top.get("name", "scenario"), "name")
    description = string(top.get("description", ""), "description")
    swarm = _read_swarm(top.get("swarm", {}))
    _check_robot_count(top.get("robots", {}), swarm.vehicles)
    surface, n = _read_surface(top.get("surface", {"kind": "torus"}))
    robots = _read_robots(top.get("robots", {}), n)
    ids = robots.ids
    law = _read_law(top.get("law", {}), n, robots.count)
    _check_assumption_2(robots, law.safe_radius)
    if swarm.neighbourhood_cell_rad < 0:  # absent: from the sensing radius, for large swarms only
        cell = NEIGHBOURHOOD_CELL_FACTOR * law.sensing_radius if robots.count >= NEIGHBOURHOOD_MIN_ROBOTS else 0.0
        swarm = replace(swarm, neighbourhood_cell_rad=cell)
    target = _read_target(top.get("target", {}), ids)
    if target.time_scale != 1.0:
        scale = target.time_scale
        law = replace(law, m=(law.m[0] * scale, law.m[1] * scale), m_unscaled=law.m)
    estimator = _read_estimator(top.get("estimator", {}), ids)
    _check_estimator_graph(estimator, target, ids)
    run = _read_run(top.get("run", {}))
    link = parse_link_config(top.get("link", {}), where="link", robot_ids=ids)
    mavlink = parse_mavlink_config(top.get("mavlink", {}), ids)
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


def _table(section: Any) -> dict[str, Any]:
    """A section dataclass whose fields are its TOML keys, as a TOML-ready mapping (no empty arrays)."""
    return {k: v for k, v in asdict(section).items() if v != [] and v != ()}


def scenario_to_dict(scenario: Scenario) -> dict[str, Any]:
    """The resolved scenario as a plain TOML-ready mapping (every default filled in)."""
    law = scenario.law
    robots = scenario.robots
    out: dict[str, Any] = {"name": scenario.name, "description": scenario.description}
    if scenario.case is not None:
        out["case"] = scenario.case
    out["surface"] = {"kind": scenario.surface.kind, **thaw(scenario.surface.params)}
    out["law"] = {
        "k": list(law.k[0]) if len(law.k) == 1 else [list(row) for row in law.k],
        "c": law.c[0] if len(law.c) == 1 else list(law.c),
        "sensing_radius": law.sensing_radius,
        "safe_radius": law.safe_radius,
        "m": list(law.m if law.m_unscaled is None else law.m_unscaled),
    }
    heard = scenario.target.heard_by
    out["target"] = {
        "omega0": list(scenario.target.omega0),
        "rate_hz": scenario.target.rate_hz,
        "heard_by": heard if isinstance(heard, str) else list(heard),
        "time_scale": scenario.target.time_scale,
    }
    graph = scenario.estimator.graph
    out["estimator"] = {
        "graph": graph if isinstance(graph, str) else [list(e) for e in graph],
        "gain": scenario.estimator.gain,
    }
    out["robots"] = _table(robots)
    out["run"] = _table(scenario.run)
    out["swarm"] = _table(scenario.swarm)
    out["link"] = scenario.link.as_dict()
    out["mavlink"] = scenario.mavlink.as_dict()
    return out


def scenario_to_toml(scenario: Scenario) -> str:
    """The resolved scenario as TOML text; :func:`loads_scenario` reads it back to an equal Scenario."""
    import tomli_w  # here, not at the top: the launcher writes scenarios, the agents only read them

    header = f"# Resolved scenario {scenario.name!r}" + (f", case {scenario.case!r}" if scenario.case else "")
    return (
        header
        + " (every default filled in; written by swarm.scenario)\n"
        + tomli_w.dumps(scenario_to_dict(scenario))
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


def one_robot_law(scenario: Scenario, index: int) -> OneRobotLaw:
    """Robot ``index``'s row of ``build_law_params`` in floats (``cgvf.law.OneRobotLaw``): its row of
    per-robot gains, or the shared ones; no numpy (an agent builds its law from it)."""
    law, n = scenario.law, scenario.n
    k = law.k[0] if len(law.k) == 1 else law.k[index]
    if len(k) == 1:
        k = k * n  # one gain for every coordinate, as the array path broadcasts it
    if len(k) != n:
        raise ValueError(f"law.k: a row of {len(k)} gains for a surface in R^{n}")
    c = law.c[0] if len(law.c) == 1 else law.c[index]
    return OneRobotLaw.checked(k, c, law.sensing_radius, law.safe_radius, law.m)


def initial_rows(scenario: Scenario) -> tuple[list[tuple[float, ...]], list[tuple[float, float]]]:
    """``initial_state``'s x0 and omega0 as one tuple of floats per robot: read as given where
    the states are explicit (the launcher writes them out, ``with_explicit_initial``, so an
    agent imports no numpy), drawn by ``initial_state`` otherwise."""
    initial = scenario.robots.initial
    if initial:
        x0 = [tuple(float(v) for v in r.x) for r in initial]
        return x0, [(float(r.omega[0]), float(r.omega[1])) for r in initial]
    x0, omega0, _ = initial_state(scenario)
    return [tuple(row) for row in x0.tolist()], [(w1, w2) for w1, w2 in omega0.tolist()]


def build_link_config(scenario: Scenario) -> LinkConfig:
    """The scenario's link model settings, ``[link]`` (read by ``swarm.link``, its owner)."""
    return scenario.link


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


def with_explicit_initial(scenario: Scenario) -> Scenario:
    """The scenario with its generated initial states written out as ``[[robots.initial]]``.

    The launcher hands its children this one: every process then reads the same states from the
    resolved file instead of drawing them again from ``robots.seed``, so an agent never imports
    ``numpy.random`` (several MiB of each agent's memory) for one draw. Floats round-trip exactly
    through TOML, so the states are the generated ones bit for bit. Explicit states are kept.
    """
    if scenario.robots.initial:
        return scenario
    x0, omega0, _ = initial_state(scenario)
    initial = tuple(
        RobotInitial(robot_id, tuple(float(v) for v in x0[j]), (float(omega0[j][0]), float(omega0[j][1])))
        for j, robot_id in enumerate(scenario.robots.ids)
    )
    return replace(scenario, robots=replace(scenario.robots, initial=initial))
