"""Scale: N agents against the floor, N = 22 and 50 at 50 Hz, N = 100 at 20 Hz, on this machine.

Per row, one after the other with the same router settings:

- **floor**: ``cgvf router`` + N ``bench/skeleton.py`` processes (an agent's Zenoh traffic, keys,
  rates, sizes and RingChannel draining, no law) + one skeleton as the target;
- **floor-hearK** (``--hear K``): the same, each skeleton subscribed to K neighbours only: what
  a fan-in cut to the neighbourhood would leave;
- **agent**: one whole ``cgvf up`` run of the paper's torus (more robots get a proportionally
  wider initial Omega spread so Assumption 2 can hold);
- **agent-all**: the same with ``[swarm] neighbourhood_cell_rad = 0`` (every agent hears every
  state, as before the cells; "samples in /s" is what each agent's transport delivered);
- **cellsK** (e.g. ``cells2``, ``cells0.5``): the agent with ``neighbourhood_cell_rad`` = K x the
  sensing radius R (``cells2`` is L = 2 R, a 3 x 3 block; a smaller side hears a wider block);
- **agent+VAR=VALUE** (e.g. ``agent+MALLOC_ARENA_MAX=2``): the agent with that variable in the
  launcher's (and so every child's) environment;
- **before** (``--before DIR``): the same ``cgvf up`` with ``PYTHONPATH=DIR``, a git worktree of
  an earlier commit, so that before and after are measured in one run;
- each ``--zenoh-runtime LABEL=RON`` repeats the floor and the agent with ``ZENOH_RUNTIME=RON``
  in the children's environment (``env`` for "none": Zenoh's defaults);
- ``--beside K`` runs every variant twice, on the machine as it is and beside K CPU-bound
  processes at niceness 19 (the variant's name says ``beside K``): on a virtual machine a CPU
  with nothing to run halts, and each wake-up from the halt is billed to the thread it wakes
  (``bench/bench_wake.py``), so a process that wakes 50 times a second reads more CPU on an idle
  machine than it takes from a busy one. Niceness 19 gives the busy processes a share of about
  1/70 against a process of niceness 0 when both want the CPU; "machine busy" includes them.

Measured:

- control steps done: the ticks each agent reports on exit, summed, / (N * rate * duration);
- missed control deadlines: the agents' own counter (their latest Diagnostics), as a fraction
  of the control steps N * rate * duration;
- CPU [% of one core] and RSS [MiB] per agent, from /proc/<pid>/stat and /status, sampled
  over the middle of the run (after start-up, before shutdown); RssAnon (the process's own
  memory, without the shared libraries' pages), Pss (/proc/<pid>/smaps_rollup: each shared page
  divided among the processes that map it, so N agents' Pss add up to the memory they take) and
  the CPU of each thread of one robot
  (/proc/<pid>/task/*/stat: the main thread, Zenoh's app-0 and tx-0, ...) printed per row;
- delivery latency of RobotState (publish -> recorder receive, one clock), p50 and p99;
- whether the three objectives are met (``cgvf report`` on the recorded run).

A row is ``N@rate_hz`` (the paper's torus made for N, above) or a scenario file
(``scenarios/scale-100.toml``: its robots, rates and duration, unless ``--duration`` is given);
agent rows also give start-up: launch -> epoch (the start barrier met, ``swarm.barrier``) and
launch -> ready of the last process, from ``cgvf up``'s closing barrier line.

Run: ``.venv/bin/python -m bench.bench_scale [--rows 22@50,50@50,100@20] [--duration 30]
[--before /tmp/before] [--hear 4] [--zenoh-runtime one=(rx: (worker_threads: 1))]``, or
``--rows scenarios/scale-50.toml,scenarios/scale-100.toml --variants agent``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from functools import partial
from pathlib import Path
from typing import Any

from swarm.zenoh_session import child_environment

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "scenarios" / "paper-torus.toml"
CGVF = Path(sys.executable).with_name("cgvf")
PYTHON = sys.executable
TICKS_S = os.sysconf("SC_CLK_TCK")


def scenario_for(n: int, duration_s: float, directory: Path, rate_hz: float = 50.0,
                 cell_rad: float | None = None) -> Path:
    """The paper's case with n robots; the Omega spread grows as sqrt(n / 22) to keep the density.
    ``cell_rad``: ``[swarm] neighbourhood_cell_rad`` (None: the default; 0: all-to-all)."""
    text = PAPER.read_text().split("[cases.")[0]
    spread = 2.0 * (n / 22) ** 0.5
    text = re.sub(r"count = \d+", f"count = {n}", text)
    text = re.sub(r"omega_spread_rad = [0-9.]+", f"omega_spread_rad = {spread:.3f}", text)
    text = re.sub(r"duration_s = [0-9.]+", f"duration_s = {duration_s}", text)
    cells = "" if cell_rad is None else f"neighbourhood_cell_rad = {cell_rad}\n"
    path = directory / f"scale-{n}-{rate_hz:g}hz{'' if cell_rad is None else f'-cells{cell_rad:g}'}.toml"
    path.write_text(
        text + f'\n[swarm]\nid = "scale{n}"\ncontrol_rate_hz = {rate_hz}\npublish_rate_hz = {rate_hz}\n'
        + cells
    )
    return path


def with_setting(scenario: Path, setting: str, directory: Path) -> Path:
    """A copy of ``scenario`` with one dotted key set, ``swarm.tick_phase=random`` (the value read
    as TOML, else as a string)."""
    import tomllib

    import tomli_w

    dotted, _, text = setting.partition("=")
    try:
        value = tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        value = text
    data = tomllib.loads(scenario.read_text())
    table = data
    *parents, leaf = dotted.split(".")
    for name in parents:
        table = table.setdefault(name, {})
    table[leaf] = value
    path = directory / f"{scenario.stem}-{re.sub(r'[^A-Za-z0-9.-]+', '_', setting)}.toml"
    path.write_text(tomli_w.dumps(data))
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


def rss_mib(pid: int, field: str = "VmRSS") -> float | None:
    """A process's resident memory [MiB]: ``VmRSS`` (all of it), or ``RssAnon`` (its own heap and
    stacks; the rest, ``RssFile``, is mostly shared libraries whose pages every process shares)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(f"{field}:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def pss_mib(pid: int) -> float | None:
    """A process's proportional set size [MiB] (``Pss`` of /proc/<pid>/smaps_rollup): its own pages
    plus each shared page divided by the number of processes mapping it."""
    try:
        for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
            if line.startswith("Pss:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def thread_cpu_s(pid: int) -> dict[str, float]:
    """utime + stime per thread of a process [s], by thread name (``name#tid`` when names repeat)."""
    out: dict[str, float] = {}
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            stat = (task / "stat").read_text()
        except OSError:
            continue
        name = stat[stat.find("(") + 1 : stat.rfind(")")]
        fields = stat[stat.rfind(")") + 2 :].split()
        key = name if name not in out else f"{name}#{task.name}"
        out[key] = (int(fields[11]) + int(fields[12])) / TICKS_S
    return out


def _sample(pids: dict[str, int], t_from: float, t_to: float, epoch: float, alive: Any) -> dict[str, Any]:
    """CPU [% of a core] per process between swarm times t_from and t_to, RSS [MiB] at t_to; and
    per thread of the first robot (``agent-5`` when there is one, else the first listed)."""
    while time.time() - epoch < t_from and alive():
        time.sleep(0.1)
    watched = "agent-5" if "agent-5" in pids else next(iter(pids))
    threads0 = thread_cpu_s(pids[watched])
    cpu0 = {k: cpu_s(p) for k, p in pids.items()}
    machine0 = machine_busy_s()
    wall0 = time.monotonic()
    while time.time() - epoch < t_to and alive():
        time.sleep(0.1)
    cpu1 = {k: cpu_s(p) for k, p in pids.items()}
    threads1 = thread_cpu_s(pids[watched])
    machine1 = machine_busy_s()
    wall = time.monotonic() - wall0
    rss = {k: rss_mib(p) for k, p in pids.items()}
    anon = {k: rss_mib(p, "RssAnon") for k, p in pids.items()}
    pss = {k: pss_mib(p) for k, p in pids.items()}
    cpu = {
        k: 100.0 * (cpu1[k] - cpu0[k]) / wall  # type: ignore[operator]
        for k in pids
        if cpu0.get(k) is not None and cpu1.get(k) is not None and wall > 0
    }
    busy = 100.0 * (machine1[0] - machine0[0]) / max(machine1[1] - machine0[1], 1e-9)
    threads = {k: 100.0 * (v - threads0.get(k, 0.0)) / wall for k, v in threads1.items() if wall > 0}
    return {"cpu": cpu, "rss": rss, "anon": anon, "pss": pss, "busy": busy, "threads": threads}


def _summary(robots: Sequence[str], sample: dict[str, Any]) -> dict[str, Any]:
    cpu = [sample["cpu"][k] for k in robots if k in sample["cpu"]]
    rss = [r for r in (sample["rss"].get(k) for k in robots) if r is not None]
    anon = [r for r in (sample["anon"].get(k) for k in robots) if r is not None]
    pss = [r for r in (sample["pss"].get(k) for k in robots) if r is not None]
    infra = {k: v for k, v in sample["cpu"].items() if k not in robots}
    return {
        "cpu_pct_mean": sum(cpu) / len(cpu) if cpu else None,
        "cpu_pct_max": max(cpu) if cpu else None,
        "rss_mib_mean": sum(rss) / len(rss) if rss else None,
        "rss_anon_mib_mean": sum(anon) / len(anon) if anon else None,
        "pss_mib_mean": sum(pss) / len(pss) if pss else None,
        "robots_cpu_total_pct": sum(cpu),
        "infra_cpu_pct": infra,
        "machine_busy_pct": sample["busy"],
        "threads_pct": {k: round(v, 2) for k, v in sorted(sample["threads"].items(), key=lambda kv: -kv[1])},
    }


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _wait_port(port: int, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return True
        except OSError:
            time.sleep(0.1)
    return False


def measure_floor(
    n: int, rate_hz: float, duration_s: float, work: Path, env: dict[str, str], hear: int | None = None,
    session: Sequence[str] = (), publish_hz: float | None = None, skeleton_args: Sequence[str] = (),
) -> dict[str, Any]:
    """Router + n skeletons + a target skeleton; the floor's row. ``session``: PATH=JSON5 settings
    of the skeletons' Zenoh sessions (``bench/skeleton.py --zenoh-json``); ``publish_hz``: the
    state's rate (None: the control rate), a scenario row's ``publish_rate_hz``, so that the floor
    hears what the agents hear; ``skeleton_args``: more arguments of every robot's skeleton
    (``bench/skeleton.py``, e.g. ``--phase 0``)."""
    publish_hz = rate_hz if publish_hz is None else publish_hz
    label = f"floor-{n}-{rate_hz:g}-{publish_hz:g}" + ("" if hear is None else f"-hear{hear}")
    label += "-".join(["", *session, *skeleton_args])
    label = re.sub(r"[^A-Za-z0-9.-]+", "_", f"{label}-{env.get('ZENOH_RUNTIME', 'default')}")
    logs = work / label
    logs.mkdir(parents=True, exist_ok=True)
    port = _free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    procs: dict[str, subprocess.Popen[bytes]] = {}

    # as the launcher: the router in this environment, the swarm's processes with child_environment
    skeleton_env = child_environment(env)

    def start(name: str, argv: list[str]) -> None:
        with (logs / f"{name}.log").open("wb") as log:
            child = env if name == "router" else skeleton_env
            procs[name] = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
                                           env=child, cwd=ROOT)  # fmt: skip

    started = time.monotonic()
    try:
        start("router", [str(CGVF), "router", "--listen", endpoint])
        if not _wait_port(port, 20.0):
            raise RuntimeError(f"{label}: the router did not come up")
        epoch = time.time() + 3.0 + 0.1 * n  # every skeleton is up before t = 0
        common = ["--connect", endpoint, "--count", str(n), "--epoch", repr(epoch),
                  *(f"--zenoh-json={setting}" for setting in session),
                  "--duration", str(duration_s), "--control-rate", str(rate_hz),
                  "--publish-rate", str(publish_hz)]  # fmt: skip
        start("target", [PYTHON, "-m", "bench.skeleton", "--role", "target", *common])
        for i in range(n):
            extra = ([] if hear is None else ["--hear", str(hear)]) + list(skeleton_args)
            start(f"agent-{i}", [PYTHON, "-m", "bench.skeleton", "--id", str(i), *common, *extra])
        robots = [f"agent-{i}" for i in range(n)]
        sample = _sample({k: p.pid for k, p in procs.items()}, 0.25 * duration_s, 0.85 * duration_s, epoch,
                         lambda: all(procs[k].poll() is None for k in robots))  # fmt: skip
        for name in ["target", *robots]:
            try:
                procs[name].wait(timeout=max(10.0, epoch + duration_s + 30 - time.time()))
            except subprocess.TimeoutExpired:
                os.killpg(procs[name].pid, 2)
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                os.killpg(proc.pid, 2)
        for proc in procs.values():
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, 9)
    results = []
    for name in robots:
        lines = (logs / f"{name}.log").read_text(errors="replace").strip().splitlines()
        try:
            results.append(json.loads(lines[-1]))
        except (IndexError, json.JSONDecodeError):
            results.append(None)
    done = [r for r in results if r is not None]
    steps = n * rate_hz * duration_s
    missed = sum(r["missed"] for r in done) if len(done) == n else None
    received = [r["received"] for r in done]
    return {
        "variant": ("floor" if hear is None else f"floor-hear{hear}")
        + "".join(f" {s}" for s in (*session, *skeleton_args)),
        "n": n,
        "rate_hz": rate_hz,
        "exit": sum(1 for name in robots if procs[name].returncode != 0),
        "wall_s": time.monotonic() - started,
        "ticks_pct": 100.0 * sum(r["ticks"] for r in done) / steps if len(done) == n else None,
        "missed": missed,
        "missed_pct": None if missed is None else 100.0 * missed / steps,
        "received_per_s": sum(received) / len(received) / duration_s if received else None,
        **_summary(robots, sample),
        "objectives": [None, None, None],
        "min_pair": None,
        "epoch_after_launch_s": None,
        "all_ready_after_launch_s": None,
    }


def measure(n: int, rate_hz: float, duration_s: float, work: Path, env: dict[str, str],
            variant: str = "agent", scenario: Path | None = None,
            cell_rad: float | None = None) -> dict[str, Any]:  # fmt: skip
    """One ``cgvf up`` with n agents (of ``scenario``, else the paper's made for n, with
    ``cell_rad`` as its ``neighbourhood_cell_rad``); the table's row."""
    label = f"{variant}-{n}-{rate_hz:g}-{env.get('ZENOH_RUNTIME', 'default')}"
    label = re.sub(r"[^A-Za-z0-9.-]+", "_", label)
    repeat = 1
    while (work / f"run-{label}").exists():  # a variant run twice: a run directory of its own, since
        repeat += 1  # cgvf up into an old one appends to its record (a restarted recorder's resume)
        label = re.sub(r"(-r\d+)?$", f"-r{repeat}", label, count=1)
    out = work / f"run-{label}"
    duration = ["--duration", str(duration_s)]
    if scenario is None:
        if variant == "agent-all":
            cell_rad = 0.0
        scenario = scenario_for(n, duration_s, work, rate_hz, cell_rad)
        duration = []
    log_path = work / f"up-{label}.log"
    log = log_path.open("w")
    started = time.monotonic()
    launched_s = time.time()
    proc = subprocess.Popen(
        [str(CGVF), "up", str(scenario), "--out", str(out), "--no-progress", *duration],
        stdout=log, stderr=subprocess.STDOUT, start_new_session=True, env=env,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 60 + 3.0 * n  # the launcher's own barrier timeout is 2 s per process
        while not (out / "launch.json").exists() and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.2)
        if not (out / "launch.json").exists():
            proc.wait(60)
            log.flush()
            tail = log_path.read_text(errors="replace").strip().splitlines()[-3:]
            raise RuntimeError(f"N = {n}: cgvf up exited {proc.returncode} before starting: {tail}")
        launch = json.loads((out / "launch.json").read_text())
        # epoch_s is null until the start barrier has fixed it; launch.json is rewritten then
        while launch.get("epoch_s") is None and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.2)
            launch = json.loads((out / "launch.json").read_text())
        if launch.get("epoch_s") is None:
            raise RuntimeError(f"N = {n}: cgvf up gave no epoch (start barrier) in time")
        pids = dict(launch["pids"])
        pids["launcher"] = proc.pid
        robots = [k for k in pids if k.startswith("agent-")]
        # Sample the middle of the run: after start-up and the first transient, before the end.
        sample = _sample(pids, 0.25 * duration_s, 0.85 * duration_s, launch["epoch_s"],
                         lambda: proc.poll() is None)  # fmt: skip
        code = proc.wait(timeout=duration_s + 300)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, 2)
            proc.wait(60)
        log.close()
    metrics = json.loads((out / "metrics.json").read_text()) if (out / "metrics.json").exists() else {}
    links = metrics.get("links", {})
    steps = n * rate_hz * duration_s
    ticks = [_ticks_done(p) for p in (out / "logs").glob("agent-*.log")]
    complete = bool(ticks) and None not in ticks
    heard = [_states_heard(p) for p in (out / "logs").glob("agent-*.log")]
    received = sum(h for h in heard if h is not None) / len(heard) / duration_s if heard else None
    objectives = [metrics.get(k, {}).get("ok") for k in ("surface_convergence", "surface_maneuvering",
                                                         "ordering_flexible")]  # fmt: skip
    up_log = log_path.read_text(errors="replace")
    ready_line = r"launch -> ready: first [0-9.]+ s, half [0-9.]+ s, (?:all \d+|\d+ of \d+) ([0-9.]+) s"
    all_ready = re.findall(ready_line, up_log)
    return {
        "variant": variant,
        "n": n,
        "rate_hz": rate_hz,
        "exit": code,
        "epoch_after_launch_s": launch["epoch_s"] - launched_s,
        "all_ready_after_launch_s": float(all_ready[-1]) if all_ready else None,
        "judged": metrics.get("recorder", {}).get("judged"),
        "recorder_error": metrics.get("recorder_error"),
        "wall_s": time.monotonic() - started,
        "ticks_pct": 100.0 * sum(t for t in ticks if t is not None) / steps if complete else None,
        "missed": links.get("missed_deadlines"),
        "missed_pct": None if "missed_deadlines" not in links else 100.0 * links["missed_deadlines"] / steps,
        "received_per_s": received,
        **_summary(robots, sample),
        "objectives": objectives,
        "min_pair": metrics.get("ordering_flexible", {}).get("min_pair_distance_all_time"),
    }


