"""Faults: ``kill -9`` of one process mid-run (issue 8, part 4; docs/FAULTS.md).

With ``--restart-limit 0 --tolerate-deaths`` a dead agent is dropped by the others within the
neighbour timeout (observed on the wire: no Diagnostics lists it as a neighbour afterwards) and
the run goes on without it. By default the launcher restarts it (it rejoins, no pair reaching r),
and restarts the router, the target and the bridge; the simhost ends the run."""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from test_launcher_up import ROBOTS, _poll, all_children_running, finish, small_scenario, start_up

from swarm.messages import Diagnostics, keys
from swarm.procs import pids_with_tag
from swarm.zenoh_session import zenoh_config

VICTIM = 3
TIMEOUT_S = 0.5  # swarm.neighbour_timeout_s of the scenario
MARGIN_S = 0.5  # one control period, a publish period and scheduling on two busy cores


@pytest.mark.slow
def test_kill_9_of_one_agent_is_survived_and_reported(tmp_path: Path) -> None:
    out = tmp_path / "run"
    scenario = small_scenario(tmp_path, duration_s=14.0)
    text = scenario.read_text().replace("[swarm]\n", f"[swarm]\nneighbour_timeout_s = {TIMEOUT_S}\n")
    scenario.write_text(text)
    proc = start_up(scenario, out, "--tolerate-deaths", "--exit-zero", "--restart-limit", "0")
    heard: list[tuple[int, float, tuple[int, ...]]] = []
    lock = threading.Lock()

    def on_diag(sample: zenoh.Sample) -> None:
        msg = Diagnostics.from_bytes(sample.payload.to_bytes())
        with lock:
            heard.append((msg.robot_id, msg.t_s, msg.neighbour_ids))

    try:
        assert _poll(lambda: all_children_running(out, ROBOTS), 60.0)
        # launch.json names the epoch once the start barrier fixed it
        assert _poll(lambda: json.loads((out / "launch.json").read_text())["epoch_s"] is not None, 60.0)
        launch = json.loads((out / "launch.json").read_text())
        epoch = launch["epoch_s"]
        observer = launch["zenoh_config"]  # the run admits only its members
        with zenoh.open(zenoh_config(connect=[launch["connect"]], config_file=observer)) as session:
            session.declare_subscriber(keys.diag_all(launch["swarm"]), on_diag)
            # kill once the victim has been somebody's neighbour and the formation is moving
            def victim_is_a_neighbour() -> bool:
                with lock:
                    return any(VICTIM in ids for _, t, ids in heard if t > 3.0)

            assert _poll(victim_is_a_neighbour, 30.0), "the victim was never anyone's neighbour"
            os.kill(launch["pids"][f"agent-{VICTIM}"], signal.SIGKILL)
            t_kill = time.time() - epoch
            assert _poll(lambda: time.time() - epoch > t_kill + 3.0, 10.0)
            with lock:
                after = [(i, t, ids) for i, t, ids in heard if t > t_kill + TIMEOUT_S + MARGIN_S]
        assert after, "the others stopped publishing after the kill"
        still = [(i, round(t, 2)) for i, t, ids in after if VICTIM in ids]
        assert still == [], f"still listed {VICTIM} as a neighbour after the timeout: {still[:5]}"
        assert {i for i, _, _ in after} == set(range(ROBOTS)) - {VICTIM}
        assert all(i != VICTIM for i, _, _ in after)
        output = finish(proc, 90.0)
        assert proc.returncode == 0, output
        assert f"agent-{VICTIM}" in output and "tolerated" in output
        metrics = json.loads((out / "metrics.json").read_text())
        assert metrics["recorder"]["robots_lost"] == [VICTIM]
        assert _poll(lambda: pids_with_tag(str(out)) == [], 20.0)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
            finish(proc, 60.0)
        for pid in pids_with_tag(str(out)):
            os.kill(pid, signal.SIGKILL)


