"""Scale: N = 22, 50, 100 agent processes at 50 Hz on this machine, through ``cgvf up``.

Per N, one whole run of the paper's torus (more robots get a proportionally wider initial
Omega spread so Assumption 2 can hold). Measured:

- control steps done: the ticks each agent reports on exit, summed, / (N * rate * duration);
- missed control deadlines: the agents' own counter (their latest Diagnostics), as a fraction
  of the control steps N * rate * duration;
- CPU [% of one core] and RSS [MiB] per agent, from /proc/<pid>/stat and /status, sampled
  over the middle of the run (after start-up, before shutdown);
- delivery latency of RobotState (publish -> recorder receive, one clock), p50 and p99;
- whether the three objectives are met (``cgvf report`` on the recorded run).

Run: ``.venv/bin/python -m bench.bench_scale [--sizes 22,50,100] [--duration 30]``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "scenarios" / "paper-torus.toml"
CGVF = Path(sys.executable).with_name("cgvf")
TICKS_S = os.sysconf("SC_CLK_TCK")


def scenario_for(n: int, duration_s: float, directory: Path) -> Path:
    """The paper's case with n robots; the Omega spread grows as sqrt(n / 22) to keep the density."""
    text = PAPER.read_text().split("[cases.")[0]
    spread = 2.0 * (n / 22) ** 0.5
    text = re.sub(r"count = \d+", f"count = {n}", text)
    text = re.sub(r"omega_spread_rad = [0-9.]+", f"omega_spread_rad = {spread:.3f}", text)
    text = re.sub(r"duration_s = [0-9.]+", f"duration_s = {duration_s}", text)
    path = directory / f"scale-{n}.toml"
    path.write_text(text + f'\n[swarm]\nid = "scale{n}"\ncontrol_rate_hz = 50.0\npublish_rate_hz = 50.0\n')
    return path


