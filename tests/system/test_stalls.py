"""Stalled processes in the paper's swarm (``cgvf up``, 22 agent processes): SIGSTOP of one agent
for 8 s at t = 10 s, and of the target for 5 s, then SIGCONT (issue 11, part 3).

The stalled agent coasts over the time it missed, its neighbours keep avoiding it by what it
promised (its uncertainty growing to the ceiling speed), the robots coast on the known drift
while the target is silent. Asserted: no pair ever <= r by the recorder and by every agent's own
reported nearest neighbour, and the three objectives met at the end. The pids come from the
run's launch.json; swarm time from its epoch.

The stall comes at t = 10 s, while the formation still closes (the closest approaches after t = 0
are in the first 20 s), not at 20 s, and the run is cut to what the objectives need after it:
recorded runs of this case meet them from t = 30 s, and within 7 s of an agent's 8 s stall at
20 s (max |phi| 2.5e-3 at 35 s). Agent stall over at 18 s: 45 s; target stall over at 15 s: 40 s.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh

from swarm.messages import Diagnostics, keys
from swarm.procs import pids_with_tag
from swarm.zenoh_session import zenoh_config

BIN = Path(sys.executable).parent
PAPER = Path(__file__).resolve().parents[2] / "scenarios" / "paper-torus.toml"
R_SAFE = 0.4
R_SENSE = 0.6


def _wait(predicate, timeout_s: float) -> bool:  # noqa: ANN001
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return bool(predicate())


@pytest.mark.slow
@pytest.mark.parametrize(
    ("victim", "stop_s", "frozen_s", "duration_s"),
    [("agent-8", 10.0, 8.0, 45.0), ("target", 10.0, 5.0, 40.0)],
)
def test_a_stalled_process_brings_no_pair_to_r(
    tmp_path: Path, victim: str, stop_s: float, frozen_s: float, duration_s: float
) -> None:
    out = tmp_path / "run"
    proc = subprocess.Popen(
        # the start barrier fixes the epoch once all 22 agents are ready, so the stall below
        # happens mid-run however long the start-up took (a late start is another test)
        [str(BIN / "cgvf"), "up", str(PAPER), "--out", str(out), "--no-progress", "--no-figures",
         "--duration-s", str(duration_s)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
    )  # fmt: skip
    reports: list[tuple[int, float, float]] = []
    lock = threading.Lock()

    def on_diag(sample: zenoh.Sample) -> None:
        msg = Diagnostics.from_bytes(sample.payload.to_bytes())
        with lock:
            reports.append((msg.robot_id, msg.t_s, msg.min_neighbour_distance))

    stopped_pid = None
    try:
        assert _wait(lambda: (out / "launch.json").exists(), 120.0), "no launch.json"
        # launch.json names the epoch once the start barrier fixed it
        assert _wait(lambda: json.loads((out / "launch.json").read_text())["epoch_s"] is not None, 180.0)
        launch = json.loads((out / "launch.json").read_text())
        epoch, pid = launch["epoch_s"], launch["pids"][victim]
        observer = launch["zenoh_config"]  # the run admits only its members
        with zenoh.open(zenoh_config(connect=[launch["connect"]], config_file=observer)) as session:
            subscriber = session.declare_subscriber(keys.diag_all(launch["swarm"]), on_diag)
            assert _wait(lambda: time.time() - epoch >= stop_s, stop_s + 180.0)
            os.kill(pid, signal.SIGSTOP)
            stopped_pid = pid
            t_stop = time.time() - epoch
            time.sleep(frozen_s)  # the stall itself: wall time is what is being tested
            os.kill(pid, signal.SIGCONT)
            stopped_pid = None
            t_cont = time.time() - epoch
            output, _ = proc.communicate(timeout=400.0)
            subscriber.undeclare()
        print(output)
        assert proc.returncode == 0, output
        metrics = json.loads((out / "metrics.json").read_text())
        flex = metrics["ordering_flexible"]
        print(json.dumps({k: metrics[k] for k in ("surface_convergence", "ordering_flexible")}, indent=1))
        with lock:
            seen = list(reports)
        if victim.startswith("agent-"):
            robot = int(victim.split("-")[1])
            during = [t for i, t, _ in seen if i == robot and t_stop + 0.5 < t < t_cont - 0.5]
            assert during == [], "the agent published while it was stopped: the stall did not happen"
        closest = min(seen, key=lambda report: report[2])
        assert closest[2] > R_SAFE, f"robot {closest[0]}: neighbour at {closest[2]:.3f}, t = {closest[1]:.2f}"
        assert flex["min_pair_distance_all_time"] > R_SAFE
        assert metrics["surface_convergence"]["max_abs_phi"] < 1e-2
        assert flex["centroid_error"] < 1e-2
        assert R_SAFE < flex["neighbour_distance_min"] and flex["neighbour_distance_max"] < R_SENSE
        assert _wait(lambda: pids_with_tag(str(out)) == [], 20.0)
    finally:
        if stopped_pid is not None:
            os.kill(stopped_pid, signal.SIGCONT)
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
            try:
                proc.communicate(timeout=60.0)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
        for leftover in pids_with_tag(str(out)):
            os.kill(leftover, signal.SIGKILL)
