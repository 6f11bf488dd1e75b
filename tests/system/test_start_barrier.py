"""The start barrier with processes started by hand (no launcher, no ``--epoch``): router,
recorder, target and agents meet at the barrier; the epoch is fixed only once the last agent is
ready, and the run is recorded from t = 0. A barrier never met ends the target with one line
naming what it waited for."""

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
from test_launcher_up import small_scenario

from lab.launcher import wait_for_port
from swarm.messages import EpochAnnouncement, keys
from swarm.procs import pids_with_tag
from swarm.rundir import read_run
from swarm.scenario import load_scenario
from swarm.zenoh_session import free_tcp_port, zenoh_config

BIN = Path(sys.executable).parent
ROBOTS = 4
LATE = 3
LATE_BY_S = 6.0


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


def _epoch(session: zenoh.Session, swarm: str) -> EpochAnnouncement | None:
    for reply in session.get(keys.epoch(swarm), timeout=1.0):
        if reply.ok is not None:
            return EpochAnnouncement.from_bytes(reply.ok.payload.to_bytes(), keys.epoch(swarm))
    return None


@pytest.mark.slow
def test_processes_started_by_hand_meet_at_the_barrier(tmp_path: Path) -> None:
    scenario_file = small_scenario(tmp_path, robots=ROBOTS, duration_s=6.0)
    scenario = load_scenario(scenario_file)
    swarm = scenario.swarm.id
    tag = f"cgvf-test-{uuid.uuid4().hex}"
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    out = tmp_path / "run"
    common = ["--scenario", str(scenario_file), "--connect", endpoint]
    procs: dict[str, subprocess.Popen[bytes]] = {}
    logs = {name: tmp_path / f"{name}.log" for name in ["router", "recorder", "target"]}

    def log_text(name: str) -> str:
        return (tmp_path / f"{name}.log").read_text(errors="replace")

    procs["router"] = _start([str(BIN / "cgvf"), "router", "--listen", endpoint], logs["router"], tag)
    try:
        with zenoh.open(zenoh_config(mode="client", connect=[endpoint], connect_timeout_s=20.0)) as session:
            procs["target"] = _start([str(BIN / "cgvf-target"), *common], logs["target"], tag)
            procs["recorder"] = _start(
                [str(BIN / "cgvf-recorder"), *common, "--out", str(out)], logs["recorder"], tag
            )
            for i in range(ROBOTS):
                if i != LATE:
                    procs[f"agent-{i}"] = _start(
                        [str(BIN / "cgvf-agent"), *common, "--id", str(i)], tmp_path / f"agent-{i}.log", tag
                    )
            ready = keys.ready(swarm, "agent", 0)
            assert wait_for(lambda: len(list(session.liveliness().get(ready))) > 0, 30.0), log_text("agent-0")
            time.sleep(LATE_BY_S)
            # every process but one is ready: no epoch yet, and the target says whom it waits for
            assert _epoch(session, swarm) is None, log_text("target")
            assert f"waiting for agent {LATE}" in log_text("target")
            t_late = time.time()
            procs[f"agent-{LATE}"] = _start(
                [str(BIN / "cgvf-agent"), *common, "--id", str(LATE)], tmp_path / f"agent-{LATE}.log", tag
            )
            assert wait_for(lambda: _epoch(session, swarm) is not None, 30.0), log_text("target")
            announcement = _epoch(session, swarm)
            assert announcement is not None
            # fixed after the late agent started, and in the future when it was fixed
            assert announcement.announced_s > t_late
            assert announcement.epoch_s > announcement.announced_s
        for name in ["target", "recorder", *(f"agent-{i}" for i in range(ROBOTS))]:
            assert procs[name].wait(90.0) == 0, log_text(name)
        run = read_run(out)
        assert run.arrays["t"][0] == pytest.approx(0.0)  # recorded from the epoch
        assert np.all(run.arrays["heard"][-1] == 1)
        metrics = json.loads((out / "metrics.json").read_text())
        assert metrics["recorder"]["robots_missing"] == []
        assert set(metrics["recorder"]["initial_source"].values()) == {"announced"}
        r = scenario.law.safe_radius
        assert float(np.min(run.arrays["min_pair_distance"])) > r
    finally:
        for proc in procs.values():
            _stop(proc)
    assert wait_for(lambda: pids_with_tag(tag) == [], 10.0)


