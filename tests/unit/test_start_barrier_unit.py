"""The start barrier's pure parts: who it waits for, how the wait reads, the pending clock,
the launcher's children without an epoch, and the recorder holding robots from t = 0."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest

from lab.launcher import plan
from recorder.recorder import InitialStates, Recording, resample
from swarm.barrier import describe_missing, expected_ready
from swarm.clock import UNKNOWN_EPOCH_S, PendingEpochClock, StartTimeout
from swarm.messages import Diagnostics, RobotState, TargetState, keys
from swarm.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]


def test_the_barrier_waits_for_every_agent_the_recorder_and_in_mavlink_mode_every_vehicle() -> None:
    ideal = load_scenario(ROOT / "scenarios/paper-torus.toml")
    assert expected_ready(ideal) == {("agent", i) for i in range(22)} | {("recorder", 0)}
    mavlink = load_scenario(ROOT / "scenarios/paper-torus-mavlink.toml")
    wanted = expected_ready(mavlink)
    assert {("vehicle", i) for i in mavlink.robots.ids} <= wanted
    assert expected_ready(ideal, ["agent"]) == {("agent", i) for i in range(22)}
    with pytest.raises(ValueError, match="barrier roles: unknown"):
        expected_ready(ideal, ["agents"])


def test_what_is_missing_reads_as_the_issue_asks() -> None:
    missing = {("agent", 4), ("agent", 11), ("agent", 17), ("vehicle", 2), ("vehicle", 5)}
    text = describe_missing(missing, {2: "takeoff"})
    assert text == "agents 4, 11, 17; bridge: vehicle 2 in takeoff, vehicle 5 (no bridge)"
    assert describe_missing({("recorder", 0), ("agent", 3)}) == "agent 3; recorder"
    assert describe_missing(set()) == "nothing"


def test_a_pending_clock_reads_before_the_epoch_until_told_then_is_swarm_time() -> None:
    clock = PendingEpochClock()
    assert clock.now() < -UNKNOWN_EPOCH_S + 10.0
    assert not clock.known
    epoch = time.time() + 0.3
    assert clock.set_epoch(epoch)
    assert clock.known and clock.now() == pytest.approx(-0.3, abs=0.05)
    assert not clock.set_epoch(epoch + 5.0) and clock.conflicts == 1  # the first epoch stays
    assert clock.epoch == epoch
    with pytest.raises(ValueError, match="epoch"):
        PendingEpochClock().set_epoch(float("nan"))


def test_sleeping_before_the_epoch_wakes_when_it_is_learnt() -> None:
    clock = PendingEpochClock()
    threading.Timer(0.1, lambda: clock.set_epoch(time.time() + 0.2)).start()
    started = time.monotonic()
    assert clock.sleep_until(0.0)  # would never end if the learnt epoch were not noticed
    assert time.monotonic() - started == pytest.approx(0.3, abs=0.15)
    assert clock.now() >= 0.0


def test_a_pending_clock_gives_up_after_its_start_timeout() -> None:
    clock = PendingEpochClock(start_timeout_s=0.05)
    clock.check_start()
    assert not clock.wait_epoch(timeout_s=0.1)
    with pytest.raises(StartTimeout, match="no epoch announced within 0.05 s"):
        clock.check_start()
    with pytest.raises(ValueError, match="start_timeout_s"):
        PendingEpochClock(0.0)


def test_without_an_epoch_the_children_meet_at_the_barrier() -> None:
    path = ROOT / "scenarios/paper-torus-mavlink.toml"
    specs = plan(
        load_scenario(path), path, Path("/tmp/out"), "tcp/127.0.0.1:1", None, 10.0, None, 20000, 60.0
    )
    zenoh_children = [s for s in specs if s.name != "simhost"]
    assert all("--epoch" not in s.argv for s in specs)
    for spec in zenoh_children:
        timeout = float(spec.argv[spec.argv.index("--start-timeout-s") + 1])
        assert timeout > 60.0, spec.name  # after the launcher, whose message says what was missing
    explicit = plan(load_scenario(path), path, Path("/tmp/out"), "tcp/127.0.0.1:1", 5.0, 10.0, None, 20000)
    assert all("--start-timeout-s" not in s.argv for s in explicit)
    assert all(s.argv[s.argv.index("--epoch") + 1] == "5.0" for s in explicit if s.name != "simhost")


def _diag(robot_id: int, seq: int, t: float, omega: tuple[float, float]) -> bytes:
    return Diagnostics(
        robot_id=robot_id, seq=seq, t_s=t, x=(1.0, 2.0, 0.0), omega=omega, omega_hat=(t, 0.0),
        omega_rate=(1.0, 0.0), phi=(0.0, 0.0, 0.0), eta=(0.0, 0.0), u=(0.0, 0.0, 0.0),
        min_neighbour_distance=np.inf, neighbour_ids=(),
    ).to_bytes()  # fmt: skip


def test_the_recorder_holds_a_late_robot_from_t0_where_the_convention_puts_it() -> None:
    swarm, drift = "test", np.array([1.0, 0.0])
    rec = Recording([0, 1])
    # robot 1 announced its Omega(0) before the epoch; robot 0 did not (the scenario's is used)
    rec.on_robot_state(RobotState(1, 1, 0.0, (0.5, 0.2), tuple(drift)).to_bytes(), keys.omega(swarm, 1), -5.0)
    for k, t in enumerate(np.arange(0.0, 3.0, 0.05)):
        rec.on_target(TargetState(k, t, (t, 0.0), tuple(drift)).to_bytes(), keys.target(swarm))
        rec.on_diagnostics(_diag(0, k, t, (t - 1.0, 0.0)), keys.diag(swarm, 0))
        if t >= 1.5:  # robot 1 starts late
            rec.on_diagnostics(_diag(1, k, t, (0.5 + t, 0.2)), keys.diag(swarm, 1))
    initial = InitialStates(
        robot_ids=(0, 1), x0=np.array([[0.0, 0.0, 0.0], [7.0, 8.0, 9.0]]),
        omega0=np.array([[-1.0, 0.0], [99.0, 99.0]]), drift_rad_s=drift, target_omega0=np.zeros(2),
    )  # fmt: skip
    arrays = resample(rec, 0.1, initial=initial)
    t = arrays["t"]
    assert t[0] == pytest.approx(0.0)  # from the epoch, although robot 1 was first heard at 1.5 s
    before = t < 1.5 - 1e-9
    # announced Omega(0) = (0.5, 0.2), moving with the drift; x at x0; flagged as not heard
    np.testing.assert_allclose(arrays["omega"][before, 1], np.c_[0.5 + t[before], np.full(before.sum(), 0.2)])
    np.testing.assert_allclose(arrays["x"][before, 1], np.tile([7.0, 8.0, 9.0], (before.sum(), 1)))
    assert not arrays["heard"][before, 1].any() and arrays["heard"][~before, 1].all()
    assert arrays["heard"][:, 0].all()
    # without the initial states the recording starts when the last robot was first heard
    assert resample(rec, 0.1)["t"][0] == pytest.approx(1.5)
