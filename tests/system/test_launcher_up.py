"""``cgvf up`` with real processes: a small swarm produces a run directory ``cgvf report`` reads;
Ctrl-C (SIGINT to the launcher) and SIGKILL of the launcher leave no process behind.

Every child carries the run directory as its tag (``CGVF_RUN_TAG``, see swarm.procs), so
"no process behind" is checked by scanning /proc for that tag.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from support import wait_for

from swarm.procs import STACK_DUMP_SIGNAL, pids_with_tag

BIN = Path(sys.executable).parent
ROBOTS = 6
PAPER = Path(__file__).resolve().parents[2] / "scenarios" / "paper-torus.toml"


def _poll(predicate, timeout_s: float) -> bool:  # noqa: ANN001
    return wait_for(predicate, timeout_s, 0.1)


def small_scenario(tmp_path: Path, robots: int = ROBOTS, duration_s: float = 10.0, extra: str = "") -> Path:
    """The paper's torus with fewer robots (spread so Assumption 2 holds) and a short run."""
    text = PAPER.read_text().split("[cases.")[0]
    text = text.replace("count = 22", f"count = {robots}")
    text = text.replace("duration_s = 60.0", f"duration_s = {duration_s}")
    text = text.replace("metrics_window_s = 5.0", "metrics_window_s = 2.0")
    path = tmp_path / "small.toml"
    # In MAVLink mode these tests check the chain, not the flight: the fast simhost model.
    fast = '\n[mavlink]\ndynamics = "ideal-lag"\n' if "[mavlink]" not in extra else ""
    path.write_text(text + fast + f'\n[swarm]\nid = "t{os.getpid()}{time.monotonic_ns() % 100000}"\n' + extra)
    return path


def start_up(scenario: Path, out: Path, *flags: str, figures: bool = False) -> subprocess.Popen[str]:
    """``cgvf up``; the report's figures (seconds of matplotlib per run) only where asked for."""
    return subprocess.Popen(
        [str(BIN / "cgvf"), "up", str(scenario), "--out", str(out), "--no-progress",
         *([] if figures else ["--no-figures"]), *flags],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
    )  # fmt: skip


def finish(proc: subprocess.Popen[str], timeout_s: float) -> str:
    try:
        output, _ = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.kill(proc.pid, STACK_DUMP_SIGNAL)  # every thread's stack into the output, for the failure
        time.sleep(1.0)
        os.killpg(proc.pid, signal.SIGKILL)
        output, _ = proc.communicate()
        pytest.fail(f"cgvf up did not finish in {timeout_s} s:\n{output}")
    return output


def all_children_running(out: Path, robots: int) -> bool:
    """launch.json written and every child (router, recorder, target, agents) alive."""
    if not (out / "launch.json").exists():
        return False
    return len(pids_with_tag(str(out))) >= robots + 3 + 1  # + the launcher itself