def cpu_s(pid: int) -> float | None:
    """utime + stime of a process [s], or None when it is gone."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat[stat.rfind(")") + 2 :].split()
    return (int(fields[11]) + int(fields[12])) / TICKS_S


def machine_busy_s() -> tuple[float, float]:
    """(busy, total) CPU seconds of the whole machine since boot, from /proc/stat."""
    values = [int(v) for v in Path("/proc/stat").read_text().splitlines()[0].split()[1:]]
    idle = values[3] + values[4]
    return (sum(values) - idle) / TICKS_S, sum(values) / TICKS_S


def rss_mib(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def measure(n: int, duration_s: float, work: Path) -> dict[str, Any]:
    """One ``cgvf up`` with n agents; returns the row of the table."""
    out = work / f"run-{n}"
    scenario = scenario_for(n, duration_s, work)
    log = (work / f"up-{n}.log").open("w")
    started = time.monotonic()
    proc = subprocess.Popen(
        [str(CGVF), "up", str(scenario), "--out", str(out), "--no-progress"],
        stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while not (out / "launch.json").exists() and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.2)
        if not (out / "launch.json").exists():
            proc.wait(60)
            log.flush()
            tail = (work / f"up-{n}.log").read_text(errors="replace").strip().splitlines()[-3:]
            raise RuntimeError(f"N = {n}: cgvf up exited {proc.returncode} before starting: {tail}")
        launch = json.loads((out / "launch.json").read_text())
        agents = {k: v for k, v in launch["pids"].items() if k.startswith("agent-")}
        infra = {k: v for k, v in launch["pids"].items() if not k.startswith("agent-")}
        infra["launcher"] = proc.pid
        epoch = launch["epoch_s"]
        # Sample the middle of the run: after start-up and the first transient, before the end.
        t0, t1 = 0.25 * duration_s, 0.85 * duration_s
        while time.time() - epoch < t0 and proc.poll() is None:
            time.sleep(0.1)
        cpu0 = {k: cpu_s(p) for k, p in {**agents, **infra}.items()}
        machine0 = machine_busy_s()
        wall0 = time.monotonic()
        while time.time() - epoch < t1 and proc.poll() is None:
            time.sleep(0.1)
        cpu1 = {k: cpu_s(p) for k, p in {**agents, **infra}.items()}
        machine1 = machine_busy_s()
        wall = time.monotonic() - wall0
        rss = [r for r in (rss_mib(p) for p in agents.values()) if r is not None]
        code = proc.wait(timeout=duration_s + 300)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, 2)
            proc.wait(60)
        log.close()
    cpu = [
        100.0 * (cpu1[k] - cpu0[k]) / wall
        for k in agents
        if cpu0.get(k) is not None and cpu1.get(k) is not None
    ]
    infra_cpu = {
        k: 100.0 * (cpu1[k] - cpu0[k]) / wall
        for k in infra
        if cpu0.get(k) is not None and cpu1.get(k) is not None
    }
    busy = 100.0 * (machine1[0] - machine0[0]) / (machine1[1] - machine0[1])
    metrics = json.loads((out / "metrics.json").read_text()) if (out / "metrics.json").exists() else {}
    links = metrics.get("links", {})
    recorder = metrics.get("recorder", {})
    steps = n * 50.0 * duration_s
    ticks = [_ticks_done(log) for log in (out / "logs").glob("agent-*.log")]
    complete = bool(ticks) and None not in ticks
    ticks_pct = 100.0 * sum(t for t in ticks if t is not None) / steps if complete else None
    latency = recorder.get("robot_state_latency_s", {})
    objectives = [metrics.get(k, {}).get("ok") for k in ("surface_convergence", "surface_maneuvering",
                                                         "ordering_flexible")]  # fmt: skip
    return {
        "n": n,
        "exit": code,
        "wall_s": time.monotonic() - started,
        "ticks_pct": ticks_pct,
        "missed": links.get("missed_deadlines"),
        "missed_pct": None if "missed_deadlines" not in links else 100.0 * links["missed_deadlines"] / steps,
        "cpu_pct_mean": sum(cpu) / len(cpu) if cpu else None,
        "cpu_pct_max": max(cpu) if cpu else None,
        "rss_mib_mean": sum(rss) / len(rss) if rss else None,
        "agents_cpu_total_pct": sum(cpu),
        "infra_cpu_pct": infra_cpu,
        "machine_busy_pct": busy,
        "latency_p50_ms": None if "p50" not in latency else 1e3 * latency["p50"],
        "latency_p99_ms": None if "p99" not in latency else 1e3 * latency["p99"],
        "gaps": recorder.get("gaps_total"),
        "objectives": objectives,
        "min_pair": metrics.get("ordering_flexible", {}).get("min_pair_distance_all_time"),
    }


def _ticks_done(log: Path) -> int | None:
    """Control steps an agent completed, from its closing log line ("robot 3 done: 812 ticks")."""
    found = re.findall(r"done: (\d+) ticks", log.read_text(errors="replace"))
    return int(found[-1]) if found else None


def _f(value: Any, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def table(rows: Sequence[dict[str, Any]], duration_s: float) -> str:
    lines = [
        "| N agents | exit | control steps done | missed deadlines | CPU per agent mean / max [% core] | "
        "RSS per agent [MiB] | RobotState latency p50 / p99 [ms] | recorder gaps | min pair [rad] | "
        "objectives met |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        names = ("surface", "maneuvering", "ordering")
        met_names = [name for name, ok in zip(names, r["objectives"], strict=True) if ok]
        met = "all three" if len(met_names) == 3 else ", ".join(met_names) or "none"
        lines.append(
            f"| {r['n']} | {r['exit']} | {_f(r['ticks_pct'], '.1f')} % | "
            f"{_f(r['missed'], 'd')} ({_f(r['missed_pct'], '.2f')} %) | "
            f"{_f(r['cpu_pct_mean'], '.1f')} / {_f(r['cpu_pct_max'], '.1f')} | "
            f"{_f(r['rss_mib_mean'], '.0f')} | "
            f"{_f(r['latency_p50_ms'], '.1f')} / {_f(r['latency_p99_ms'], '.1f')} | {_f(r['gaps'], 'd')} | "
            f"{_f(r['min_pair'], '.3f')} | {met} |"
        )
    note = f"(each run {duration_s:g} s of swarm time at 50 Hz, {os.cpu_count()} cores)"
    return "\n".join(lines) + "\n\n" + note


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="bench_scale", description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="22,50,100")
    parser.add_argument("--duration", type=float, default=30.0)
    parser.add_argument("--keep", type=Path, default=None, help="keep the runs (logs, run dirs) here")
    args = parser.parse_args([] if argv is None else argv)
    rows = []
    with tempfile.TemporaryDirectory(prefix="cgvf-scale-") as tmp:
        work = args.keep or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        for n in (int(s) for s in args.sizes.split(",")):
            print(f"bench_scale: N = {n} ...", flush=True)
            rows.append(measure(n, args.duration, work))
            print(table(rows[-1:], args.duration).splitlines()[2], flush=True)
    print(table(rows, args.duration))
    for r in rows:
        infra = ", ".join(f"{k} {v:.0f}" for k, v in sorted(r["infra_cpu_pct"].items()))
        print(
            f"N = {r['n']}: agents together {r['agents_cpu_total_pct']:.0f} % of one core; {infra} "
            f"(% of one core); machine busy {r['machine_busy_pct']:.0f} % of all cores "
            f"(other work on the machine included)"
        )


if __name__ == "__main__":
    main(sys.argv[1:])
