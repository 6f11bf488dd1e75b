"""Robustness sweeps: ``cgvf sweep SCENARIO --delay 0,0.05 --loss 0,0.1 --seeds 5 --out DIR``.

Each cell of the grid (delay x loss x jitter x burst loss, the same on every directed link) is
run ``--seeds`` times, by the multi-process swarm (``cgvf up``, one cell after another unless
``--jobs`` says otherwise, so cells do not compete for the cores) or, with ``--engine sim``, by
the networked simulator ``lab.netsim.simulate_networked`` (cells in parallel on every core).
``--engine both`` runs both and compares them. Seed k varies the link model's random streams
and the publication phases; the initial conditions are the scenario's (its ``--case``).

Per run (``DIR/cells/ENGINE/CELL/seedK/``, a run directory with ``result.json``): the closest
approach after the start window and its margin to r, Definition 1's objectives over the final
window, and the time to converge (the first time after which an objective stays met). Per cell:
mean, standard deviation and 95 % interval of every figure over the seeds, and a time-series
figure of the minimum pair distance and max |phi|. Outputs: ``runs.csv`` (one row per run),
``sweep.csv`` (one row per engine and cell), ``sweep.md`` (the tables, the thresholds, where
the swarm breaks down), heatmaps (PNG and PDF). A sweep interrupted or extended later resumes:
runs whose ``result.json`` matches are not run again.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import math
import os
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

ENGINES = ("swarm", "sim")
START_WINDOW_S = 1.0
"""Default start window: the closest approach is taken over t > this, after the initial transient
in which the robots leave their (generated, Assumption 2) initial conditions."""

FIGURES: tuple[tuple[str, str], ...] = (
    ("closest_after_start", "closest approach after the start window [rad]"),
    ("margin_to_r", "closest approach after the start minus r [rad]"),
    ("min_pair_all_time", "closest approach over the whole run [rad]"),
    ("max_abs_phi", "max |phi| over the final window [m]"),
    ("max_rate_error", "max |dOmega/dt - dOmega*/dt| over the final window [rad/s]"),
    ("centroid_error", "max centroid error over the final window [rad]"),
    ("t_converge_surface", "time after which |phi| stays below its threshold [s]"),
    ("t_converge_maneuvering", "time after which the rate error stays below its threshold [s]"),
    ("t_converge_ordering", "time after which the centroid error stays below its threshold [s]"),
    ("t_converge", "time after which all three stay met [s]"),
    ("link_drop_fraction", "messages dropped / messages sent"),
    ("wall_s", "wall time of the run [s]"),
)
"""The numeric figures of a run; each is summarised per cell as mean, sd and 95 % interval."""

RUN_COLUMNS: tuple[str, ...] = (
    "engine", "delay_s", "loss", "jitter_s", "burst", "seed", "status",
    *(key for key, _ in FIGURES),
    "breach", "surface_ok", "maneuvering_ok", "ordering_ok", "link_received", "link_dropped", "note",
)  # fmt: skip
"""Columns of runs.csv, in order; ``breach`` is true when any pair came to <= r at any time."""

CSV_COLUMNS: tuple[str, ...] = (
    "engine", "delay_s", "loss", "jitter_s", "burst", "runs", "completed", "breaches",
    "objectives_met", "converged",
    *(f"{key}_{stat}" for key, _ in FIGURES for stat in ("mean", "sd", "ci95")),
)  # fmt: skip
"""Columns of sweep.csv: per engine and cell, the count of runs, of completed runs, of runs
with a breach, meeting all objectives, converged; then mean, sd and the half-width of the 95 %
interval of the mean (Student t) of every figure over the runs where it exists."""

HEATMAPS: tuple[tuple[str, str], ...] = (
    ("closest_after_start", "closest approach after the start [rad]"),
    ("max_abs_phi", "final max |phi| [m]"),
    ("centroid_error", "final centroid error [rad]"),
    ("t_converge", "time to converge [s]"),
)


class SweepError(ValueError):
    """A bad sweep argument; the message names the flag."""


def parse_grid(text: str, flag: str, upper: float | None = None, below: bool = False) -> list[float]:
    """Parse a comma-separated list of non-negative numbers for ``flag`` ("--delay").

    ``upper`` bounds the values (inclusive, or exclusive with ``below``).

    Raises
    ------
    SweepError
        Naming the flag and the offending entry, for anything not a finite number >= 0
        (and <= ``upper`` when given), or an empty list.
    """
    values: list[float] = []
    for item in text.split(","):
        item = item.strip()
        try:
            value = float(item)
        except ValueError:
            raise SweepError(f"{flag}: {item!r} is not a number (expected e.g. 0,0.05,0.1)") from None
        too_big = upper is not None and (value >= upper if below else value > upper)
        if not math.isfinite(value) or value < 0 or too_big:
            bound = ">= 0"
            if upper is not None:
                bound = f"in [0, {upper:g}{')' if below else ']'}"
            raise SweepError(f"{flag}: every value must be finite and {bound}, got {item}")
        values.append(value)
    if not values:
        raise SweepError(f"{flag}: needs at least one value")
    return values


@dataclass(frozen=True, order=True)
class Cell:
    """One point of the grid: the same link settings on every directed link.

    ``burst`` is the stationary loss of a Gilbert-Elliott chain (``swarm.link``) whose bad state
    drops every message and lasts ``burst_length`` messages on average; 0 means no bursts.
    """

    delay_s: float
    loss: float
    jitter_s: float = 0.0
    burst: float = 0.0

    @property
    def name(self) -> str:
        text = f"delay{self.delay_s:g}_loss{self.loss:g}"
        if self.jitter_s:
            text += f"_jitter{self.jitter_s:g}"
        if self.burst:
            text += f"_burst{self.burst:g}"
        return text

    def label(self) -> str:
        text = f"delay {self.delay_s:g} s / loss {self.loss:g}"
        if self.jitter_s:
            text += f" / jitter {self.jitter_s:g} s"
        if self.burst:
            text += f" / burst {self.burst:g}"
        return text


def burst_table(burst_loss: float, mean_length: float) -> dict[str, float] | None:
    """The Gilbert-Elliott chain with stationary loss ``burst_loss`` and bursts of
    ``mean_length`` messages on average (bad state drops all, good state none); None for 0."""
    if burst_loss <= 0:
        return None
    p_bad_to_good = 1.0 / mean_length
    p_good_to_bad = burst_loss * p_bad_to_good / (1.0 - burst_loss)
    return {"p_good_to_bad": min(p_good_to_bad, 1.0), "p_bad_to_good": p_bad_to_good,
            "loss_good": 0.0, "loss_bad": 1.0}


@dataclass(frozen=True)
class RunResult:
    """One run's outcome: ``status`` is "completed" or why it is not (e.g. "exit 1");
    ``figures`` the numbers of :data:`FIGURES` and the objectives' verdicts (None if unknown)."""

    engine: str
    cell: Cell
    seed: int
    status: str
    figures: Mapping[str, Any] = field(default_factory=dict)
    note: str = ""
    key: str = ""

    def to_json(self) -> dict[str, Any]:
        return {"engine": self.engine, "cell": asdict(self.cell), "seed": self.seed, "status": self.status,
                "figures": dict(self.figures), "note": self.note, "key": self.key}

    @staticmethod
    def from_json(data: Mapping[str, Any]) -> RunResult:
        return RunResult(str(data["engine"]), Cell(**data["cell"]), int(data["seed"]), str(data["status"]),
                         dict(data.get("figures") or {}), str(data.get("note", "")), str(data.get("key", "")))