def _launch_when_moving(out: Path, robots: int, t_s: float) -> dict:
    """launch.json once every child runs and the epoch is ``t_s`` in the past."""
    assert _poll(lambda: all_children_running(out, robots), 60.0)
    assert _poll(lambda: json.loads((out / "launch.json").read_text())["epoch_s"] is not None, 60.0)
    launch = json.loads((out / "launch.json").read_text())
    assert _poll(lambda: time.time() - launch["epoch_s"] > t_s, 30.0)
    return launch


def _kill_and_finish(tmp_path: Path, victim: str, *flags: str, duration_s: float = 30.0
                     ) -> tuple[Path, str, int]:
    """``cgvf up`` of the small swarm, ``kill -9`` of ``victim`` at t = 5 s; (run dir, output, exit).

    30 s: long enough for the objectives after the outage (a router restart leaves the robots deaf
    for a few seconds and their uncertainty balls grow meanwhile: they wait, then converge)."""
    out = tmp_path / "run"
    proc = start_up(small_scenario(tmp_path, duration_s=duration_s), out, *flags)
    try:
        launch = _launch_when_moving(out, ROBOTS, 5.0)
        os.kill(launch["pids"][victim], signal.SIGKILL)
        output = finish(proc, duration_s + 120.0)
        assert _poll(lambda: pids_with_tag(str(out)) == [], 20.0)
        return out, output, proc.returncode
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
            finish(proc, 60.0)
        for pid in pids_with_tag(str(out)):
            os.kill(pid, signal.SIGKILL)


def _assert_restarted(out: Path, output: str, victim: str) -> dict:
    metrics = json.loads((out / "metrics.json").read_text())
    deaths = metrics["launcher"]["deaths"]
    assert [d["name"] for d in deaths] == [victim], deaths
    assert deaths[0]["exit_code"] == -signal.SIGKILL and deaths[0]["restarted_pid"], deaths
    assert f"{victim} (pid" in output and "restarted as pid" in output, output
    assert "deaths: " + victim in output, output
    return metrics


@pytest.mark.slow
def test_kill_9_of_an_agent_restarts_it_and_it_rejoins_without_any_pair_reaching_r(tmp_path: Path) -> None:
    # --exit-zero: the recorder's own barrier verdict counts the dead robot's last state as a robot
    # (below); what the acting robots did is asserted here. No objective is asserted, so the run
    # needs the kill at 5 s, the restart and the rejoin (a few seconds; 15 s left for them): 20 s.
    out, output, code = _kill_and_finish(tmp_path, f"agent-{VICTIM}", "--exit-zero", duration_s=20.0)
    assert code == 0, output
    metrics = _assert_restarted(out, output, f"agent-{VICTIM}")
    r = metrics["thresholds"]["safe_radius"]
    run = np.load(out / "trajectory.npz")
    # every robot's own report of its nearest neighbour (the restarted one among them, once heard)
    assert float(np.nanmin(run["min_reported_neighbour_distance"])) > r
    # no pair of the others by the recorder: between the kill and the recorder hearing the restarted
    # robot, the recorder holds the dead robot's last Omega moving with the drift, a point nobody
    # avoids any more (its token is gone); the recorder does not tell that ghost from a robot yet
    ids = [int(i) for i in run["robot_ids"]]
    others = [k for k, i in enumerate(ids) if i != VICTIM]
    omega = run["omega"][:, others]  # the recorder's own measure: ||Omega_i - Omega_j|| (pdist)
    distance = np.linalg.norm(omega[:, :, None] - omega[:, None, :], axis=-1) + np.eye(len(others)) * 1e9
    assert float(np.nanmin(distance)) > r
    joined = (out / "logs" / f"agent-{VICTIM}.log").read_text()
    assert f"robot {VICTIM}: joins at t = " in joined, joined
    nearest = float(joined.split("nearest robot >= ")[1].split()[0])
    assert nearest >= r + (0.6 - r) / 2  # its join margin, r + (R - r) / 2 (docs/NETWORKED.md section 4)
    assert VICTIM in metrics["recorder"]["robots_heard"]


