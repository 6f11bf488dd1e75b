"""Delay/loss sweeps: ``cgvf sweep SCENARIO --delay 0,0.05 --loss 0,0.1 --out DIR``.

Each cell of the grid is one run with the same link delay and loss on every directed
link: by default a whole multi-process swarm (one ``cgvf up`` per cell, sequentially,
so cells do not compete for the two cores), or, with ``--engine sim``, the networked
simulator ``lab.netsim.simulate_networked`` (same sampling, delay and loss in one
process, for fast exploration).

Outputs: ``DIR/sweep.csv`` (one row per cell), ``DIR/sweep.md`` (the same as a table
that says where the swarm breaks down: any pair at Omega-distance <= r is a BREACH, a
failed objective or a failed run is named), and heatmaps of the minimum pair distance,
the final max |phi| and the centroid error (PNG and PDF). Each cell's run directory is
kept under ``DIR/cells/``.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

CSV_COLUMNS: tuple[str, ...] = (
    "delay_s",
    "loss",
    "status",
    "max_abs_phi",
    "surface_ok",
    "max_rate_error",
    "maneuvering_ok",
    "centroid_error",
    "neighbour_distance_min",
    "neighbour_distance_max",
    "ordering_ok",
    "min_pair_distance",
    "breach",
    "link_received",
    "link_dropped",
    "link_delayed",
    "link_drop_fraction",
    "recorder_gaps",
    "missed_deadlines",
    "wall_s",
    "note",
)
"""Columns of sweep.csv, in order. ``min_pair_distance`` is the smallest Omega-distance
between any two robots over the whole run; ``breach`` is true when it is <= r."""

HEATMAPS: tuple[tuple[str, str, str], ...] = (
    ("min_pair_distance", "min pair distance over the run [rad]", "heatmap_min_pair_distance"),
    ("max_abs_phi", "final max |phi| [m]", "heatmap_max_abs_phi"),
    ("centroid_error", "final centroid error [rad]", "heatmap_centroid_error"),
)


class SweepError(ValueError):
    """A bad sweep argument; the message names the flag."""


def parse_grid(text: str, flag: str, upper: float | None = None) -> list[float]:
    """Parse a comma-separated list of non-negative numbers for ``flag`` ("--delay").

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
        if not math.isfinite(value) or value < 0 or (upper is not None and value > upper):
            bound = f"in [0, {upper:g}]" if upper is not None else ">= 0"
            raise SweepError(f"{flag}: every value must be finite and {bound}, got {item}")
        values.append(value)
    if not values:
        raise SweepError(f"{flag}: needs at least one value")
    return values


@dataclass(frozen=True)
class CellResult:
    """One cell's outcome: ``status`` is "completed" or why it is not (e.g. "exit 1")."""

    delay_s: float
    loss: float
    status: str
    metrics: Mapping[str, Any]
    wall_s: float
    note: str = ""


def _get(mapping: Mapping[str, Any], *path: str) -> Any:
    value: Any = mapping
    for key in path:
        if not isinstance(value, Mapping) or key not in value:
            return None
        value = value[key]
    return value