def _sensing_radius() -> float:
    from swarm.scenario import load_scenario

    return load_scenario(PAPER).law.sensing_radius


def _states_heard(log: Path) -> int | None:
    """RobotState samples an agent's transport delivered ("robot 3 heard 5120 RobotState samples")."""
    found = re.findall(r"heard (\d+) RobotState samples", log.read_text(errors="replace"))
    return int(found[-1]) if found else None


def _ticks_done(log: Path) -> int | None:
    """Control steps an agent completed, from its closing log line ("robot 3 done: 812 ticks")."""
    found = re.findall(r"done: (\d+) ticks", log.read_text(errors="replace"))
    return int(found[-1]) if found else None


def _f(value: Any, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def table(rows: Sequence[dict[str, Any]]) -> str:
    lines = [
        "| N @ rate | variant | runtime | exit | steps done | missed deadlines | CPU per robot mean / max "
        "[% core] | x floor | RSS [MiB] | samples in /s | router [% core] | machine busy | min pair [rad] | "
        "objectives met | launch -> all ready / epoch [s] |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    def beside(variant: str) -> str:  # " beside K", or "": a row's ratio is to the floor run as it was
        return variant[variant.index(" beside "):] if " beside " in variant else ""

    floors = {
        (r["n"], r["rate_hz"], r["runtime"], beside(r["variant"])): r["cpu_pct_mean"]
        for r in rows if r["variant"].split(" beside ")[0] == "floor"
    }
    for r in rows:
        names = ("surface", "maneuvering", "ordering")
        if r["objectives"] == [None, None, None]:
            met = "-"
        else:
            met_names = [name for name, ok in zip(names, r["objectives"], strict=True) if ok]
            met = "all three" if len(met_names) == 3 else ", ".join(met_names) or "none"
        floor = floors.get((r["n"], r["rate_hz"], r["runtime"], beside(r["variant"])))
        ratio = None if not floor or r["cpu_pct_mean"] is None else r["cpu_pct_mean"] / floor
        lines.append(
            f"| {r['n']} @ {r['rate_hz']:g} Hz | {r['variant']} | {r['runtime']} | {r['exit']} | "
            f"{_f(r['ticks_pct'], '.1f')} % | {_f(r['missed'], 'd')} ({_f(r['missed_pct'], '.2f')} %) | "
            f"{_f(r['cpu_pct_mean'], '.1f')} / {_f(r['cpu_pct_max'], '.1f')} | {_f(ratio, '.2f')} | "
            f"{_f(r['rss_mib_mean'], '.1f')} | {_f(r['received_per_s'], '.0f')} | "
            f"{_f(r['infra_cpu_pct'].get('router'), '.0f')} | {r['machine_busy_pct']:.0f} % | "
            f"{_f(r['min_pair'], '.3f')} | {met} | "
            f"{_f(r.get('all_ready_after_launch_s'), '.1f')} / {_f(r.get('epoch_after_launch_s'), '.1f')} |"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="bench_scale", description=__doc__.splitlines()[0])
    parser.add_argument("--rows", default="22@50,50@50,100@20",
                        help="N@rate_hz or a scenario file, comma-separated")
    parser.add_argument("--duration", type=float, default=None,
                        help="swarm time per run [s] (default 30, or a scenario row's own)")
    parser.add_argument("--variants", default="floor,agent",
                        help="of floor, agent, agent-all (cells off), agent:KEY=VALUE (a scenario "
                             "setting, e.g. agent:swarm.tick_phase=random), agent+VAR=VALUE (an "
                             "environment variable), before (needs --before)")
    parser.add_argument("--before", type=Path, default=None, help="source tree of the 'before' agent")
    parser.add_argument("--hear", type=int, default=None, help="add a floor row hearing this many others")
    parser.add_argument("--zenoh-runtime", action="append", default=[], metavar="LABEL=RON",
                        help="repeat the rows with ZENOH_RUNTIME=RON ('env' keeps the environment's)")
    parser.add_argument("--floor-session", action="append", default=[], metavar="PATH=JSON5[;...]",
                        help="add a floor row with these skeleton session settings, e.g. "
                             "transport/link/tx/queue/batching/enabled=false")
    parser.add_argument("--floor-args", action="append", default=[], metavar="ARGS",
                        help="add a floor row with these skeleton arguments, e.g. '--phase random'")
    parser.add_argument("--keep", type=Path, default=None, help="keep the runs (logs, run dirs) here")
    parser.add_argument("--beside", type=int, default=0, metavar="K",
                        help="also run each variant beside K CPU-bound processes at niceness 19")
    args = parser.parse_args([] if argv is None else argv)
    if args.beside < 0:
        parser.error("--beside: must be >= 0")
    runtimes = [tuple(v.split("=", 1)) for v in args.zenoh_runtime] or [("env", "")]
    variants = args.variants.split(",")
    if "before" in variants and args.before is None:
        parser.error("--variants before needs --before DIR")
    rows: list[dict[str, Any]] = []
    print(f"bench_scale: {os.cpu_count()} cores; {Path('/proc/loadavg').read_text().strip()}", flush=True)
    with tempfile.TemporaryDirectory(prefix="cgvf-scale-") as tmp:
        work = args.keep or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        for spec in args.rows.split(","):
            scenario_file: Path | None = None
            duration_s = 30.0 if args.duration is None else args.duration
            if spec.endswith(".toml"):
                from swarm.scenario import load_scenario

                scenario_file = Path(spec).resolve()
                loaded = load_scenario(scenario_file)
                n, rate = loaded.robots.count, loaded.swarm.control_rate_hz
                publish = loaded.swarm.publish_rate_hz
                duration_s = loaded.run.duration_s if args.duration is None else args.duration
            else:
                n_text, rate_text = spec.split("@")
                n, rate = int(n_text), float(rate_text)
                publish = rate  # scenario_for publishes the state at the control rate
            for label, ron in runtimes:
                env = dict(os.environ)
                if label != "env":
                    env["ZENOH_RUNTIME"] = ron
                runs: list[tuple[str, Any]] = []
                for variant in variants:
                    if variant == "floor":
                        runs.append(("floor", partial(measure_floor, n, rate, duration_s, work, env,
                                                            publish_hz=publish)))
                        if args.hear is not None:
                            runs.append(("floor-hear", partial(
                                measure_floor, n, rate, duration_s, work, env, args.hear,
                                publish_hz=publish)))  # fmt: skip
                        for extra in args.floor_args:
                            runs.append(("floor-args", partial(
                                measure_floor, n, rate, duration_s, work, env, publish_hz=publish,
                                skeleton_args=extra.split())))  # fmt: skip
                        for settings in args.floor_session:
                            runs.append(("floor-session", partial(
                                measure_floor, n, rate, duration_s, work, env,
                                session=settings.split(";"), publish_hz=publish)))  # fmt: skip
                    elif variant == "agent":
                        runs.append(("agent", partial(measure, n, rate, duration_s, work, env,
                                                       scenario=scenario_file)))  # fmt: skip
                    elif variant == "agent-all":  # the neighbourhood cells off: all-to-all
                        runs.append(("agent-all", partial(
                            measure, n, rate, duration_s, work, env, "agent-all")))  # fmt: skip
                    elif variant.startswith("cells"):  # cell side in sensing radii
                        factor = float(variant.removeprefix("cells"))
                        runs.append((variant, partial(
                            measure, n, rate, duration_s, work, env, variant,
                            cell_rad=factor * _sensing_radius())))  # fmt: skip
                    elif variant.startswith("agent:"):  # a scenario setting: agent:swarm.tick_phase=random
                        setting = variant.removeprefix("agent:")
                        base = scenario_file or scenario_for(n, duration_s, work, rate)
                        runs.append((variant, partial(
                            measure, n, rate, duration_s, work, env, variant,
                            with_setting(base, setting, work))))  # fmt: skip
                    elif variant.startswith("agent+"):  # an environment variable for every process
                        name, _, value = variant.removeprefix("agent+").partition("=")
                        runs.append((variant, partial(
                            measure, n, rate, duration_s, work, {**env, name: value}, variant,
                            scenario_file)))  # fmt: skip
                    elif variant == "before":
                        before_env = {**env, "PYTHONPATH": str(args.before.resolve())}
                        runs.append(("before", partial(measure, n, rate, duration_s, work, before_env,
                                                       "before", scenario_file)))  # fmt: skip
                if args.beside:
                    runs = [(f"{name}{suffix}", run) for name, run in runs
                            for suffix in ("", f" beside {args.beside}")]  # fmt: skip
                for name, run in runs:
                    print(f"bench_scale: N = {n} @ {rate:g} Hz, {name}, runtime {label} ...", flush=True)
                    busy = [subprocess.Popen(["nice", "-n", "19", PYTHON, "-c", "while True: pass"])
                            for _ in range(args.beside if name.endswith(f" beside {args.beside}") else 0)]
                    try:
                        row = run()
                    except RuntimeError as error:
                        print(f"bench_scale: {error}", flush=True)
                        continue
                    finally:
                        for proc in busy:
                            proc.kill()
                            proc.wait()
                    if busy:
                        row["variant"] += f" beside {len(busy)}"
                    row["runtime"] = label
                    rows.append(row)
                    print(table(rows[-1:]).splitlines()[2], flush=True)
                    print(f"bench_scale: RssAnon {_f(row['rss_anon_mib_mean'], '.1f')} MiB, "
                          f"Pss {_f(row.get('pss_mib_mean'), '.1f')} MiB; threads of one "
                          f"robot [% core]: {json.dumps(row['threads_pct'])}", flush=True)  # fmt: skip
                    if row.get("recorder_error"):
                        print(f"bench_scale: recorder: {row['recorder_error']}", flush=True)
                    elif row.get("judged"):
                        print(f"bench_scale: judged {json.dumps(row['judged'])}", flush=True)
    load = Path("/proc/loadavg").read_text().strip()
    print(f"\n(load after: {load})")
    print(table(rows))
    if args.keep:
        (args.keep / "rows.json").write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main(sys.argv[1:])