def _get(mapping: Mapping[str, Any], *path: str) -> Any:
    value: Any = mapping
    for key in path:
        if not isinstance(value, Mapping) or key not in value:
            return None
        value = value[key]
    return value


def time_to_stay_below(t: Sequence[float], value: Sequence[float], threshold: float) -> float | None:
    """The first sample time after which ``value < threshold`` holds at every later sample;
    None if the last sample does not meet it (the objective is not met at the end of the run)."""
    import numpy as np

    t_arr, v = np.asarray(t, dtype=float), np.asarray(value, dtype=float)
    ok = v < threshold  # NaN (a robot not recorded) counts as not met
    if len(ok) == 0 or not ok[-1]:
        return None
    bad = np.nonzero(~ok)[0]
    return float(t_arr[0] if len(bad) == 0 else t_arr[bad[-1] + 1])


def run_series(run_dir: Path) -> dict[str, Any]:
    """Time series of a run directory: t, the minimum pair distance, max |phi|, the rate error
    and the centroid error at every sample (what the objectives judge, sample by sample)."""
    import numpy as np

    from cgvf.law import target_rate
    from swarm.rundir import read_run
    from swarm.scenario import build_surface

    from .report import _min_pair_distance, _omega_rate, _surface_errors

    run = read_run(run_dir)
    arrays = run.arrays
    t = np.asarray(arrays["t"], dtype=float)
    omega = np.asarray(arrays["omega"], dtype=float)
    surface = build_surface(run.scenario)
    phi = _surface_errors(surface, np.asarray(arrays["x"], dtype=float), omega)
    with np.errstate(invalid="ignore"):
        max_abs_phi = np.nanmax(np.abs(phi).reshape(len(t), -1), axis=1)
        drift = target_rate(run.scenario.n, run.scenario.law.m)
        rate_error = np.nanmax(np.linalg.norm(_omega_rate(run) - drift, axis=-1), axis=1)
        centroid = np.linalg.norm(
            np.nanmean(omega, axis=1) - np.asarray(arrays["omega_target"], dtype=float), axis=1)
    return {"t": t, "min_pair_distance": _min_pair_distance(run), "max_abs_phi": max_abs_phi,
            "rate_error": rate_error, "centroid_error": centroid}


def run_figures(run_dir: Path, metrics: Mapping[str, Any], start_window_s: float) -> dict[str, Any]:
    """The figures of one completed run (see :data:`FIGURES`) from its arrays and metrics.json;
    also writes ``series.npz`` (the time series the cell's plot draws)."""
    import numpy as np

    series = run_series(run_dir)
    np.savez_compressed(run_dir / "series.npz", **series)
    t, min_pair = series["t"], series["min_pair_distance"]
    thresholds = _get(metrics, "thresholds") or {}
    r = float(thresholds.get("safe_radius", math.nan))
    after = min_pair[t > start_window_s]
    closest = float(np.min(after)) if len(after) else None
    all_time = float(np.min(min_pair)) if len(min_pair) else None
    converge: dict[str, float | None] = {}
    for name, key, limit in (
        ("surface", "max_abs_phi", "max_abs_phi"),
        ("maneuvering", "rate_error", "max_rate_error"),
        ("ordering", "centroid_error", "centroid_error"),
    ):
        threshold = thresholds.get(limit)
        converge[name] = None if threshold is None else time_to_stay_below(t, series[key], float(threshold))
    times = list(converge.values())
    links = _get(metrics, "links") or {}
    received, dropped = links.get("received"), links.get("dropped")
    return {
        "closest_after_start": closest,
        "margin_to_r": None if closest is None else closest - r,
        "min_pair_all_time": all_time,
        "max_abs_phi": _get(metrics, "surface_convergence", "max_abs_phi"),
        "max_rate_error": _get(metrics, "surface_maneuvering", "max_rate_error"),
        "centroid_error": _get(metrics, "ordering_flexible", "centroid_error"),
        "t_converge_surface": converge["surface"],
        "t_converge_maneuvering": converge["maneuvering"],
        "t_converge_ordering": converge["ordering"],
        "t_converge": None if any(v is None for v in times) else max(v for v in times if v is not None),
        "link_drop_fraction": dropped / received if received else None,
        "link_received": received,
        "link_dropped": dropped,
        "breach": None if all_time is None else bool(all_time <= r),
        "surface_ok": _get(metrics, "surface_convergence", "ok"),
        "maneuvering_ok": _get(metrics, "surface_maneuvering", "ok"),
        "ordering_ok": _get(metrics, "ordering_flexible", "ok"),
        "thresholds": {k: thresholds.get(k) for k in ("max_abs_phi", "max_rate_error", "centroid_error",
                                                        "window_s", "safe_radius", "sensing_radius")},
    }