def cell_row(cell: CellResult, safe_radius: float) -> dict[str, Any]:
    """Flatten a cell's metrics.json into one CSV row (see :data:`CSV_COLUMNS`).

    Missing figures (a run that died before writing metrics) are ``None`` and print as
    empty cells; ``breach`` is judged against ``safe_radius`` (r).
    """
    m = cell.metrics
    min_pair = _get(m, "ordering_flexible", "min_pair_distance_all_time")
    links = _get(m, "links") or {}
    received = links.get("received")
    dropped = links.get("dropped")
    fraction = None
    if isinstance(received, (int, float)) and isinstance(dropped, (int, float)) and received > 0:
        fraction = dropped / received
    gaps = _get(m, "recorder", "gaps_total")
    return {
        "delay_s": cell.delay_s,
        "loss": cell.loss,
        "status": cell.status,
        "max_abs_phi": _get(m, "surface_convergence", "max_abs_phi"),
        "surface_ok": _get(m, "surface_convergence", "ok"),
        "max_rate_error": _get(m, "surface_maneuvering", "max_rate_error"),
        "maneuvering_ok": _get(m, "surface_maneuvering", "ok"),
        "centroid_error": _get(m, "ordering_flexible", "centroid_error"),
        "neighbour_distance_min": _get(m, "ordering_flexible", "neighbour_distance_min"),
        "neighbour_distance_max": _get(m, "ordering_flexible", "neighbour_distance_max"),
        "ordering_ok": _get(m, "ordering_flexible", "ok"),
        "min_pair_distance": min_pair,
        "breach": None if min_pair is None else bool(min_pair <= safe_radius),
        "link_received": received,
        "link_dropped": dropped,
        "link_delayed": links.get("delayed"),
        "link_drop_fraction": fraction,
        "recorder_gaps": gaps,
        "missed_deadlines": links.get("missed_deadlines"),
        "wall_s": round(cell.wall_s, 2),
        "note": cell.note,
    }


def write_csv(rows: Sequence[Mapping[str, Any]], path: Path) -> None:
    """Write ``rows`` to ``path`` with the header :data:`CSV_COLUMNS`; ``None`` -> empty."""
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(CSV_COLUMNS), extrasaction="raise")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: "" if row.get(k) is None else row.get(k) for k in CSV_COLUMNS})


def _fmt(value: Any, spec: str = ".3g") -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "NO"
    if isinstance(value, float):
        return format(value, spec)
    return str(value)


def verdict(row: Mapping[str, Any]) -> str:
    """One phrase per cell: "BREACH (pair <= r)", "run failed: ...", "holds" or what failed."""
    if row["status"] != "completed":
        return f"run failed: {row['status']}" + (f" ({row['note']})" if row.get("note") else "")
    if row["breach"]:
        return "**BREACH: a pair reached <= r**"
    failed = [
        name
        for name, key in (
            ("surface convergence", "surface_ok"),
            ("maneuvering", "maneuvering_ok"),
            ("ordering", "ordering_ok"),
        )
        if row.get(key) is False
    ]
    if failed:
        return "breaks down: " + ", ".join(failed) + " not met"
    if any(row.get(k) is None for k in ("surface_ok", "maneuvering_ok", "ordering_ok")):
        return "objectives not evaluated"
    return "holds"


def write_markdown(
    rows: Sequence[Mapping[str, Any]],
    path: Path,
    *,
    scenario_name: str,
    safe_radius: float,
    engine: str,
    duration_s: float,
) -> None:
    """Write the sweep as a Markdown table, one line per cell, with a summary on top.

    The summary names every breaching cell and every cell where an objective failed, so a
    reader who stops at the first paragraph still learns where the swarm breaks down.
    """
    breaches = [r for r in rows if r.get("breach")]
    broken = [r for r in rows if verdict(r) != "holds"]
    lines = [
        f"# Sweep: {scenario_name}",
        "",
        f"Engine `{engine}`, {duration_s:g} s per cell, the same delay and loss on every directed link; "
        f"r = {safe_radius:g} rad. `min pair` is the smallest Omega-distance between any two robots "
        "over the whole run.",
        "",
    ]
    if breaches:
        cells = ", ".join(f"delay {r['delay_s']:g} s / loss {r['loss']:g}" for r in breaches)
        lines += [
            f"**BREACH: some pair reached Omega-distance <= r in {len(breaches)} cell(s): {cells}.**",
            "",
        ]
    else:
        lines += ["No pair reached Omega-distance <= r in any completed cell.", ""]
    if broken:
        lines += [
            f"The swarm does not hold in {len(broken)} of {len(rows)} cell(s) (see the last column).",
            "",
        ]
    else:
        lines += [f"All {len(rows)} cells meet all three objectives.", ""]
    header = (
        "| delay [s] | loss | max abs phi | centroid err | rate err | nbr dist min..max | min pair | "
        "dropped / received | gaps | missed | verdict |"
    )
    lines += [header, "|" + "---|" * (header.count("|") - 1)]
    for r in rows:
        lines.append(
            "| "
            + " | ".join(
                [
                    _fmt(r["delay_s"], "g"),
                    _fmt(r["loss"], "g"),
                    _fmt(r.get("max_abs_phi")),
                    _fmt(r.get("centroid_error")),
                    _fmt(r.get("max_rate_error")),
                    f"{_fmt(r.get('neighbour_distance_min'))}..{_fmt(r.get('neighbour_distance_max'))}",
                    _fmt(r.get("min_pair_distance"), ".4f"),
                    f"{_fmt(r.get('link_dropped'))} / {_fmt(r.get('link_received'))}",
                    _fmt(r.get("recorder_gaps")),
                    _fmt(r.get("missed_deadlines")),
                    verdict(r),
                ]
            )
            + " |"
        )
    path.write_text("\n".join(lines) + "\n")


