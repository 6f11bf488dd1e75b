"""Opt-in: ``cgvf up`` flying three real ArduCopter SITL instances (issue 10).

Skipped unless ``CGVF_SITL_ARDUCOPTER`` names an ``arducopter`` SITL binary (built with
``./waf configure --board sitl && ./waf copter``); ``CGVF_SITL_DEFAULTS`` may name its defaults
file (default: ``Tools/autotest/default_params/copter.parm`` of the tree the binary was built in).

Three instances (``-I i``: TCP 5760 + 10 i), each homed under its robot's scenario start point
(distinct homes), keyless: the bridge installs the run's key with SETUP_SIGNING, measures each
vehicle's offset from its HOME_POSITION against ``[mavlink] home``, waits at the start barrier
through ArduCopter's pre-arm checks, and flies the paper's torus with 3 robots on stock
parameters at the pace ``cgvf check`` finds feasible. Numbers: bench/README.md "SITL".
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from swarm.scenario import initial_state, loads_scenario

BINARY = os.environ.get("CGVF_SITL_ARDUCOPTER", "")
pytestmark = pytest.mark.skipif(
    not (BINARY and os.access(BINARY, os.X_OK)),
    reason="CGVF_SITL_ARDUCOPTER does not name an arducopter SITL binary",
)

BIN = Path(sys.executable).parent
ROOT = Path(__file__).resolve().parents[2]
COUNT = 3
TIME_SCALE = 0.3
"""m = +-0.3: the pace a stock ArduCopter flew to 0.29 m in issue 10 (cgvf check asks <= 0.44)."""
COMMAND_LAG_S = 0.8
"""What the agents compensate: the issue's best fit for stock parameters at this pace."""
MAX_ABS_PHI_M = 1.0
"""max|phi| over the final window: the issue measured 0.29 m at this pace; 1 m leaves room for
the SITL's wind-free but noisy EKF and this machine's load, and is still far below the
9-18 m the stock vehicle flies at the paper's pace."""
CENTROID_ERROR_RAD = 0.6
"""The centroid trailed the target by 0.22 rad in the issue: the agents' lag compensation is a
model, the copter's loop is not first order."""

SCENARIO_EXTRA = f"""
url = "tcp:127.0.0.1:{{sitl}}"
setup_signing = true
command_lag_s = {COMMAND_LAG_S}
"""


def _scenario_text() -> str:
    text = (ROOT / "scenarios/paper-torus-mavlink.toml").read_text()
    text = text.replace("count = 22", f"count = {COUNT}")
    text = text.replace('heard_by = "all"', f'heard_by = "all"\ntime_scale = {TIME_SCALE}')
    text = text.replace("duration_s = 60.0", "duration_s = 90.0")
    return text.replace(
        '[mavlink]\nprofile = "ardupilot"', '[mavlink]\nprofile = "ardupilot"' + SCENARIO_EXTRA
    )


def _defaults_file() -> str:
    explicit = os.environ.get("CGVF_SITL_DEFAULTS")
    if explicit:
        return explicit
    tree = Path(BINARY).resolve().parents[3]  # <tree>/build/sitl/bin/arducopter
    return str(tree / "Tools/autotest/default_params/copter.parm")


def homes(text: str) -> list[tuple[float, float, float]]:
    """Each instance's home: under its robot's scenario start, around ``[mavlink] home``."""
    scenario = loads_scenario(text)
    x0, _, _ = initial_state(scenario)
    lat0, lon0, alt0 = scenario.mavlink.home
    radius = 6_378_137.0
    out = []
    for east, north in x0[:, :2]:
        lat = lat0 + math.degrees(north / radius)
        lon = lon0 + math.degrees(east / (radius * math.cos(math.radians(lat0))))
        out.append((lat, lon, alt0))
    return out


@pytest.fixture
def sitl(tmp_path: Path) -> Iterator[Path]:
    text = _scenario_text()
    scenario_file = tmp_path / "sitl.toml"
    scenario_file.write_text(text)
    procs, logs = [], []
    for i, (lat, lon, alt) in enumerate(homes(text)):
        cwd = tmp_path / f"sitl-{i}"  # its own eeprom.bin and logs: no key, stock parameters
        cwd.mkdir()
        argv = [
            BINARY, "-S", "--model", "+", "--speedup", "1", "-I", str(i), "--sysid", str(i + 1),
            "--home", f"{lat:.8f},{lon:.8f},{alt:.2f},0", "--defaults", _defaults_file(),
        ]  # fmt: skip
        log = (cwd / "sitl.log").open("w")
        logs.append(log)  # closed after the instances stop: warnings are errors in this suite
        procs.append(
            subprocess.Popen(argv, cwd=cwd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        )
    try:
        yield scenario_file
    finally:
        for proc in procs:
            os.killpg(proc.pid, signal.SIGTERM)
        for proc in procs:
            proc.wait(10)
        for log in logs:
            log.close()


def test_cgvf_up_flies_three_sitl_copters_with_distinct_homes(sitl: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    check = subprocess.run(
        [str(BIN / "cgvf"), "check", str(sitl), "--no-verify"], capture_output=True, text=True, timeout=120
    )
    assert check.returncode == 0, check.stdout + check.stderr  # this pace fits stock ArduCopter
    up = subprocess.run(
        [str(BIN / "cgvf"), "up", str(sitl), "--out", str(out), "--no-progress", "--no-figures", "--exit-zero",
         "--start-timeout-s", "240"],
        capture_output=True, text=True, timeout=600, start_new_session=True,
    )  # fmt: skip
    print(up.stdout[-4000:], up.stderr[-2000:])
    assert up.returncode == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["source"] == "swarm-mavlink"
    assert metrics["recorder"]["robots_heard"] == list(range(COUNT))
    assert metrics["surface_convergence"]["max_abs_phi"] < MAX_ABS_PHI_M
    flex = metrics["ordering_flexible"]
    assert flex["centroid_error"] < CENTROID_ERROR_RAD
    assert flex["min_pair_distance_all_time"] > 0.4  # the barrier r holds on real vehicles too
    assert "signing key installed" in (out / "logs" / "bridge.log").read_text()