@pytest.mark.slow
def test_up_writes_a_run_directory_that_report_reads(tmp_path: Path) -> None:
    out = tmp_path / "run"
    # 5 s is too short to converge: --exit-zero, the run completed (verdicts: test_verdicts.py);
    # what is asserted is the run directory, which 5 s of records fill as 10 s would
    proc = start_up(small_scenario(tmp_path, duration_s=5.0), out, "--exit-zero", figures=True)
    output = finish(proc, 120.0)
    assert proc.returncode == 0, output
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["source"] == "swarm"
    for objective in ("surface_convergence", "surface_maneuvering", "ordering_flexible"):
        assert objective in metrics, f"report did not add {objective}: {sorted(metrics)}"
    for row in ("surface convergence", "surface maneuvering", "ordering-flexible"):
        assert row in output  # the report's table is printed
    recorder = metrics["recorder"]
    assert recorder["robots_heard"] == list(range(ROBOTS)) and recorder["robots_lost"] == []
    assert recorder["gaps_total"] == 0, recorder["gaps_per_robot"]
    assert recorder["rejected"] == {}
    assert metrics["links"]["dropped"] == 0
    assert (out / "figures").is_dir() and any((out / "figures").glob("*.png"))
    for name in ["router", "recorder", "target", *(f"agent-{i}" for i in range(ROBOTS))]:
        assert (out / "logs" / f"{name}.log").exists()
    assert _poll(lambda: pids_with_tag(str(out)) == [], 10.0), pids_with_tag(str(out))
    # cgvf report's own exit status is the verdict: 0 met, 1 failed
    report = subprocess.run(
        [str(BIN / "cgvf"), "report", str(out)], capture_output=True, text=True, timeout=120
    )
    assert report.returncode in (0, 1), report.stderr


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["ctrl-c", "sigkill"])
def test_stopping_the_launcher_leaves_no_process_behind(tmp_path: Path, sig: signal.Signals) -> None:
    out = tmp_path / "run"
    proc = start_up(small_scenario(tmp_path, duration_s=60.0), out)
    try:
        assert _poll(lambda: all_children_running(out, ROBOTS), 60.0), pids_with_tag(str(out))
        # a terminal's Ctrl-C goes to the foreground process group: the launcher's
        os.killpg(proc.pid, sig)
        output = finish(proc, 60.0)
        if sig == signal.SIGINT:
            assert proc.returncode == 130, output
            assert "interrupted" in output
        assert _poll(lambda: pids_with_tag(str(out)) == [], 20.0), f"left behind: {pids_with_tag(str(out))}"
    finally:
        for pid in pids_with_tag(str(out)):
            os.kill(pid, signal.SIGKILL)


def test_a_child_dying_is_fatal_and_named(tmp_path: Path) -> None:
    out = tmp_path / "run"
    # no restarts: before the start or past its limit a death ends the run (restarts: test_faults.py)
    proc = start_up(small_scenario(tmp_path, duration_s=60.0), out, "--restart-limit", "0")
    try:
        assert _poll(lambda: all_children_running(out, ROBOTS), 60.0)
        pid = json.loads((out / "launch.json").read_text())["pids"]["agent-2"]
        os.kill(pid, signal.SIGKILL)
        output = finish(proc, 60.0)
        assert proc.returncode == 1, output
        assert "agent-2" in output and "died unexpectedly" in output
        assert _poll(lambda: pids_with_tag(str(out)) == [], 20.0)
    finally:
        for pid in pids_with_tag(str(out)):
            os.kill(pid, signal.SIGKILL)


@pytest.mark.slow
def test_up_in_mavlink_mode_runs_the_full_chain(tmp_path: Path) -> None:
    """Agents -> bridge -> MAVLink 2 (signed, fresh key) -> simhost and back, through cgvf up."""
    out = tmp_path / "run"
    # 5 s of streaming after the epoch (the vehicles are up by then): tlogs of many kB
    scenario = small_scenario(tmp_path, robots=3, duration_s=5.0)
    proc = start_up(scenario, out, "--vehicles", "mavlink", "--exit-zero")
    output = finish(proc, 180.0)
    assert proc.returncode == 0, output
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["recorder"]["robots_heard"] == [0, 1, 2]
    assert sorted(p.name for p in (out / "tlogs").glob("*.tlog")) == [f"vehicle_{i}.tlog" for i in range(3)]
    assert all(p.stat().st_size > 1000 for p in (out / "tlogs").glob("*.tlog"))
    for name in ("simhost", "bridge"):
        assert (out / "logs" / f"{name}.log").stat().st_size > 0
    argv = " ".join(json.loads((out / "launch.json").read_text())["pids"])
    assert "simhost" in argv and "bridge" in argv
    # The key went by a 0600 file: not in any argument, launch record or log.
    key_file = out / "mavlink-signing.key"
    assert key_file.stat().st_mode & 0o777 == 0o600
    key_hex = key_file.read_text().strip()
    assert len(key_hex) == 64
    for path in [out / "launch.json", *(out / "logs").glob("*.log")]:
        assert key_hex not in path.read_text(errors="replace"), path
    assert _poll(lambda: pids_with_tag(str(out)) == [], 10.0)