def run_row(result: RunResult) -> dict[str, Any]:
    """One runs.csv row (see :data:`RUN_COLUMNS`)."""
    row: dict[str, Any] = {"engine": result.engine, **asdict(result.cell), "seed": result.seed,
                           "status": result.status, "note": result.note}
    for key in RUN_COLUMNS:
        if key not in row:
            row[key] = result.figures.get(key)
    return row


def summarize(values: Sequence[float]) -> tuple[float | None, float | None, float | None]:
    """Mean, sample standard deviation and the half-width of the 95 % interval of the mean
    (Student t with n - 1 degrees of freedom) of ``values``; sd and interval need n >= 2."""
    import numpy as np
    from scipy import stats

    finite = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    if not finite:
        return None, None, None
    mean = float(np.mean(finite))
    if len(finite) < 2:
        return mean, None, None
    sd = float(np.std(finite, ddof=1))
    half = float(stats.t.ppf(0.975, len(finite) - 1) * sd / math.sqrt(len(finite)))
    return mean, sd, half


def cell_summary(engine: str, cell: Cell, results: Sequence[RunResult]) -> dict[str, Any]:
    """One sweep.csv row: the counts and every figure's mean, sd and 95 % interval."""
    done = [r for r in results if r.status == "completed"]
    row: dict[str, Any] = {
        "engine": engine, **asdict(cell), "runs": len(results), "completed": len(done),
        "breaches": sum(1 for r in done if r.figures.get("breach")),
        "objectives_met": sum(
            1 for r in done
            if all(r.figures.get(k) for k in ("surface_ok", "maneuvering_ok", "ordering_ok"))),
        "converged": sum(1 for r in done if r.figures.get("t_converge") is not None),
    }  # fmt: skip
    for key, _ in FIGURES:
        mean, sd, half = summarize([r.figures.get(key) for r in done])
        row[f"{key}_mean"], row[f"{key}_sd"], row[f"{key}_ci95"] = mean, sd, half
    failed = [r for r in results if r.status != "completed"]
    row["failures"] = "; ".join(f"seed {r.seed}: {r.status}" + (f" ({r.note})" if r.note else "")
                                for r in failed)
    return row


def write_csv(rows: Sequence[Mapping[str, Any]], path: Path, columns: Sequence[str] = CSV_COLUMNS) -> None:
    """Write ``rows`` to ``path`` with the header ``columns``; ``None`` -> empty."""
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(columns), extrasaction="ignore")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: "" if row.get(k) is None else row.get(k) for k in columns})


def _fmt(value: Any, spec: str = ".3g") -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "NO"
    if isinstance(value, float):
        return format(value, spec)
    return str(value)


def _pm(row: Mapping[str, Any], key: str, spec: str = ".3g") -> str:
    """"mean ± ci95" (or the mean alone for one run, "-" for none)."""
    mean, half = row.get(f"{key}_mean"), row.get(f"{key}_ci95")
    if mean is None:
        return "-"
    return _fmt(mean, spec) + ("" if half is None else f" ± {_fmt(half, spec)}")


def verdict(row: Mapping[str, Any]) -> str:
    """One phrase per cell: a breach, failed runs, "holds", or which objective is not met."""
    runs, done = row["runs"], row["completed"]
    if row["breaches"]:
        return f"**BREACH in {row['breaches']}/{done} run(s): a pair reached <= r**"
    if done < runs:
        return f"run failed in {runs - done}/{runs}: {row.get('failures', '')}".rstrip(": ")
    if done == 0:
        return "no runs"
    if row["objectives_met"] == done:
        return f"holds ({done}/{done} runs meet all three objectives)"
    if row["converged"] < done:
        return f"not converged by the end in {done - row['converged']}/{done} run(s)"
    return f"objectives not met in {done - row['objectives_met']}/{done} run(s)"


