"""Hear only the neighbourhood: RobotStates keyed by a cell of Omega in the drifting frame.

Every agent publishes each state on the key of its cell (``keys.omega_cell``) and a copy of one
state per slow period on the all-robots slow key (``keys.omega_slow``). It hears the slow key of
every robot and the cell keys of the ``(2 span + 1)^2`` cells around its own, so the router
filters and a robot's fan-in is its neighbourhood plus N / (slow period x publish rate).

The cell of a robot is that of ``Omega~ = Omega - t dOmega*/dt`` (the frame moving with the
target's drift, in which a converged formation stands still, so re-subscriptions are rare), of
side ``L`` (``[swarm] neighbourhood_cell_rad``). Why this is safe for any L and when it is also
live: docs/NETWORKED.md section 5.

:class:`CellScheme` is pure (keys, cells, duplicates; the ``Agent`` uses it);
:class:`CellSubscriptions` owns the Zenoh subscribers and publishers of one process.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

from swarm import messages as wire

Cell = tuple[int, int]

LIVENESS_MARGIN_RADII = 1.0
"""The block covers ``R + margin`` around any point of the own cell, the margin this many sensing
radii: a robot beyond the covered disc must close the margin before it is within R, and it is
heard at the full rate if it cannot do so within a re-subscription's delay (docs/NETWORKED.md
section 5: ``s L >= R + 2 v D``). One R is the margin of the 3 x 3 block of 2 R cells; a smaller
side keeps it by hearing a wider block (5 x 5 for L = R)."""

DUPLICATES_REMEMBERED = 4096
"""Payloads remembered to recognise the slow copy of a full-rate state (or the reverse)."""


def drifting_omega(
    omega_rad: Iterable[float], t_s: float, drift_rad_s: Iterable[float]
) -> tuple[float, float]:
    """``Omega - t dOmega*/dt``: Omega in the frame moving with the drift [rad]."""
    w1, w2 = omega_rad
    d1, d2 = drift_rad_s
    return (w1 - t_s * d1, w2 - t_s * d2)


def cell_of(omega_drift_rad: Iterable[float], side_rad: float) -> Cell:
    """The cell ``floor(Omega~ / L)`` of a point of the drifting frame."""
    w1, w2 = omega_drift_rad
    return (math.floor(w1 / side_rad), math.floor(w2 / side_rad))


def block_span(side_rad: float, reach_rad: float) -> int:
    """Cells on each side of the own one to hear, so that the block covers the disc of radius
    ``reach_rad`` around any point of the own cell: ``ceil(reach / L)``, at least 1."""
    if not (side_rad > 0 and math.isfinite(side_rad)):
        raise ValueError(f"neighbourhood_cell_rad: must be > 0, got {side_rad!r}")
    return max(1, math.ceil(reach_rad / side_rad - 1e-9))


def block(cell: Cell, span: int) -> list[Cell]:
    """The ``(2 span + 1)^2`` cells around ``cell`` (itself included)."""
    cx, cy = cell
    return [(cx + a, cy + b) for a in range(-span, span + 1) for b in range(-span, span + 1)]


def covered_radius(omega_drift_rad: Iterable[float], cell: Cell, side_rad: float, span: int) -> float:
    """Radius of the largest disc around a point that the block of ``cell`` covers [rad]:
    at least ``span * L`` when the point is in ``cell``."""
    w1, w2 = omega_drift_rad
    lo1, lo2 = (cell[0] - span) * side_rad, (cell[1] - span) * side_rad
    hi1, hi2 = (cell[0] + span + 1) * side_rad, (cell[1] + span + 1) * side_rad
    return min(w1 - lo1, hi1 - w1, w2 - lo2, hi2 - w2)


class CellScheme:
    """The pure half of the scheme for one robot: which keys a state goes on, which cells to
    hear, and which received payloads are the other key's copy of one already heard.

    Parameters
    ----------
    swarm : the swarm id (key prefix).
    robot_id : this robot.
    side_rad : the cell side L [rad] (> 0).
    reach_rad : the sensing radius R [rad]: the block covers at least ``reach_rad + margin_rad``
        around the robot, which sets the span ``ceil((R + margin) / L)``: 1 (3 x 3) for L = 2 R.
    slow_rate_hz : rate of the slow copies [Hz].
    margin_rad : the liveness margin [rad]; None: ``LIVENESS_MARGIN_RADII`` x ``reach_rad``.
    """

    def __init__(
        self, swarm: str, robot_id: int, side_rad: float, reach_rad: float, slow_rate_hz: float,
        margin_rad: float | None = None,
    ) -> None:
        if not (slow_rate_hz > 0 and math.isfinite(slow_rate_hz)):
            raise ValueError(f"neighbourhood_slow_rate_hz: must be > 0, got {slow_rate_hz!r}")
        self.swarm = swarm
        self.robot_id = robot_id
        self.side_rad = float(side_rad)
        margin = LIVENESS_MARGIN_RADII * reach_rad if margin_rad is None else margin_rad
        if not (margin >= 0 and math.isfinite(margin)):
            raise ValueError(f"neighbourhood margin_rad: must be >= 0, got {margin_rad!r}")
        self.span = block_span(self.side_rad, reach_rad + margin)
        self.slow_period_s = 1.0 / slow_rate_hz
        self.last_slow = -math.inf
        self.slow_key = wire.keys.omega_slow(swarm, robot_id)
        self._seen: dict[bytes, bool] = {}  # payload -> heard on the slow key

    def cell(self, omega_rad: Iterable[float], t_s: float, drift_rad_s: Iterable[float]) -> Cell:
        """The cell of Omega (valid at swarm time ``t_s``) in the drifting frame."""
        return cell_of(drifting_omega(omega_rad, t_s, drift_rad_s), self.side_rad)

    def publish_keys(
        self, omega_rad: Iterable[float], t_s: float, drift_rad_s: Iterable[float], t_tick: float | None
    ) -> list[str]:
        """Keys of the state valid at ``t_s`` (at the tick scheduled for ``t_tick``): its cell's,
        and the slow key when a slow period has passed since the last copy (``t_tick`` None:
        always, without moving the slow schedule)."""
        out = [wire.keys.omega_cell(self.swarm, self.cell(omega_rad, t_s, drift_rad_s), self.robot_id)]
        if t_tick is None:
            out.append(self.slow_key)
        elif t_tick - self.last_slow >= self.slow_period_s - 1e-6:
            self.last_slow = t_tick
            out.append(self.slow_key)
        return out

    def keys_to_hear(self, cell: Cell) -> list[str]:
        """The full-rate keys of the block around ``cell`` (the slow key is heard always)."""
        return [wire.keys.omega_cell_all(self.swarm, c) for c in block(cell, self.span)]

    def duplicate(self, payload: bytes, slow: bool) -> bool:
        """True if ``payload`` was heard on the other key (the same state twice): drop it.

        A payload heard twice on the same key is not called a duplicate here: the sequence
        guard judges (and counts) it as it would without the scheme."""
        other = self._seen.pop(payload, None)
        if other is not None and other != slow:
            return True
        if other is not None:
            self._seen[payload] = other
            return False
        if len(self._seen) >= DUPLICATES_REMEMBERED:
            del self._seen[next(iter(self._seen))]  # the oldest: dicts keep insertion order
        self._seen[payload] = slow
        return False


def take_samples(rings: Iterable[Any]) -> list[tuple[bytes, str]]:
    """Every sample waiting in ``rings`` (Zenoh subscribers on RingChannels), ring by ring, as
    ``(payload, key)``: what the agent hands ``on_robot_states`` each tick."""
    samples = []
    for ring in rings:
        while (sample := ring.try_recv()) is not None:
            samples.append((sample.payload.to_bytes(), str(sample.key_expr)))
    return samples


class CellSubscriptions:
    """The Zenoh side for one process: a RingChannel on the slow key of all robots and one per
    cell of the block, re-declared as the robot changes cell; and the publisher of its cell.

    A cell that leaves the block keeps its subscriber for ``linger_s`` more (the new block's
    are declared first, and the router has that long to take them before the old ones go);
    a cell that comes back within it keeps its subscriber.
    """

    def __init__(self, session: Any, scheme: CellScheme, ring_size: int, linger_s: float) -> None:
        import zenoh

        self._zenoh = zenoh
        self.session = session
        self.scheme = scheme
        self.ring_size = ring_size
        self.linger_s = linger_s
        self.slow = self._declare(wire.keys.omega_slow_all(scheme.swarm))
        self.cells: dict[str, Any] = {}  # key -> subscriber
        self.leaving: dict[str, float] = {}  # key -> time it left the block
        self.cell: Cell | None = None
        self.redeclarations = 0
        self._publishers: dict[str, Any] = {}

    def _declare(self, key: str) -> Any:
        return self.session.declare_subscriber(
            key, self._zenoh.handlers.RingChannel(self.ring_size), allowed_origin=self._zenoh.Locality.REMOTE
        )

    def follow(self, cell: Cell, now: float) -> None:
        """Hear the block around ``cell``: declare the new cells, then undeclare the ones that
        left the block more than ``linger_s`` ago."""
        if cell != self.cell:
            wanted = self.scheme.keys_to_hear(cell)
            for key in wanted:
                self.leaving.pop(key, None)
                if key not in self.cells:
                    self.cells[key] = self._declare(key)
            wanted_set = set(wanted)
            for key in self.cells:
                if key not in wanted_set and key not in self.leaving:
                    self.leaving[key] = now
            if self.cell is not None:
                self.redeclarations += 1
            self.cell = cell
        for key, since in list(self.leaving.items()):
            if now - since >= self.linger_s:
                del self.leaving[key]
                self.cells.pop(key).undeclare()

    def take(self) -> list[tuple[bytes, str]]:
        """Every waiting sample as ``(payload, key)``, full-rate cells first."""
        return take_samples((*self.cells.values(), self.slow))

    def put(self, key: str, payload: bytes) -> None:
        """Publish a state: one publisher for the slow key and one for the current cell (the
        previous cell's is undeclared when the robot leaves it)."""
        publisher = self._publishers.get(key)
        if publisher is None:
            if key != self.scheme.slow_key:
                for old in [k for k in self._publishers if k != self.scheme.slow_key]:
                    self._publishers.pop(old).undeclare()
            publisher = self._publishers[key] = self.session.declare_publisher(
                key, congestion_control=self._zenoh.CongestionControl.DROP
            )
        publisher.put(payload)

    def close(self) -> None:
        for sub in (*self.cells.values(), self.slow):
            sub.undeclare()
        for publisher in self._publishers.values():
            publisher.undeclare()
        self.cells.clear()
        self._publishers.clear()
