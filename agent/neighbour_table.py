"""What an agent knows of its neighbours, as arrays (issue 13: 100 robots).

``Agent.neighbours`` (a dict of ``_Neighbour``) stays what the agent knows; this table mirrors it
in one row per robot of the scenario, columns as ``cgvf.networked.Neighbour``: (omega w1, w2 [rad],
the stamp on this agent's clock [s], speed bound, speed bound before [rad/s], clock error [s]).
The agent marks a robot whose entry it created, changed or removed (:meth:`mark`) and
:meth:`sync` copies those rows before the tick reads them, and every row's clock columns when the
clock corrections were refreshed. The tick's passes over every known robot (which may matter over
this tick, which went stale, which are within R for the diagnostics) are then a few array
operations whatever their number, where a Python loop cost about a microsecond per robot and
tick: 99 known robots of which a few are near.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any, Protocol

import numpy as np

from cgvf.types import BoolArray, FloatArray, IntArray


class _Corrections(Protocol):
    version: int

    def correction(self, peer: int) -> tuple[float, float]: ...


class NeighbourTable:
    """Rows of what is known of each robot of ``ids`` (this agent's own id excluded by the caller),
    in the order of the ids, then of any other robot as it becomes known."""

    def __init__(self, ids: Iterable[int]) -> None:
        self.ids: IntArray = np.array(sorted(set(ids)), dtype=np.intp)
        self.slot = {int(robot): i for i, robot in enumerate(self.ids)}
        n = len(self.ids)
        self.rows: FloatArray = np.zeros((n, 6))
        self.t_sent: FloatArray = np.zeros(n)  # as sent, before the clock correction
        self.offset: FloatArray = np.zeros(n)
        self.present: BoolArray = np.zeros(n, dtype=bool)
        self.in_law: BoolArray = np.zeros(n, dtype=bool)
        """``Agent.in_law`` as a mask, kept by the agent where it changes that set."""
        self._dirty: set[int] = set(self.slot)
        self._version: int | None = None
        self._index: IntArray | None = None

    def mark(self, robot_id: int) -> None:
        """The entry of ``robot_id`` was created, changed or removed."""
        self._dirty.add(robot_id)

    def sync(self, neighbours: Mapping[int, Any], clocks: _Corrections) -> None:
        """Copy the marked entries (and, after a refresh of the clock corrections, every row's
        stamp and clock error) from ``neighbours``."""
        if clocks.version != self._version:
            self._version = clocks.version
            for robot, i in self.slot.items():
                self.offset[i], self.rows[i, 5] = clocks.correction(robot)
            self.rows[:, 2] = self.t_sent - self.offset
        if not self._dirty:
            return
        for robot in self._dirty:
            i = self.slot.get(robot)
            v = neighbours.get(robot)
            if i is None:
                if v is None:
                    continue
                i = self._grow(robot, clocks)  # a robot the scenario does not name: still avoided
            rows = self.rows
            if v is None:
                self.present[i] = False
                continue
            self.present[i] = True
            self.t_sent[i] = v.t_sent
            rows[i, 0], rows[i, 1] = v.omega
            rows[i, 2] = v.t_sent - self.offset[i]
            rows[i, 3], rows[i, 4] = v.speed_bound, v.speed_bound_before
        self._dirty.clear()
        self._index = None

    def _grow(self, robot: int, clocks: _Corrections) -> int:
        i = len(self.ids)
        self.ids = np.append(self.ids, robot).astype(np.intp)
        self.slot[robot] = i
        self.rows = np.vstack([self.rows, np.zeros((1, 6))])
        self.t_sent, self.offset = np.append(self.t_sent, 0.0), np.append(self.offset, 0.0)
        self.present, self.in_law = np.append(self.present, False), np.append(self.in_law, False)
        self.offset[i], self.rows[i, 5] = clocks.correction(robot)
        return i

    def index(self) -> IntArray:
        """The rows of the robots known now (after :meth:`sync`)."""
        if self._index is None:
            self._index = np.flatnonzero(self.present)
        return self._index

    def mismatches(self, neighbours: Mapping[int, Any], in_law: set[int], clocks: _Corrections) -> list[str]:
        """How the table differs from ``neighbours`` and ``in_law`` (tests check it after every tick)."""
        out = []
        for robot, i in self.slot.items():
            if self.in_law[i] != (robot in in_law):
                out.append(f"robot {robot}: in_law {bool(self.in_law[i])} in the table, {robot in in_law} known")
            v = neighbours.get(robot)
            if v is None:
                if self.present[i]:
                    out.append(f"robot {robot}: in the table, not known")
                continue
            offset, error = clocks.correction(robot)
            expected = (v.omega[0], v.omega[1], v.t_sent - offset, v.speed_bound, v.speed_bound_before, error)
            if not self.present[i] or tuple(self.rows[i].tolist()) != expected:
                out.append(f"robot {robot}: table {self.rows[i].tolist()} present {self.present[i]}, known {expected}")
        return out