def write_markdown(
    rows: Sequence[Mapping[str, Any]],
    path: Path,
    *,
    scenario_name: str,
    thresholds: Mapping[str, Any],
    engines: Sequence[str],
    duration_s: float,
    seeds: int,
    start_window_s: float,
    burst_length: float,
) -> None:
    """Write the sweep as Markdown: what was run and the thresholds it is judged by, where it
    breaks down, one table per engine, and, where both engines ran, the two side by side."""
    r = thresholds.get("safe_radius")
    breaches = [row for row in rows if row["breaches"]]
    broken = [row for row in rows if not verdict(row).startswith("holds")]
    names = ", ".join(f"`{e}`" for e in engines)
    limit = {k: _fmt(thresholds.get(k), "g") for k in ("window_s", "max_abs_phi", "max_rate_error",
                                                     "centroid_error", "sensing_radius")}
    lines = [
        f"# Sweep: {scenario_name}",
        "",
        f"Engine(s) {names}; {duration_s:g} s per run; {seeds} seed(s) per cell "
        "(seed k varies the link model's random streams and the publication phases, not the initial "
        "conditions); the same delay, loss, jitter (uniform on [0, jitter]) and burst loss on every "
        f"directed link. Burst loss: a Gilbert-Elliott chain with that stationary loss and bursts of "
        f"{burst_length:g} messages on average.",
        "",
        f"Judged by (Definition 1, over the final {limit['window_s']} s of each run): "
        f"max |phi| < {limit['max_abs_phi']} m, rate error < {limit['max_rate_error']} rad/s, "
        f"centroid error < {limit['centroid_error']} rad, every pair > r = {_fmt(r, 'g')} rad at all "
        f"times and neighbours in (r, R = {limit['sensing_radius']}) at the end. "
        f"`closest` is the smallest Omega-distance between two robots over t > {start_window_s:g} s (after "
        "the start), `margin` is closest - r; `t conv` is the first time after which all three objectives' "
        "figures stay below their thresholds (sample by sample; `-` if not by the end). Numbers are "
        "mean ± half-width of the 95 % interval of the mean over the seeds (Student t).",
        "",
    ]
    if breaches:
        cells = ", ".join(f"{row['engine']} {_cell_of(row).label()}" for row in breaches)
        lines += [f"**BREACH: some pair reached Omega-distance <= r in {len(breaches)} cell(s): {cells}.**",
                  ""]
    else:
        lines += ["No pair reached Omega-distance <= r in any completed run.", ""]
    if broken:
        lines += [f"The swarm does not hold in {len(broken)} of {len(rows)} cell(s) (see the last column).",
                  ""]
    else:
        lines += [f"All {len(rows)} cells meet all three objectives in every run.", ""]
    for engine in engines:
        mine = [row for row in rows if row["engine"] == engine]
        if not mine:
            continue
        lines += [f"## Engine `{engine}`", ""]
        header = ("| delay [s] | loss | jitter [s] | burst | runs | closest [rad] | margin to r [rad] | "
                  "max abs phi [m] | centroid err [rad] | rate err [rad/s] | t conv [s] | dropped | "
                  "verdict |")
        lines += [header, "|" + "---|" * (header.count("|") - 1)]
        for row in mine:
            lines.append("| " + " | ".join([
                _fmt(row["delay_s"], "g"), _fmt(row["loss"], "g"), _fmt(row["jitter_s"], "g"),
                _fmt(row["burst"], "g"), f"{row['completed']}/{row['runs']}",
                _pm(row, "closest_after_start", ".4f"), _pm(row, "margin_to_r", ".4f"),
                _pm(row, "max_abs_phi"), _pm(row, "centroid_error"), _pm(row, "max_rate_error"),
                _pm(row, "t_converge", ".1f") + (f" ({row['converged']}/{row['completed']})"
                                                 if row["converged"] < row["completed"] else ""),
                _pm(row, "link_drop_fraction", ".2f"), verdict(row),
            ]) + " |")  # fmt: skip
        lines.append("")
    if len(engines) > 1 and all(any(row["engine"] == e for row in rows) for e in engines):
        lines += _comparison(rows, engines)
    path.write_text("\n".join(lines) + "\n")


def _cell_of(row: Mapping[str, Any]) -> Cell:
    return Cell(float(row["delay_s"]), float(row["loss"]), float(row["jitter_s"]), float(row["burst"]))


def _comparison(rows: Sequence[Mapping[str, Any]], engines: Sequence[str]) -> list[str]:
    """The engines side by side per cell: their gap is itself a finding (what the simulator
    leaves out: transport, scheduling, CPU contention)."""
    a, b = engines[0], engines[1]
    by = {(row["engine"], _cell_of(row)): row for row in rows}
    cells = sorted({_cell_of(row) for row in rows})
    lines = [f"## `{a}` against `{b}`", "",
             f"Per cell, the figure with `{a}` and with `{b}`, and the difference `{a}` - `{b}` of the "
             "means.", ""]
    header = (f"| cell | closest {a} | closest {b} | diff | max abs phi {a} | max abs phi {b} | "
              f"t conv {a} [s] | t conv {b} [s] | diff [s] |")
    lines += [header, "|" + "---|" * (header.count("|") - 1)]
    for cell in cells:
        ra, rb = by.get((a, cell)), by.get((b, cell))
        if ra is None or rb is None:
            continue

        def diff(key: str, spec: str, ra: dict[str, Any] = ra, rb: dict[str, Any] = rb) -> str:
            x, y = ra.get(f"{key}_mean"), rb.get(f"{key}_mean")
            return "-" if x is None or y is None else format(x - y, "+" + spec)

        lines.append("| " + " | ".join([
            cell.label(), _pm(ra, "closest_after_start", ".4f"), _pm(rb, "closest_after_start", ".4f"),
            diff("closest_after_start", ".4f"), _pm(ra, "max_abs_phi"), _pm(rb, "max_abs_phi"),
            _pm(ra, "t_converge", ".1f"), _pm(rb, "t_converge", ".1f"), diff("t_converge", ".1f"),
        ]) + " |")  # fmt: skip
    lines.append("")
    return lines


def text_colour(rgba: Sequence[float]) -> str:
    """Black or white, whichever reads on a cell of colour ``rgba`` (relative luminance of the
    sRGB colour, WCAG's formula; the crossover 0.179 gives the larger contrast ratio either way)."""

    def linear(c: float) -> float:
        return c / 12.92 if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4

    red, green, blue = (linear(float(c)) for c in rgba[:3])
    return "black" if 0.2126 * red + 0.7152 * green + 0.0722 * blue > 0.179 else "white"