def write_heatmaps(rows: Sequence[Mapping[str, Any]], out_dir: Path, safe_radius: float) -> list[Path]:
    """Heatmaps over (delay, loss) of the figures in :data:`HEATMAPS`, as PNG and PDF.

    Cells without a value (failed runs) are grey and say "failed"; on the min pair
    distance map a breaching cell says "BREACH" and the colour scale is centred on r.
    Returns the paths written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    delays = sorted({float(r["delay_s"]) for r in rows})
    losses = sorted({float(r["loss"]) for r in rows})
    written: list[Path] = []
    for key, label, stem in HEATMAPS:
        grid = np.full((len(delays), len(losses)), np.nan)
        text = [["failed"] * len(losses) for _ in delays]
        for r in rows:
            i, j = delays.index(float(r["delay_s"])), losses.index(float(r["loss"]))
            value = r.get(key)
            if value is not None and math.isfinite(float(value)):
                grid[i, j] = float(value)
                text[i][j] = f"{float(value):.3g}"
                if key == "min_pair_distance" and r.get("breach"):
                    text[i][j] += "\nBREACH"
        fig, ax = plt.subplots(figsize=(1.4 * len(losses) + 2.5, 1.0 * len(delays) + 1.8))
        cmap = plt.get_cmap("viridis" if key == "min_pair_distance" else "magma_r").with_extremes(bad="0.8")
        norm = None
        if key == "min_pair_distance" and np.any(np.isfinite(grid)):
            lo, hi = float(np.nanmin(grid)), float(np.nanmax(grid))
            span = max(abs(lo - safe_radius), abs(hi - safe_radius), 1e-6)
            cmap = plt.get_cmap("RdYlGn").with_extremes(bad="0.8")
            norm = matplotlib.colors.TwoSlopeNorm(safe_radius, safe_radius - span, safe_radius + span)
        elif key != "min_pair_distance" and np.any(np.isfinite(grid)) and np.nanmin(grid) > 0:
            # errors span decades between a converged cell and a broken one
            lo = float(np.nanmin(grid))
            norm = matplotlib.colors.LogNorm(lo, max(float(np.nanmax(grid)), 1.000001 * lo))
        image = ax.imshow(np.ma.masked_invalid(grid), cmap=cmap, norm=norm, origin="lower", aspect="auto")
        for i in range(len(delays)):
            for j in range(len(losses)):
                ax.text(j, i, text[i][j], ha="center", va="center", fontsize=8)
        ax.set_xticks(range(len(losses)), [f"{v:g}" for v in losses])
        ax.set_yticks(range(len(delays)), [f"{v:g}" for v in delays])
        ax.set_xlabel("loss probability per message")
        ax.set_ylabel("link delay [s]")
        title = label + (f" (r = {safe_radius:g})" if key == "min_pair_distance" else "")
        ax.set_title(title, fontsize=10)
        fig.colorbar(image, ax=ax, label=label)
        fig.tight_layout()
        for suffix in ("png", "pdf"):
            path = out_dir / f"{stem}.{suffix}"
            fig.savefig(path, dpi=150)
            written.append(path)
        plt.close(fig)
    return written


def _cell_name(delay_s: float, loss: float) -> str:
    return f"delay{delay_s:g}_loss{loss:g}"


def _read_metrics(run_dir: Path) -> dict[str, Any]:
    try:
        return dict(json.loads((run_dir / "metrics.json").read_text()))
    except (OSError, ValueError):
        return {}


def run_swarm_cell(
    scenario_path: Path,
    cell_dir: Path,
    delay_s: float,
    loss: float,
    *,
    case: str | None,
    duration_s: float | None,
    log_dir: Path,
    run_tag: str,
    extra_args: Sequence[str] = (),
) -> CellResult:
    """One cell with the multi-process swarm: ``cgvf up`` as a child (its own process group,
    killed with the sweep), its output in ``log_dir/<cell>.log``."""
    from swarm.procs import ProcessGroup

    argv = [
        str(Path(sys.executable).with_name("cgvf")), "up", str(scenario_path), "--out", str(cell_dir),
        "--link-delay", repr(delay_s), "--link-loss", repr(loss), "--no-progress", "--exit-zero", *extra_args,
    ]  # fmt: skip
    if case is not None:
        argv += ["--case", case]
    if duration_s is not None:
        argv += ["--duration", repr(duration_s)]
    group = ProcessGroup(log_dir, run_tag)
    name = _cell_name(delay_s, loss)
    started = time.monotonic()
    proc = group.start(name, argv, expected_exit=True)
    try:
        code = proc.popen.wait()
    finally:
        group.stop()
    wall = time.monotonic() - started
    note = ""
    if code != 0:
        lines = [ln for ln in proc.log_path.read_text(errors="replace").splitlines() if "cgvf up:" in ln]
        note = lines[-1].strip() if lines else f"see {proc.log_path}"
    status = "completed" if code == 0 else f"exit {code}"
    return CellResult(delay_s, loss, status, _read_metrics(cell_dir), wall, note)


def run_sim_cell(
    scenario: Any, cell_dir: Path, delay_s: float, loss: float, *, duration_s: float | None
) -> CellResult:
    """One cell with the networked simulator (``lab.netsim.simulate_networked``): the same
    integrator, sampling, delay and loss as the agents, in this process; written and reported
    like any run directory."""
    from swarm.rundir import write_run

    from .netsim import simulate_networked
    from .report import make_report

    started = time.monotonic()
    try:
        arrays, raw = simulate_networked(scenario, delay_s=delay_s, loss=loss, duration_s=duration_s)
    except Exception as exc:  # a diverging cell is a result of the sweep, not a crash of it
        wall = time.monotonic() - started
        return CellResult(delay_s, loss, "failed", {}, wall, f"{type(exc).__name__}: {exc}")
    # The same names as the swarm recorder's "links" section, plus the raw counters.
    links = {
        "received": raw.get("received"),
        "dropped": int(raw.get("dropped_loss", 0)) + int(raw.get("dropped_burst", 0)),
        "delayed": raw.get("delayed"),
        **raw,
    }
    write_run(cell_dir, scenario, arrays, {"source": "netsim", "links": links})
    metrics = make_report(cell_dir)
    return CellResult(delay_s, loss, "completed", metrics, time.monotonic() - started)


@dataclass(frozen=True)
class SweepConfig:
    """A sweep as asked on the command line."""

    scenario_path: Path
    out_dir: Path
    delays_s: tuple[float, ...]
    losses: tuple[float, ...]
    engine: str = "swarm"
    case: str | None = None
    duration_s: float | None = None


def run_sweep(
    cfg: SweepConfig,
    run_cell: Callable[[float, float, Path], CellResult] | None = None,
    progress: Any = None,
) -> list[dict[str, Any]]:
    """Run every cell (delays x losses, sequentially), write CSV, Markdown and heatmaps.

    ``run_cell(delay_s, loss, cell_dir)`` defaults to the configured engine; tests may pass
    their own. Returns the CSV rows.
    """
    from swarm.scenario import load_scenario

    from .progress import ProgressLine

    overrides = {} if cfg.duration_s is None else {"run.duration_s": cfg.duration_s}
    if cfg.duration_s is not None:
        window = load_scenario(cfg.scenario_path, case=cfg.case).run.metrics_window_s
        if cfg.duration_s < window:
            overrides["run.metrics_window_s"] = cfg.duration_s
    scenario = load_scenario(cfg.scenario_path, case=cfg.case, overrides=overrides)
    out = cfg.out_dir.resolve()
    (out / "cells").mkdir(parents=True, exist_ok=True)
    if run_cell is None:
        if cfg.engine == "sim":

            def run_cell(d: float, p: float, cell_dir: Path) -> CellResult:
                return run_sim_cell(scenario, cell_dir, d, p, duration_s=cfg.duration_s)

        else:

            def run_cell(d: float, p: float, cell_dir: Path) -> CellResult:
                return run_swarm_cell(
                    cfg.scenario_path, cell_dir, d, p, case=cfg.case, duration_s=cfg.duration_s,
                    log_dir=out / "logs", run_tag=str(out),
                )  # fmt: skip

    line = progress if progress is not None else ProgressLine(log_interval_s=0.0)
    cells = [(d, p) for d in cfg.delays_s for p in cfg.losses]
    rows: list[dict[str, Any]] = []
    started = time.monotonic()
    for index, (d, p) in enumerate(cells):
        bar = "#" * index + "." * (len(cells) - index)
        line.update(
            f"sweep [{bar}] cell {index + 1}/{len(cells)}: delay {d:g} s, loss {p:g} "
            f"({time.monotonic() - started:.0f} s)"
        )
        result = run_cell(d, p, out / "cells" / _cell_name(d, p))
        rows.append(cell_row(result, scenario.law.safe_radius))
        # Partial results survive an interrupted sweep.
        write_csv(rows, out / "sweep.csv")
    line.finish(f"sweep [{'#' * len(cells)}] {len(cells)} cells in {time.monotonic() - started:.0f} s")
    write_markdown(
        rows, out / "sweep.md", scenario_name=scenario.name, safe_radius=scenario.law.safe_radius,
        engine=cfg.engine, duration_s=scenario.run.duration_s,
    )  # fmt: skip
    write_heatmaps(rows, out, scenario.law.safe_radius)
    return rows


def _run_from_args(args: argparse.Namespace) -> int:
    try:
        cfg = SweepConfig(
            scenario_path=args.scenario,
            out_dir=args.out,
            delays_s=tuple(parse_grid(args.delay, "--delay")),
            losses=tuple(parse_grid(args.loss, "--loss", upper=1.0)),
            engine=args.engine,
            case=args.case,
            duration_s=args.duration,
        )
    except SweepError as exc:
        print(f"cgvf sweep: {exc}", file=sys.stderr)
        return 2
    try:
        rows = run_sweep(cfg)
    except KeyboardInterrupt:
        print("\ncgvf sweep: interrupted; partial results in sweep.csv", file=sys.stderr)
        return 130
    print((cfg.out_dir / "sweep.md").read_text())
    return 0 if all(r["status"] == "completed" for r in rows) else 1


def register(subparsers: Any) -> None:
    """Add ``cgvf sweep`` to the ``cgvf`` command line."""
    parser = subparsers.add_parser(
        "sweep", help="sweep link delay and loss, one run per cell", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("scenario", type=Path, help="scenario TOML")
    parser.add_argument("--delay", default="0,0.05,0.1,0.2", help="link delays [s], comma-separated")
    parser.add_argument("--loss", default="0,0.1,0.3", help="loss probabilities, comma-separated")
    parser.add_argument("--out", type=Path, required=True, help="sweep directory to write")
    parser.add_argument("--engine", choices=("swarm", "sim"), default="swarm")
    parser.add_argument("--case", default=None, help="case of the scenario")
    parser.add_argument("--duration", type=float, default=None, help="run length per cell [s]")
    parser.set_defaults(func=_run_from_args)