@pytest.mark.slow
def test_a_barrier_never_met_ends_the_target_with_one_line(tmp_path: Path) -> None:
    scenario_file = small_scenario(tmp_path, robots=3, duration_s=4.0)
    tag = f"cgvf-test-{uuid.uuid4().hex}"
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    router = _start([str(BIN / "cgvf"), "router", "--listen", endpoint], tmp_path / "router.log", tag)
    try:
        assert wait_for_port("127.0.0.1", int(endpoint.rsplit(":", 1)[1]), 30.0)
        target = subprocess.run(
            [str(BIN / "cgvf-target"), "--scenario", str(scenario_file), "--connect", endpoint,
             "--start-timeout", "3"],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
    finally:
        _stop(router)
    assert target.returncode == 1, target.stderr
    lines = [line for line in target.stderr.splitlines() if line.startswith("cgvf-target:")]
    assert lines == ["cgvf-target: start barrier not met after 3 s: waiting for agents 0, 1, 2; recorder"]


PAPER = Path(__file__).resolve().parents[2] / "scenarios" / "paper-torus.toml"
FROZEN = (4, 11, 17)
FROZEN_FOR_S = 15.0
# The frozen agents hold the epoch, so the run after it is an ordinary run of the paper's case:
# recorded 60 s runs of it meet every objective from t = 30 s (the slowest seen, 40 s)
CONVERGED_BY_S = 45.0  # the slowest convergence seen, plus the 5 s metrics window


@pytest.mark.slow
def test_agents_frozen_from_launch_hold_the_epoch_and_the_run_stays_safe(tmp_path: Path) -> None:
    """The paper's swarm with agents 4, 11, 17 stopped (SIGSTOP) from launch for 15 s."""
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [str(BIN / "cgvf"), "up", str(PAPER), "--out", str(out), "--no-progress", "--no-figures",
         "--duration-s", str(CONVERGED_BY_S)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
    )  # fmt: skip
    t_launch = time.time()
    launch_file = out / "launch.json"
    try:
        assert wait_for(lambda: launch_file.exists(), 60.0)
        pids = json.loads(launch_file.read_text())["pids"]
        for i in FROZEN:
            os.kill(pids[f"agent-{i}"], signal.SIGSTOP)
        launch = json.loads(launch_file.read_text())
        observer = launch["zenoh_config"]  # the run admits only its members
        with zenoh.open(zenoh_config(connect=[launch["connect"]], config_file=observer)) as session:
            ready_before = [
                i for i in FROZEN if list(session.liveliness().get(keys.ready(launch["swarm"], "agent", i)))
            ]
        time.sleep(max(0.0, t_launch + FROZEN_FOR_S - time.time()))
        t_resumed = time.time()
        for i in FROZEN:
            os.kill(pids[f"agent-{i}"], signal.SIGCONT)
        output, _ = proc.communicate(timeout=400.0)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
    print(output)
    epoch_s = json.loads(launch_file.read_text())["epoch_s"]
    if not ready_before:  # frozen before they were ready (the usual case): the epoch waited
        assert epoch_s > t_resumed, output
        assert "start barrier met" in output
    assert proc.returncode == 0, output  # every objective met
    run = read_run(out)
    r = load_scenario(PAPER).law.safe_radius
    assert run.arrays["t"][0] == pytest.approx(0.0)  # recorded from the epoch
    assert float(np.min(run.arrays["min_pair_distance_interpolated"])) > r  # by the recorder
    assert float(np.min(run.arrays["min_reported_neighbour_distance"])) > r  # by the agents
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["recorder"]["robots_unrecorded"] == []
    assert pids_with_tag(str(out)) == []


SLOW_VEHICLE = 2
SLOW_BY_S = 12.0


@pytest.mark.slow
def test_the_epoch_waits_for_a_vehicle_whose_take_off_is_slow(tmp_path: Path) -> None:
    """MAVLink by hand: simhost (vehicle 2 refuses arming for 12 s), bridge, target, recorder, agents."""
    from lab.launcher import free_udp_block

    scenario_file = small_scenario(tmp_path, robots=3, duration_s=6.0)
    scenario_file.write_text(
        scenario_file.read_text().replace("[swarm]\n", '[swarm]\nvehicles = "mavlink"\n')
    )
    scenario = load_scenario(scenario_file)
    assert scenario.swarm.vehicles == "mavlink"
    swarm = scenario.swarm.id
    ids = ",".join(str(i) for i in scenario.robots.ids)
    tag = f"cgvf-test-{uuid.uuid4().hex}"
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    base = str(free_udp_block(len(scenario.robots.ids)))
    out = tmp_path / "run"
    common = ["--scenario", str(scenario_file), "--connect", endpoint]
    procs: dict[str, subprocess.Popen[bytes]] = {}

    def log_text(name: str) -> str:
        return (tmp_path / f"{name}.log").read_text(errors="replace")

    def start(name: str, argv: list[str]) -> None:
        procs[name] = _start(argv, tmp_path / f"{name}.log", tag)

    start("router", [str(BIN / "cgvf"), "router", "--listen", endpoint])
    try:
        # every process connects at once: the router must listen first (a client that finds
        # nobody gives up at start)
        assert wait_for_port("127.0.0.1", int(endpoint.rsplit(":", 1)[1]), 30.0), log_text("router")
        t_simhost = time.time()
        slow = f"{SLOW_VEHICLE}={SLOW_BY_S}"
        simhost = [str(BIN / "cgvf-simhost"), "--scenario", str(scenario_file), "--ids", ids]
        start("simhost", [*simhost, "--base-port", base, "--prearm-delay-for", slow])
        start("bridge", [str(BIN / "cgvf-bridge"), *common, "--ids", ids, "--base-port", base])
        start("target", [str(BIN / "cgvf-target"), *common])
        start("recorder", [str(BIN / "cgvf-recorder"), *common, "--out", str(out)])
        for i in scenario.robots.ids:
            start(f"agent-{i}", [str(BIN / "cgvf-agent"), *common, "--id", str(i)])
        with zenoh.open(zenoh_config(mode="client", connect=[endpoint], connect_timeout_s=20.0)) as session:
            others = [keys.ready(swarm, "vehicle", i) for i in scenario.robots.ids if i != SLOW_VEHICLE]

            def the_others_are_ready() -> bool:
                return all(list(session.liveliness().get(key)) for key in others)

            assert wait_for(the_others_are_ready, 40.0), log_text("bridge")
            if time.time() < t_simhost + SLOW_BY_S - 1.0:
                assert _epoch(session, swarm) is None, log_text("target")
            assert wait_for(lambda: _epoch(session, swarm) is not None, 60.0), log_text("target")
            announcement = _epoch(session, swarm)
            assert announcement is not None
        assert announcement.announced_s > t_simhost + SLOW_BY_S  # it waited for the slow vehicle
        assert f"bridge: vehicle {SLOW_VEHICLE} in" in log_text("target")  # and said so
        for name in ["target", "recorder", *(f"agent-{i}" for i in scenario.robots.ids)]:
            assert procs[name].wait(90.0) == 0, log_text(name)
        run = read_run(out)
        assert run.arrays["t"][0] == pytest.approx(0.0)
        metrics = json.loads((out / "metrics.json").read_text())
        assert metrics["run_health"]["never_flew"] == []
    finally:
        for proc in procs.values():
            _stop(proc)
    assert wait_for(lambda: pids_with_tag(tag) == [], 10.0)


GIVE_UP_S = 25.0  # long enough for the other processes to be ready on a busy machine (< 20 s)


@pytest.mark.slow
def test_the_launcher_gives_up_on_a_barrier_never_met_with_one_line(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [str(BIN / "cgvf"), "up", str(small_scenario(tmp_path, robots=3)), "--out", str(out),
         "--no-progress", "--no-figures", "--start-timeout-s", str(GIVE_UP_S)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
    )  # fmt: skip
    try:
        assert wait_for(lambda: (out / "launch.json").exists(), 60.0)
        frozen = json.loads((out / "launch.json").read_text())["pids"]["agent-1"]
        os.kill(frozen, signal.SIGSTOP)  # never resumed: the launcher stops it with the rest
        launch = json.loads((out / "launch.json").read_text())
        others = [("agent", 0), ("agent", 2), ("recorder", 0)]
        observer = launch["zenoh_config"]  # the run admits only its members
        config = zenoh_config(connect=[launch["connect"]], config_file=observer, connect_timeout_s=30.0)
        with zenoh.open(config) as s:

            def the_others_are_ready() -> bool:
                return all(list(s.liveliness().get(keys.ready(launch["swarm"], *who))) for who in others)

            assert wait_for(the_others_are_ready, GIVE_UP_S - 5.0)
        output, _ = proc.communicate(timeout=120.0)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
    assert proc.returncode == 1, output
    lines = [line for line in output.splitlines() if "start barrier not met" in line]
    assert lines == [f"cgvf up: start barrier not met after {GIVE_UP_S:g} s: waiting for agent 1"], output
    assert json.loads((out / "launch.json").read_text())["epoch_s"] is None
    assert wait_for(lambda: pids_with_tag(str(out)) == [], 30.0), pids_with_tag(str(out))