def write_heatmaps(rows: Sequence[Mapping[str, Any]], out_dir: Path, safe_radius: float) -> list[Path]:
    """Heatmaps over (delay, loss) of the means in :data:`HEATMAPS`, as PNG and PDF; one set per
    engine and per (jitter, burst) when those vary (the file name then says which).

    Cells without a value are grey and say why ("failed", "not conv."); on the closest-approach
    map a breaching cell says "BREACH", the colour scale is centred on r, and every number is
    written in black or white by the luminance of its cell.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    written: list[Path] = []
    engines = sorted({row["engine"] for row in rows})
    extras = sorted({(float(row["jitter_s"]), float(row["burst"])) for row in rows})
    for engine in engines:
        for jitter, burst in extras:
            mine = [row for row in rows if row["engine"] == engine
                    and (float(row["jitter_s"]), float(row["burst"])) == (jitter, burst)]
            suffix = (f"_{engine}" if len(engines) > 1 else "") + (
                f"_jitter{jitter:g}_burst{burst:g}" if len(extras) > 1 else "")
            written += _heatmap_set(plt, np, matplotlib, mine, out_dir, safe_radius, suffix,
                                    f"{engine}, jitter {jitter:g} s, burst {burst:g}")
    return written


def _heatmap_set(plt: Any, np: Any, matplotlib: Any, rows: Sequence[Mapping[str, Any]], out_dir: Path,
                 safe_radius: float, suffix: str, subtitle: str) -> list[Path]:
    delays = sorted({float(r["delay_s"]) for r in rows})
    losses = sorted({float(r["loss"]) for r in rows})
    written: list[Path] = []
    for key, label in HEATMAPS:
        grid = np.full((len(delays), len(losses)), np.nan)
        text = [["failed"] * len(losses) for _ in delays]
        for r in rows:
            i, j = delays.index(float(r["delay_s"])), losses.index(float(r["loss"]))
            value = r.get(f"{key}_mean")
            if value is not None and math.isfinite(float(value)):
                grid[i, j] = float(value)
                text[i][j] = f"{float(value):.3g}"
                if r.get(f"{key}_ci95") is not None:
                    text[i][j] += f"\n± {float(r[f'{key}_ci95']):.2g}"
                if key == "closest_after_start" and r.get("breaches"):
                    text[i][j] += "\nBREACH"
            elif key == "t_converge" and r.get("completed"):
                text[i][j] = "not conv."
        fig, ax = plt.subplots(figsize=(1.5 * len(losses) + 2.8, 1.0 * len(delays) + 1.9))
        cmap = plt.get_cmap("viridis_r" if key == "t_converge" else "magma_r").with_extremes(bad="0.8")
        norm = None
        finite = grid[np.isfinite(grid)]
        if key == "closest_after_start" and len(finite):
            span = max(abs(float(finite.min()) - safe_radius), abs(float(finite.max()) - safe_radius), 1e-6)
            cmap = plt.get_cmap("RdYlGn").with_extremes(bad="0.8")
            norm = matplotlib.colors.TwoSlopeNorm(safe_radius, safe_radius - span, safe_radius + span)
        elif key in ("max_abs_phi", "centroid_error") and len(finite) and finite.min() > 0:
            # errors span decades between a converged cell and a broken one
            lo = float(finite.min())
            norm = matplotlib.colors.LogNorm(lo, max(float(finite.max()), 1.000001 * lo))
        elif len(finite):
            lo, hi = float(finite.min()), float(finite.max())
            norm = matplotlib.colors.Normalize(lo, hi if hi > lo else lo + 1.0)
        image = ax.imshow(np.ma.masked_invalid(grid), cmap=cmap, norm=norm, origin="lower", aspect="auto")
        for i in range(len(delays)):
            for j in range(len(losses)):
                rgba = image.cmap(image.norm(grid[i, j])) if np.isfinite(grid[i, j]) else (0.8, 0.8, 0.8, 1)
                ax.text(j, i, text[i][j], ha="center", va="center", fontsize=8, color=text_colour(rgba))
        ax.set_xticks(range(len(losses)), [f"{v:g}" for v in losses])
        ax.set_yticks(range(len(delays)), [f"{v:g}" for v in delays])
        ax.set_xlabel("loss probability per message")
        ax.set_ylabel("link delay [s]")
        title = label + (f" (r = {safe_radius:g})" if key == "closest_after_start" else "")
        ax.set_title(f"{title}\n{subtitle}", fontsize=9)
        ax.grid(False)
        fig.colorbar(image, ax=ax, label=label)
        fig.tight_layout()
        for ext in ("png", "pdf"):
            path = out_dir / f"heatmap_{key}{suffix}.{ext}"
            fig.savefig(path, dpi=150)
            written.append(path)
        plt.close(fig)
    return written


def write_cell_plot(cell_dir: Path, results: Sequence[RunResult], safe_radius: float,
                    sensing_radius: float, title: str) -> Path | None:
    """``CELL/timeseries.png``: the minimum pair distance (with r and R) and max |phi| (log)
    against time, one line per seed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    series = []
    for result in results:
        path = cell_dir / f"seed{result.seed}" / "series.npz"
        if result.status == "completed" and path.exists():
            with np.load(path) as data:
                series.append((result.seed, {k: data[k] for k in data.files}))
    if not series:
        return None
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    for seed, data in series:
        top.plot(data["t"], data["min_pair_distance"], lw=0.8, label=f"seed {seed}")
        bottom.semilogy(data["t"], np.maximum(data["max_abs_phi"], 1e-12), lw=0.8)
    top.axhline(safe_radius, color="red", lw=1, ls="--", label=f"r = {safe_radius:g}")
    top.axhline(sensing_radius, color="0.4", lw=1, ls=":", label=f"R = {sensing_radius:g}")
    top.set_ylabel("min pair distance [rad]")
    top.legend(fontsize=7, ncol=4, loc="lower right")
    bottom.set_ylabel("max |phi| [m]")
    bottom.set_xlabel("t [s]")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = cell_dir / "timeseries.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _read_metrics(run_dir: Path) -> dict[str, Any]:
    try:
        return dict(json.loads((run_dir / "metrics.json").read_text()))
    except (OSError, ValueError):
        return {}


@dataclass(frozen=True)
class SweepConfig:
    """A sweep as asked on the command line."""

    scenario_path: Path
    out_dir: Path
    delays_s: tuple[float, ...]
    losses: tuple[float, ...]
    jitters_s: tuple[float, ...] = (0.0,)
    bursts: tuple[float, ...] = (0.0,)
    burst_length: float = 4.0
    seeds: int = 1
    engines: tuple[str, ...] = ("swarm",)
    case: str | None = None
    duration_s: float | None = None
    start_window_s: float = START_WINDOW_S
    jobs: int | None = None

    def cells(self) -> list[Cell]:
        return [Cell(d, p, j, b) for d in self.delays_s for p in self.losses
                for j in self.jitters_s for b in self.bursts]


