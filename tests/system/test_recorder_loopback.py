"""The recorder as a real process behind a real router: on loopback with no link model it loses
nothing (every Diagnostics, RobotState and TargetState published is counted, no gap), and
its run directory reads back with the published values."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest
import zenoh
from support import wait_for

from swarm.messages import Diagnostics, RobotState, TargetState, keys
from swarm.procs import pids_with_tag
from swarm.rundir import read_run
from swarm.zenoh_session import free_tcp_port, zenoh_config

BIN = Path(sys.executable).parent
ROBOTS = 6
DURATION_S = 4.0
RATE_HZ = 50.0


def _poll(predicate, timeout_s: float) -> bool:  # noqa: ANN001
    return wait_for(predicate, timeout_s, 0.05)


def _start(argv: list[str], log: Path, tag: str) -> subprocess.Popen[bytes]:
    env = {"PATH": str(BIN), "CGVF_RUN_TAG": tag}
    with log.open("wb") as out:
        return subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, start_new_session=True, env=env)


def _stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(10.0)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10.0)


def _diag(i: int, seq: int, t: float) -> Diagnostics:
    w = (0.5 * i + 0.3 * t, -0.2 * t)
    return Diagnostics(
        robot_id=i, seq=seq, t_s=t, x=(np.cos(w[0]), np.sin(w[0]), 0.1 * i), omega=w, omega_hat=(t, -t),
        omega_rate=(0.3, -0.2), phi=(0.0, 0.0, 0.0), eta=(0.0, 0.0), u=(0.0, 0.0, 0.0),
        min_neighbour_distance=0.5, neighbour_ids=tuple(k for k in range(ROBOTS) if k != i),
    )


@pytest.fixture
def scenario_file(tmp_path: Path) -> Path:
    path = tmp_path / "scenario.toml"
    path.write_text(
        f'name = "recorder-test"\n[robots]\ncount = {ROBOTS}\n[run]\nduration_s = {DURATION_S}\n'
        f'metrics_window_s = 1.0\n[swarm]\nid = "rec{uuid.uuid4().hex[:8]}"\n'
    )
    return path


@pytest.mark.slow  # > 10 s of wall time: the fast ring stays under its 5 minutes
def test_recorder_loses_nothing_on_loopback(tmp_path: Path, scenario_file: Path) -> None:
    from swarm.scenario import load_scenario

    swarm = load_scenario(scenario_file).swarm.id
    tag = f"cgvf-test-{uuid.uuid4().hex}"
    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    out = tmp_path / "run"
    router = _start([str(BIN / "cgvf"), "router", "--listen", endpoint], tmp_path / "router.log", tag)
    recorder = None
    try:
        with zenoh.open(zenoh_config(mode="client", connect=[endpoint], connect_timeout_s=20.0)) as session:
            epoch = time.time() + 8.0
            recorder = _start(
                [str(BIN / "cgvf-recorder"), "--scenario", str(scenario_file), "--epoch", repr(epoch),
                 "--out", str(out), "--connect", endpoint, "--linger", "0.5"],
                tmp_path / "recorder.log", tag,
            )
            token_key = keys.alive(swarm, "recorder", 0)
            ready = _poll(lambda: len(list(session.liveliness().get(token_key))) > 0, 20.0)
            assert ready, (tmp_path / "recorder.log").read_text()
            # On a loaded machine the recorder may be ready after the epoch: the loop below then
            # catches up in a burst, which must not lose anything either. Blocking publishers,
            # so that what is measured is the recorder's loss, not the sender's queue.
            block = zenoh.CongestionControl.BLOCK
            publishers = {
                (kind, i): session.declare_publisher(key, congestion_control=block)
                for i in range(ROBOTS)
                for kind, key in (("diag", keys.diag(swarm, i)), ("omega", keys.omega(swarm, i)))
            }
            target = session.declare_publisher(keys.target(swarm), congestion_control=block)
            steps = int(DURATION_S * RATE_HZ)
            for k in range(steps):
                t = k / RATE_HZ
                while time.time() - epoch < t:
                    time.sleep(0.001)
                for i in range(ROBOTS):
                    publishers["diag", i].put(_diag(i, k, t).to_bytes())
                    msg = RobotState(i, k, t, (0.5 * i + 0.3 * t, -0.2 * t), (0.3, -0.2))
                    publishers["omega", i].put(msg.to_bytes())
                target.put(TargetState(k, t, (t, -t), (1.0, -1.0)).to_bytes())
            assert recorder.wait(20.0) == 0, (tmp_path / "recorder.log").read_text()
        metrics = json.loads((out / "metrics.json").read_text())
        summary = metrics["recorder"]
        assert summary["samples"] == {
            "diagnostics": ROBOTS * steps, "robot_state": ROBOTS * steps, "target_state": steps
        }
        assert summary["gaps_total"] == 0
        assert set(summary["robot_state_gaps_per_robot"].values()) == {0}
        assert summary["rejected"] == {}
        assert 0 <= summary["robot_state_latency_s"]["p50"] < 5.0  # one clock: never negative
        run = read_run(out)
        t = run.arrays["t"]
        assert t[0] == pytest.approx(0.0) and t[-1] == pytest.approx(DURATION_S - 0.05, abs=0.051)
        expected = 0.5 * np.arange(ROBOTS)[None, :] + 0.3 * t[:, None]
        np.testing.assert_allclose(run.arrays["omega"][:, :, 0], expected, atol=1e-9)
        np.testing.assert_allclose(run.arrays["min_pair_distance_interpolated"], 0.5, atol=1e-9)
        np.testing.assert_allclose(run.arrays["min_pair_distance"], 0.5, atol=1e-9)
    finally:
        if recorder is not None:
            _stop(recorder)
        _stop(router)
    assert _poll(lambda: pids_with_tag(tag) == [], 10.0)
