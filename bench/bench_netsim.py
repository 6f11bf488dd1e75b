"""Networked simulator benchmark: one ``cgvf sweep --engine sim`` cell of the paper's case with the
agent-object engine (``simulate_networked_reference``) and the dense engine (``simulate_networked``)
side by side in one run, interleaved so machine load hits both alike, their results compared; then
a small sweep's wall time with one worker and with every core.

Run: ``python -m bench.bench_netsim [--duration S] [--repeats K] [--sweep-runs N]``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from lab.netsim import simulate_networked, simulate_networked_reference
from swarm.scenario import load_scenario

PAPER = Path(__file__).resolve().parents[1] / "scenarios" / "paper-torus.toml"


def one_cell(duration_s: float, repeats: int, delay_s: float, loss: float) -> None:
    scenario = load_scenario(PAPER, case="case1")
    walls: dict[str, list[float]] = {"reference": [], "dense": []}
    results = {}
    for _ in range(repeats):
        for name, engine in (("reference", simulate_networked_reference), ("dense", simulate_networked)):
            started = time.perf_counter()
            results[name] = engine(scenario, delay_s=delay_s, loss=loss, duration_s=duration_s)
            walls[name].append(time.perf_counter() - started)
    ref, dense = results["reference"][0], results["dense"][0]
    gap = max(float(np.max(np.abs(ref[k] - dense[k]))) for k in ("x", "omega", "omega_rate"))
    same_links = results["reference"][1] == results["dense"][1]
    best = {k: min(v) for k, v in walls.items()}
    print(f"paper case1, {duration_s:g} s simulated, delay {delay_s:g} s / loss {loss:g}, best of {repeats} "
          f"(cpu count {os.cpu_count()}, load average {os.getloadavg()[0]:.1f} at the end):")
    for name in ("reference", "dense"):
        print(f"  {name:>9}: {best[name]:6.2f} s  (all: {', '.join(f'{w:.2f}' for w in walls[name])})")
    print(f"  speed-up {best['reference'] / best['dense']:.1f}x; max |difference| of x, omega, omega_rate "
          f"{gap:.1e}; link counters equal: {same_links}")


def sweep_wall(runs: int, duration_s: float) -> None:
    from lab.progress import ProgressLine
    from lab.sweep import SweepConfig, run_sweep

    cores = os.cpu_count() or 1
    delays = tuple(0.05 * i for i in range(runs))
    for jobs in sorted({1, cores}):
        out = Path(tempfile.mkdtemp(prefix="bench_netsim_"))
        try:
            cfg = SweepConfig(PAPER, out, delays, (0.1,), engines=("sim",), case="case1",
                              duration_s=duration_s, jobs=jobs)  # fmt: skip
            started = time.perf_counter()
            run_sweep(cfg, progress=ProgressLine(open(os.devnull, "w"), log_interval_s=60.0))
            wall = time.perf_counter() - started
        finally:
            shutil.rmtree(out, ignore_errors=True)
        print(f"  sweep of {runs} cells x {duration_s:g} s, --jobs {jobs}: {wall:.1f} s "
              f"({wall / runs:.2f} s per cell, report and figures included)")


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="simulated seconds per cell")
    parser.add_argument("--repeats", type=int, default=2, help="runs of each engine (best is reported)")
    parser.add_argument("--sweep-runs", type=int, default=4, help="cells of the sweep part (0: skip it)")
    args = parser.parse_args(argv)
    print("== Networked simulator: one sweep cell, agent-object engine vs dense engine")
    one_cell(args.duration, args.repeats, 0.1, 0.2)
    if args.sweep_runs:
        print("\n== A sweep with the dense engine: one worker vs every core")
        sweep_wall(args.sweep_runs, args.duration)


if __name__ == "__main__":
    main()