def run_key(cfg: SweepConfig, scenario_text: str, engine: str, cell: Cell, seed: int) -> str:
    """What a run's result depends on; a stored result with another key is run again."""
    text = json.dumps([scenario_text, cfg.case, cfg.duration_s, cfg.burst_length, cfg.start_window_s,
                       engine, asdict(cell), seed], sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _load_scenario(cfg: SweepConfig) -> Any:
    from swarm.scenario import load_scenario

    overrides = {} if cfg.duration_s is None else {"run.duration_s": cfg.duration_s}
    if cfg.duration_s is not None:
        window = load_scenario(cfg.scenario_path, case=cfg.case).run.metrics_window_s
        if cfg.duration_s < window:
            overrides["run.metrics_window_s"] = cfg.duration_s
    return load_scenario(cfg.scenario_path, case=cfg.case, overrides=overrides)


def run_sim(cfg: SweepConfig, run_dir: Path, cell: Cell, seed: int, key: str) -> RunResult:
    """One run with the networked simulator (``lab.netsim.simulate_networked``), written and
    reported like any run directory. A top-level function of picklable arguments, so that a
    process pool can run it."""
    from swarm.rundir import write_run

    from .netsim import simulate_networked
    from .report import make_report

    started = time.monotonic()
    scenario = _load_scenario(cfg)
    base_seed = int(scenario.link.seed)
    try:
        arrays, raw = simulate_networked(
            scenario, delay_s=cell.delay_s, loss=cell.loss, jitter_s=cell.jitter_s,
            burst=burst_table(cell.burst, cfg.burst_length), link_seed=base_seed + seed, seed=seed,
        )  # fmt: skip
    except Exception as exc:  # a diverging run is a result of the sweep, not a crash of it
        return RunResult("sim", cell, seed, "failed", {"wall_s": time.monotonic() - started},
                         f"{type(exc).__name__}: {exc}", key)
    # The same names as the swarm recorder's "links" section, plus the raw counters.
    links = {
        "received": raw.get("received"),
        "dropped": int(raw.get("dropped_loss", 0)) + int(raw.get("dropped_burst", 0)),
        "delayed": raw.get("delayed"),
        **raw,
    }
    write_run(run_dir, scenario, arrays, {"source": "netsim", "links": links})
    metrics = make_report(run_dir, figures=False)
    figures = run_figures(run_dir, metrics, cfg.start_window_s)
    figures["wall_s"] = round(time.monotonic() - started, 3)
    return RunResult("sim", cell, seed, "completed", figures, "", key)


def run_swarm(cfg: SweepConfig, run_dir: Path, cell: Cell, seed: int, key: str,
              log_dir: Path, run_tag: str) -> RunResult:
    """One run with the multi-process swarm: ``cgvf up`` as a child (its own process group,
    killed with the sweep) on the scenario with this cell's [link] table, its output in
    ``log_dir/<cell>_seed<k>.log``."""
    import tomli_w

    from swarm.procs import ProcessGroup
    from swarm.scenario import scenario_to_dict

    scenario = _load_scenario(cfg)
    document = scenario_to_dict(scenario)
    link = dict(document.get("link") or {})
    link.update(delay_s=cell.delay_s, loss=cell.loss, jitter_s=cell.jitter_s,
                seed=int(link.get("seed", 0)) + seed)
    burst = burst_table(cell.burst, cfg.burst_length)
    if burst is not None:
        link["burst"] = burst
    document["link"] = link
    run_dir.mkdir(parents=True, exist_ok=True)
    scenario_path = run_dir.parent / f"scenario_seed{seed}.toml"
    scenario_path.write_text(tomli_w.dumps(document))
    argv = [str(Path(sys.executable).with_name("cgvf")), "up", str(scenario_path), "--out", str(run_dir),
            "--no-progress", "--exit-zero", "--overwrite"]  # fmt: skip  # a rerun replaces the cell's run
    group = ProcessGroup(log_dir, run_tag)
    name = f"{cell.name}_seed{seed}"
    started = time.monotonic()
    proc = group.start(name, argv, expected_exit=True)
    try:
        code = proc.popen.wait()
    finally:
        group.stop()
    wall = time.monotonic() - started
    if code != 0:
        lines = [ln for ln in proc.log_path.read_text(errors="replace").splitlines() if "cgvf up:" in ln]
        note = lines[-1].strip() if lines else f"see {proc.log_path}"
        return RunResult("swarm", cell, seed, f"exit {code}", {"wall_s": round(wall, 3)}, note, key)
    metrics = _read_metrics(run_dir)
    figures = run_figures(run_dir, metrics, cfg.start_window_s)
    figures["wall_s"] = round(wall, 3)
    return RunResult("swarm", cell, seed, "completed", figures, "", key)


def _store(run_dir: Path, result: RunResult) -> None:
    run_dir.mkdir(parents=True, exist_ok=True)
    tmp = run_dir / "result.json.tmp"
    tmp.write_text(json.dumps(result.to_json(), indent=1, default=float))
    tmp.replace(run_dir / "result.json")  # a result is there whole or not at all


def _stored(run_dir: Path, key: str) -> RunResult | None:
    try:
        result = RunResult.from_json(json.loads((run_dir / "result.json").read_text()))
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return result if result.key == key else None


def eta_text(done: int, total: int, elapsed_s: float, ran_now: int) -> str:
    """"done/total, elapsed, ETA" for the progress line; the rate is that of the runs made in
    this invocation (resumed runs cost nothing)."""
    text = f"{done}/{total} runs, {_clock(elapsed_s)} elapsed"
    if ran_now and done < total:
        text += f", ETA {_clock(elapsed_s / ran_now * (total - done))}"
    return text


def _clock(seconds: float) -> str:
    seconds = int(round(seconds))
    return f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}" if seconds >= 3600 else \
        f"{seconds // 60}:{seconds % 60:02d}"


Runner = Callable[[str, Cell, int, Path, str], RunResult]


def run_sweep(cfg: SweepConfig, run_one: Runner | None = None, progress: Any = None) -> list[dict[str, Any]]:
    """Run every (engine, cell, seed) not already stored, then write runs.csv, sweep.csv,
    sweep.md, the heatmaps and the per-cell plots. Returns the sweep.csv rows.

    ``run_one(engine, cell, seed, run_dir, key)`` defaults to the engines above (a process pool
    of ``cfg.jobs`` workers for the simulator); tests may pass their own, run in this process.
    """
    from .progress import ProgressLine

    scenario = _load_scenario(cfg)
    scenario_text = cfg.scenario_path.read_text()
    out = cfg.out_dir.resolve()
    out.mkdir(parents=True, exist_ok=True)
    (out / "sweep.json").write_text(json.dumps(_config_json(cfg), indent=1))
    cells = cfg.cells()
    todo: list[tuple[str, Cell, int, Path, str]] = []
    results: dict[tuple[str, Cell, int], RunResult] = {}
    for engine in cfg.engines:
        for cell in cells:
            for seed in range(cfg.seeds):
                run_dir = out / "cells" / engine / cell.name / f"seed{seed}"
                key = run_key(cfg, scenario_text, engine, cell, seed)
                stored = _stored(run_dir, key)
                if stored is not None:
                    results[(engine, cell, seed)] = stored
                else:
                    todo.append((engine, cell, seed, run_dir, key))
    total = len(results) + len(todo)
    line = progress if progress is not None else ProgressLine(log_interval_s=0.0)
    started = time.monotonic()
    ran = 0

    def done_one(result: RunResult, run_dir: Path) -> None:
        nonlocal ran
        _store(run_dir, result)
        results[(result.engine, result.cell, result.seed)] = result
        ran += 1
        line.update(f"sweep {eta_text(len(results), total, time.monotonic() - started, ran)}; last: "
                    f"{result.engine} {result.cell.label()} seed {result.seed}: {result.status}")

    line.update(f"sweep {eta_text(len(results), total, 0.0, 0)}"
                + (f" ({len(results)} stored runs reused)" if results else ""))
    if run_one is not None:
        for engine, cell, seed, run_dir, key in todo:
            done_one(run_one(engine, cell, seed, run_dir, key), run_dir)
    else:
        _run_default(cfg, out, todo, done_one)
    line.finish(f"sweep {len(results)} runs ({ran} run now) in {_clock(time.monotonic() - started)}")
    return write_outputs(cfg, out, scenario, results)


def _run_default(cfg: SweepConfig, out: Path, todo: Sequence[tuple[str, Cell, int, Path, str]],
                 done_one: Callable[[RunResult, Path], None]) -> None:
    """The simulator's runs in a process pool, the swarm's one at a time (or ``--jobs`` at once)."""
    from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, ThreadPoolExecutor, wait

    sim = [item for item in todo if item[0] == "sim"]
    swarm = [item for item in todo if item[0] == "swarm"]
    if sim:
        jobs = cfg.jobs or os.cpu_count() or 1
        with ProcessPoolExecutor(max_workers=max(1, min(jobs, len(sim)))) as pool:
            pending: dict[Future[RunResult], Path] = {
                pool.submit(run_sim, cfg, run_dir, cell, seed, key): run_dir
                for _, cell, seed, run_dir, key in sim
            }
            try:
                while pending:
                    finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                    for future in finished:
                        done_one(future.result(), pending.pop(future))
            except BaseException:
                for future in pending:
                    future.cancel()
                raise
    if swarm:
        jobs = cfg.jobs or 1
        with ThreadPoolExecutor(max_workers=max(1, min(jobs, len(swarm)))) as threads:
            futures = {
                threads.submit(run_swarm, cfg, run_dir, cell, seed, key, out / "logs", str(out)): run_dir
                for _, cell, seed, run_dir, key in swarm
            }
            for future, run_dir in futures.items():
                done_one(future.result(), run_dir)


def _config_json(cfg: SweepConfig) -> dict[str, Any]:
    data = asdict(cfg)
    data["scenario_path"] = str(cfg.scenario_path.resolve())
    data["out_dir"] = str(cfg.out_dir)
    return data


def config_from_json(data: Mapping[str, Any], out_dir: Path) -> SweepConfig:
    """The SweepConfig a sweep.json records (``--resume DIR``)."""
    fields = dict(data)
    fields["scenario_path"] = Path(fields["scenario_path"])
    fields["out_dir"] = out_dir
    for name in ("delays_s", "losses", "jitters_s", "bursts", "engines"):
        fields[name] = tuple(fields[name])
    return SweepConfig(**fields)


def write_outputs(cfg: SweepConfig, out: Path, scenario: Any,
                  results: Mapping[tuple[str, Cell, int], RunResult]) -> list[dict[str, Any]]:
    """runs.csv, sweep.csv, sweep.md, heatmaps and per-cell plots from the results."""
    ordered = sorted(results.values(), key=lambda r: (cfg.engines.index(r.engine), cfg.cells().index(r.cell),
                                                      r.seed))
    write_csv([run_row(r) for r in ordered], out / "runs.csv", RUN_COLUMNS)
    rows = []
    law = scenario.law
    for engine in cfg.engines:
        for cell in cfg.cells():
            mine = [r for r in ordered if r.engine == engine and r.cell == cell]
            if mine:
                rows.append(cell_summary(engine, cell, mine))
                write_cell_plot(out / "cells" / engine / cell.name, mine, law.safe_radius, law.sensing_radius,
                                f"{scenario.name}, {engine}: {cell.label()}")
    write_csv(rows, out / "sweep.csv")
    judged = next((r.figures["thresholds"] for r in ordered if r.figures.get("thresholds")), None) or {}
    thresholds = {"safe_radius": law.safe_radius, "sensing_radius": law.sensing_radius,
                  "window_s": scenario.run.metrics_window_s,
                  **{k: v for k, v in judged.items() if v is not None}}
    write_markdown(
        rows, out / "sweep.md", scenario_name=scenario.name, thresholds=thresholds, engines=cfg.engines,
        duration_s=scenario.run.duration_s, seeds=cfg.seeds, start_window_s=cfg.start_window_s,
        burst_length=cfg.burst_length,
    )  # fmt: skip
    write_heatmaps(rows, out, law.safe_radius)
    return rows


def _config_from_args(args: argparse.Namespace) -> SweepConfig:
    if args.resume is not None:
        path = args.resume / "sweep.json"
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise SweepError(
                f"--resume: {path} cannot be read ({exc}); is {args.resume} a sweep directory?") from None
        return config_from_json(data, args.resume)
    if args.scenario is None or args.out is None:
        raise SweepError("SCENARIO and --out are required (or --resume DIR)")
    if args.seeds < 1:
        raise SweepError(f"--seeds: must be an integer >= 1, got {args.seeds}")
    if args.jobs is not None and args.jobs < 1:
        raise SweepError(f"--jobs: must be an integer >= 1, got {args.jobs}")
    if not (math.isfinite(args.burst_length) and args.burst_length >= 1):
        raise SweepError(f"--burst-length: must be a number of messages >= 1, got {args.burst_length}")
    if not (math.isfinite(args.start_window) and args.start_window >= 0):
        raise SweepError(f"--start-window-s: must be a finite number >= 0 [s], got {args.start_window}")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise SweepError(f"--duration-s: must be a finite number > 0 [s], got {args.duration}")
    return SweepConfig(
        scenario_path=args.scenario,
        out_dir=args.out,
        delays_s=tuple(parse_grid(args.delay, "--delay-s")),
        losses=tuple(parse_grid(args.loss, "--loss", upper=1.0)),
        jitters_s=tuple(parse_grid(args.jitter, "--jitter-s")),
        bursts=tuple(parse_grid(args.burst, "--burst", upper=1.0, below=True)),
        burst_length=float(args.burst_length),
        seeds=int(args.seeds),
        engines=ENGINES if args.engine == "both" else (args.engine,),
        case=args.case,
        duration_s=args.duration,
        start_window_s=float(args.start_window),
        jobs=args.jobs,
    )


def _run_from_args(args: argparse.Namespace) -> int:
    from swarm.cli_common import setup_logging
    from swarm.scenario import ScenarioError

    setup_logging(args, "cgvf-sweep")
    try:
        cfg = _config_from_args(args)
    except SweepError as exc:
        print(f"cgvf sweep: {exc}", file=sys.stderr)
        return 2
    try:
        rows = run_sweep(cfg)
    except (SweepError, ScenarioError) as exc:
        print(f"cgvf sweep: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"\ncgvf sweep: interrupted; finished runs are kept: cgvf sweep --resume {cfg.out_dir}",
              file=sys.stderr)
        return 130
    print((cfg.out_dir / "sweep.md").read_text())
    return 0 if all(r["completed"] == r["runs"] for r in rows) else 1


def register(subparsers: Any) -> None:
    """Add ``cgvf sweep`` to the ``cgvf`` command line."""
    from swarm.cli_common import add_common_arguments, add_flag, add_scenario_arguments, plain_text

    parser = subparsers.add_parser(
        "sweep", help="sweep link delay, loss, jitter and burst loss, seeds per cell",
        description=plain_text(__doc__.split("\n\n")[0]),
    )  # fmt: skip
    add_scenario_arguments(parser, positional=True, required=False, swarm=False)
    parser.add_argument("--out", type=Path, default=None, metavar="DIR", help="sweep directory to write")
    parser.add_argument("--resume", type=Path, default=None, metavar="DIR",
                        help="finish the sweep recorded in DIR/sweep.json (runs already done are kept)")
    add_flag(parser, "--delay-s", aliases=("--delay",), dest="delay", default="0,0.05,0.1,0.2",
             metavar="LIST",
             help="link delays [s], comma-separated (default 0,0.05,0.1,0.2)")
    parser.add_argument("--loss", default="0,0.1,0.3", metavar="LIST",
                        help="Bernoulli loss probabilities, comma-separated (default 0,0.1,0.3)")
    add_flag(parser, "--jitter-s", aliases=("--jitter",), dest="jitter", default="0", metavar="LIST",
             help="link jitters [s] (uniform on [0, jitter]), comma-separated (default 0)")
    parser.add_argument("--burst", default="0", metavar="LIST",
                        help="Gilbert-Elliott burst loss (stationary loss in [0, 1)), comma-separated "
                             "(default 0)")
    parser.add_argument("--burst-length", type=float, default=4.0, metavar="MESSAGES",
                        help="mean length of a loss burst [messages] (default 4)")
    parser.add_argument("--seeds", type=int, default=1, metavar="N",
                        help="runs per cell, seeds 0..N-1 (default 1)")
    parser.add_argument("--jobs", type=int, default=None, metavar="N",
                        help="runs at once (default: every core for --engine sim, 1 for the swarm)")
    parser.add_argument("--engine", choices=("swarm", "sim", "both"), default="swarm",
                        help="the multi-process swarm, the networked simulator, or both compared "
                             "(default swarm)")
    add_flag(parser, "--duration-s", aliases=("--duration",), dest="duration", type=float, default=None,
             metavar="S", help="run length per cell [s] (default: the scenario's run.duration_s)")
    add_flag(parser, "--start-window-s", aliases=("--start-window",), dest="start_window", type=float,
             default=START_WINDOW_S, metavar="S",
             help=f"the closest approach is taken over t > this [s] (default {START_WINDOW_S:g})")
    add_common_arguments(parser)
    parser.set_defaults(func=_run_from_args)