@pytest.mark.slow
def test_kill_9_of_the_router_restarts_it_and_the_run_meets_its_objectives(tmp_path: Path) -> None:
    out, output, code = _kill_and_finish(tmp_path, "router")
    assert code == 0, output  # no pair ever <= r among the objectives
    _assert_restarted(out, output, "router")
    # the outage is the agents' own link lost: they keep avoiding each other, nobody is forgotten
    logs = "".join((out / "logs" / f"agent-{i}.log").read_text() for i in range(ROBOTS))
    assert "token lost with the router: kept" in logs
    assert "forgetting robot" not in logs


@pytest.mark.slow
def test_kill_9_of_the_target_restarts_it_with_the_same_epoch(tmp_path: Path) -> None:
    out, output, code = _kill_and_finish(tmp_path, "target")
    assert code == 0, output
    _assert_restarted(out, output, "target")


MAVLINK_ROBOTS = 3


@pytest.mark.slow
def test_kill_9_of_the_bridge_restarts_it_and_every_vehicle_streams_again(tmp_path: Path) -> None:
    out = tmp_path / "run"
    # 18 s: the kill at 5 s, then 13 s for the restart and the streams (no objective is asserted)
    proc = start_up(small_scenario(tmp_path, robots=MAVLINK_ROBOTS, duration_s=18.0), out,
                    "--vehicles", "mavlink", "--exit-zero")
    poses: list[tuple[str, float]] = []
    lock = threading.Lock()

    def on_pose(sample: zenoh.Sample) -> None:
        with lock:
            poses.append((str(sample.key_expr), time.monotonic()))

    try:
        assert _poll(lambda: all_children_running(out, MAVLINK_ROBOTS + 2), 90.0)  # + simhost, bridge
        assert _poll(lambda: json.loads((out / "launch.json").read_text())["epoch_s"] is not None, 90.0)
        launch = json.loads((out / "launch.json").read_text())
        assert _poll(lambda: time.time() - launch["epoch_s"] > 5.0, 30.0)
        observer = zenoh_config(connect=[launch["connect"]], config_file=launch["zenoh_config"])
        with zenoh.open(observer) as session:
            session.declare_subscriber(keys.pose_all(launch["swarm"]), on_pose)
            os.kill(launch["pids"]["bridge"], signal.SIGKILL)
            t_kill = time.monotonic()

            def every_vehicle_streams_again() -> bool:
                with lock:
                    return len({k for k, t in poses if t > t_kill + 1.0}) == MAVLINK_ROBOTS

            assert _poll(every_vehicle_streams_again, 40.0), "the vehicles did not stream again"
        output = finish(proc, 150.0)
        assert proc.returncode == 0, output
        _assert_restarted(out, output, "bridge")
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
            finish(proc, 60.0)
        for pid in pids_with_tag(str(out)):
            os.kill(pid, signal.SIGKILL)


@pytest.mark.slow
def test_kill_9_of_the_simhost_ends_the_run_saying_why_and_keeps_what_was_recorded(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = start_up(small_scenario(tmp_path, robots=MAVLINK_ROBOTS, duration_s=25.0), out,
                    "--vehicles", "mavlink", "--exit-zero")
    try:
        launch = _launch_when_moving(out, MAVLINK_ROBOTS + 2, 5.0)
        os.kill(launch["pids"]["simhost"], signal.SIGKILL)
        output = finish(proc, 120.0)
        assert proc.returncode == 1, output  # not a completed run, whatever --exit-zero says
        assert "simhost (pid" in output and "the simhost is the vehicles' world" in output, output
        assert "restarted" not in output
        assert (out / "trajectory.npz").exists(), output  # the recorder wrote what it got
        assert len(np.load(out / "trajectory.npz")["t"]) > 0
        assert _poll(lambda: pids_with_tag(str(out)) == [], 20.0)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
            finish(proc, 60.0)
        for pid in pids_with_tag(str(out)):
            os.kill(pid, signal.SIGKILL)
