"""Exit status and run health, shared by ``cgvf up`` and ``cgvf sim``.

Exit status of a completed run: 0 when every objective of Definition 1 is met (objective 3
includes "no pair ever <= r", so a breached barrier is a failed objective), 1 otherwise;
``exit_zero`` makes it 0 whenever the run completed, for scripts that only want the run
directory. 2 stays the usage-error code, 130 an interrupt (set by the callers).

Run health: things that are not objectives but explain a failed one -- missed control
deadlines, robots that started late, robots that stalled (no Diagnostics for a while), and in
``mavlink`` mode vehicles that never flew. :func:`run_health` measures them from the recorder's
columns into metrics.json's ``run_health``; :func:`health_line` is the one prominent line the
end of a run prints when any passes its limit.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from cgvf.metrics import objectives_met

EXIT_OK, EXIT_FAILED = 0, 1

HEALTH_LIMITS: dict[str, float] = {
    "missed_deadline_fraction": 0.01,
    "late_start_s": 1.0,
    "stall_s": 1.0,
    "never_flew_m": 0.1,
}
"""Limits of :func:`run_health`: missed deadlines as a fraction of the control ticks a run
should have; a robot's first Diagnostics later than ``late_start_s`` after the epoch; a gap
between two of its Diagnostics longer than ``stall_s``; a vehicle whose position never moved
``never_flew_m`` from where it was first reported."""


def run_exit_code(metrics: Mapping[str, Any], exit_zero: bool = False) -> int:
    """0 every objective met (or ``exit_zero``), 1 an objective failed or the barrier was breached."""
    if exit_zero or objectives_met(metrics):
        return EXIT_OK
    return EXIT_FAILED


def run_health(
    columns: Mapping[int, Mapping[str, Any]],
    expected_ids: list[int],
    missed_deadlines: int,
    control_rate_hz: float,
    duration_s: float,
    mavlink: bool,
    limits: Mapping[str, float] = HEALTH_LIMITS,
) -> dict[str, Any]:
    """metrics.json's ``run_health`` from each robot's Diagnostics columns (``Recording.columns``).

    Parameters
    ----------
    columns : robot id -> {"t" (S,), "x" (S, n), ...} as received (before any holding).
    expected_ids : the robots of the run; one never heard counts as a late start at ``inf``.
    missed_deadlines : the agents' total (their latest Diagnostics' counters summed).
    control_rate_hz, duration_s : the ticks a robot should have had: their product.
    mavlink : judge "never flew" (a kinematic ideal vehicle moves by construction).

    Returns
    -------
    dict with ``missed_deadlines``, ``missed_deadline_fraction``, ``late_starts`` {id: first
    Diagnostics time [s]}, ``stalls`` {id: longest gap [s]}, ``never_flew`` [ids], ``limits``
    and ``warnings`` (one text per limit passed; empty when healthy).
    """
    missed = int(missed_deadlines)
    late: dict[str, float] = {}
    stalls: dict[str, float] = {}
    never_flew: list[int] = []
    for i in expected_ids:
        cols = columns.get(i)
        if cols is None or len(cols["t"]) == 0:
            late[str(i)] = float("inf")
            continue
        t = np.asarray(cols["t"], dtype=float)
        if t[0] > limits["late_start_s"]:
            late[str(i)] = float(t[0])
        if len(t) > 1:
            gap = float(np.max(np.diff(t)))
            if gap > limits["stall_s"]:
                stalls[str(i)] = gap
        if mavlink and "x" in cols:
            x = np.asarray(cols["x"], dtype=float)
            if float(np.max(np.linalg.norm(x - x[0], axis=1))) < limits["never_flew_m"]:
                never_flew.append(i)
    ticks = max(control_rate_hz * duration_s * max(len(expected_ids), 1), 1.0)
    fraction = missed / ticks
    warnings = []
    if fraction > limits["missed_deadline_fraction"]:
        warnings.append(
            f"{missed} missed deadlines ({100 * fraction:.1f} % of ticks > "
            f"{100 * limits['missed_deadline_fraction']:g} %)"
        )
    if late:
        warnings.append(
            f"late starts: robots {_ids(late)} (first heard > {limits['late_start_s']:g} s after the epoch)"
        )
    if stalls:
        warnings.append(f"stalls: robots {_ids(stalls)} (silent > {limits['stall_s']:g} s)")
    if never_flew:
        warnings.append(f"vehicles that never flew: {', '.join(map(str, never_flew))}")
    return {
        "missed_deadlines": missed,
        "missed_deadline_fraction": fraction,
        "late_starts": late,
        "stalls": stalls,
        "never_flew": never_flew,
        "limits": dict(limits),
        "warnings": warnings,
    }


def _ids(values: Mapping[str, float]) -> str:
    return ", ".join(sorted(values, key=int))


def health_line(metrics: Mapping[str, Any]) -> str | None:
    """The one prominent line for the end of a run, or None when the run was healthy."""
    warnings = metrics.get("run_health", {}).get("warnings") or []
    if not warnings:
        return None
    return "!! RUN HEALTH: " + "; ".join(warnings) + " -- these explain a failed objective"
