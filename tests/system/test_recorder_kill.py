"""Lose nothing (issue 8, part 5): ``kill -9`` of the recorder or of the launcher mid-run leaves a
partial run directory that ``cgvf report`` reads and marks partial; a recorder restarted on the
same directory appends, and the run covers both lives with the span between them flagged."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
import uuid
from pathlib import Path

import numpy as np
import pytest
import zenoh
from test_launcher_up import BIN, _poll, all_children_running, finish, small_scenario, start_up
from test_recorder_loopback import ROBOTS as LOOPBACK_ROBOTS
from test_recorder_loopback import _diag, _start, _stop

from swarm.messages import TargetState, keys
from swarm.procs import pids_with_tag
from swarm.rundir import is_partial, read_run
from swarm.zenoh_session import free_tcp_port, zenoh_config

ROBOTS = 4
KILL_AFTER_S = 6.0
ON_DISK_WITHIN_S = 1.0 + 0.1 + 0.05  # the promise, one Diagnostics period, one grid step


def _report(out: Path) -> tuple[int, str]:
    done = subprocess.run(
        [str(BIN / "cgvf"), "report", str(out)], capture_output=True, text=True, timeout=180.0
    )
    return done.returncode, done.stdout + done.stderr


def _kill_mid_run(tmp_path: Path, victim: str) -> tuple[Path, float]:
    """Start a 4-robot ``cgvf up``, kill -9 ``victim`` ("recorder" or "launcher") once swarm time
    passed KILL_AFTER_S; return the run directory and the swarm time of the kill."""
    out = tmp_path / "run"
    proc = start_up(small_scenario(tmp_path, robots=ROBOTS, duration_s=60.0), out, "--exit-zero")
    try:
        assert _poll(lambda: all_children_running(out, ROBOTS), 60.0), pids_with_tag(str(out))
        assert _poll(lambda: json.loads((out / "launch.json").read_text())["epoch_s"] is not None, 60.0)
        launch = json.loads((out / "launch.json").read_text())
        epoch = launch["epoch_s"]
        assert _poll(lambda: time.time() - epoch > KILL_AFTER_S, 60.0)
        pid = proc.pid if victim == "launcher" else launch["pids"]["recorder"]
        os.kill(pid, signal.SIGKILL)
        t_kill = time.time() - epoch
        output = finish(proc, 60.0)
        if victim == "recorder":
            assert "recorder" in output and proc.returncode != 0, output
        assert _poll(lambda: pids_with_tag(str(out)) == [], 20.0), f"left behind: {pids_with_tag(str(out))}"
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10.0)
        for pid in pids_with_tag(str(out)):
            os.kill(pid, signal.SIGKILL)
    return out, t_kill


@pytest.mark.slow
@pytest.mark.parametrize("victim", ["recorder", "launcher"])
def test_kill_9_mid_run_leaves_a_partial_run_that_report_reads(tmp_path: Path, victim: str) -> None:
    out, t_kill = _kill_mid_run(tmp_path, victim)
    assert is_partial(out)
    assert not (out / "trajectory.npz").exists()  # nothing was written at the end: it never came
    status, output = _report(out)
    assert status in (0, 1), output  # objectives judged (a short run may fail them), not an error
    first = output.splitlines()[0]
    assert first.startswith("PARTIAL RUN: recorded up to swarm time"), output
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["partial"] is True and "killed" in metrics["partial_reason"]
    until = metrics["recorded_until_s"]
    assert t_kill - ON_DISK_WITHIN_S <= until <= t_kill + 0.05, (until, t_kill)
    assert f"{until:.3g} s" in first
    assert metrics["recorder"]["robots_heard"] == list(range(ROBOTS))
    assert "surface_convergence" in metrics  # the report judged the part that was recorded
    run = read_run(out)
    assert run.arrays["t"][0] == pytest.approx(0.0) and run.arrays["t"][-1] == pytest.approx(until)
    assert list(run.arrays["robot_ids"]) == list(range(ROBOTS))


DURATION_S = 9.0
RATE_HZ = 20.0
KILL_AT_S = 3.0
RESTART_AT_S = 3.5


@pytest.mark.slow  # > 10 s of wall time: the fast ring stays under its 5 minutes
def test_a_restarted_recorder_appends_and_the_run_covers_both_lives(tmp_path: Path) -> None:
    swarm = f"rec{uuid.uuid4().hex[:8]}"
    path = tmp_path / "scenario.toml"
    path.write_text(
        f'name = "recorder-restart"\n[robots]\ncount = {LOOPBACK_ROBOTS}\n[run]\nduration_s = {DURATION_S}\n'
        f'metrics_window_s = 1.0\n[swarm]\nid = "{swarm}"\n'
    )
    tag = f"cgvf-test-{uuid.uuid4().hex}"
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    out = tmp_path / "run"
    router = _start([str(BIN / "cgvf"), "router", "--listen", endpoint], tmp_path / "router.log", tag)
    recorders: list[subprocess.Popen[bytes]] = []
    try:
        with zenoh.open(zenoh_config(mode="client", connect=[endpoint], connect_timeout_s=20.0)) as session:
            epoch = time.time() + 8.0
            argv = [str(BIN / "cgvf-recorder"), "--scenario", str(path), "--epoch", repr(epoch),
                    "--out", str(out), "--connect", endpoint, "--linger", "0.5"]  # fmt: skip

            def start_recorder(life: int) -> None:
                recorders.append(_start(argv, tmp_path / f"recorder-{life}.log", tag))

            start_recorder(0)
            token_key = keys.alive(swarm, "recorder", 0)
            ready = _poll(lambda: len(list(session.liveliness().get(token_key))) > 0, 20.0)
            assert ready, (tmp_path / "recorder-0.log").read_text()
            block = zenoh.CongestionControl.BLOCK
            diag = {i: session.declare_publisher(keys.diag(swarm, i), congestion_control=block)
                    for i in range(LOOPBACK_ROBOTS)}  # fmt: skip
            target = session.declare_publisher(keys.target(swarm), congestion_control=block)
            for k in range(int(DURATION_S * RATE_HZ)):
                t = k / RATE_HZ
                while time.time() - epoch < t:
                    time.sleep(0.001)
                if t == KILL_AT_S:
                    os.kill(recorders[0].pid, signal.SIGKILL)
                    recorders[0].wait(10.0)
                if t == RESTART_AT_S:
                    start_recorder(1)
                for i in range(LOOPBACK_ROBOTS):
                    diag[i].put(_diag(i, k, t).to_bytes())
                target.put(TargetState(k, t, (t, -t), (1.0, -1.0)).to_bytes())
            assert recorders[1].wait(30.0) == 0, (tmp_path / "recorder-1.log").read_text()
        assert not is_partial(out)  # the second life finished the directory
        metrics = json.loads((out / "metrics.json").read_text())
        summary = metrics["recorder"]
        assert "partial" not in metrics
        assert summary["lives"] == 2 and summary["gaps_total"] == 0
        [(gap_start, gap_end)] = summary["unrecorded_spans_s"]
        assert KILL_AT_S - ON_DISK_WITHIN_S <= gap_start < KILL_AT_S
        assert RESTART_AT_S < gap_end < DURATION_S - 1.0
        run = read_run(out)
        t = run.arrays["t"]
        assert t[0] == pytest.approx(0.0) and t[-1] == pytest.approx(DURATION_S - 1 / RATE_HZ, abs=0.051)
        gap = (t > gap_start) & (t < gap_end)
        np.testing.assert_array_equal(run.arrays["recorded"], (~gap).astype(np.uint8))
        assert not run.arrays["heard"][gap].any()
        expected = 0.5 * np.arange(LOOPBACK_ROBOTS)[None, :] + 0.3 * t[:, None]
        np.testing.assert_allclose(run.arrays["omega"][~gap, :, 0], expected[~gap], atol=1e-9)
        status, output = _report(out)
        assert status in (0, 1), output
        assert output.startswith("GAPS IN THE RECORDING: no recorder heard swarm time"), output
    finally:
        for recorder in recorders:
            _stop(recorder)
        _stop(router)
    assert _poll(lambda: pids_with_tag(tag) == [], 10.0)
