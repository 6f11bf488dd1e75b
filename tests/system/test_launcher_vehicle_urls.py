"""``cgvf up`` against vehicles it did not start (issue 10): a simhost started apart stands in for
SITL instances named by ``[mavlink] url``; no simhost child, the run's key installed with
SETUP_SIGNING, every vehicle's offset measured from its HOME_POSITION, objectives met."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from lab.launcher import free_udp_block
from lab.report import MAVLINK_THRESHOLDS

BIN = Path(sys.executable).parent
ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_up_flies_vehicles_named_by_url_and_installs_its_key(tmp_path: Path) -> None:
    base_port = free_udp_block(3)
    text = (ROOT / "scenarios/paper-torus-mavlink.toml").read_text()
    text = text.replace("count = 22", "count = 3").replace("duration_s = 60.0", "duration_s = 20.0")
    text = text.replace(
        'dynamics = "ideal-lag"',
        'dynamics = "ideal-lag"\nurl = "udpout:127.0.0.1:{port}"\n'
        f"base_port = {base_port}\nsetup_signing = true",
    )
    scenario = tmp_path / "urls.toml"
    scenario.write_text(text)
    vehicles = subprocess.Popen(
        [str(BIN / "cgvf-simhost"), "--scenario", str(scenario), "--ids", "0-2"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )  # fmt: skip
    out = tmp_path / "run"
    try:
        up = subprocess.run(
            [str(BIN / "cgvf"), "up", str(scenario), "--out", str(out), "--no-progress", "--no-figures", "--exit-zero"],
            capture_output=True, text=True, timeout=400, start_new_session=True,
        )  # fmt: skip
    finally:
        os.killpg(vehicles.pid, signal.SIGTERM)
        vehicles.wait(10)
    assert up.returncode == 0, up.stdout[-3000:] + up.stderr
    assert not (out / "logs" / "simhost.log").exists()  # the launcher started no simhost
    bridge_log = (out / "logs" / "bridge.log").read_text()
    assert bridge_log.count("signing key installed") == 3
    assert bridge_log.count("swarm origin at ENU") == 3
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["recorder"]["robots_heard"] == [0, 1, 2]
    assert metrics["surface_convergence"]["max_abs_phi"] < MAVLINK_THRESHOLDS["max_abs_phi"]
    assert metrics["ordering_flexible"]["min_pair_distance_all_time"] > 0.4
