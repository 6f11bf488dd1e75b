"""``cgvf up`` admits only its own processes (security is on by default, nothing to pass).

While a small swarm runs: an outsider session to the endpoint of ``launch.json`` is refused,
the observer config named there joins and hears the robots, and no password is on any child's
command line; afterwards none is in ``launch.json`` or a log, and the run met its recording.
"""

from __future__ import annotations

import json
import threading
from pathlib import Path

import pytest
import zenoh
from test_launcher_up import _poll, all_children_running, finish, small_scenario, start_up

from swarm.messages import keys
from swarm.procs import pids_with_tag
from swarm.zenoh_session import zenoh_config

ROBOTS = 3


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


@pytest.mark.slow
def test_up_admits_only_its_members_and_keeps_credentials_in_private_files(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = start_up(small_scenario(tmp_path, robots=ROBOTS, duration_s=8.0), out, "--exit-zero")
    try:
        assert _poll(lambda: all_children_running(out, ROBOTS), 60.0)
        launch = json.loads((out / "launch.json").read_text())
        passwords = [line.split(":", 1)[1] for line in (out / "zenoh" / "users.txt").read_text().splitlines()]
        assert len(passwords) == ROBOTS + 4  # router, agents, target, recorder, observer
        cmdlines = [_cmdline(pid) for pid in pids_with_tag(str(out))]
        assert any("--zenoh-config" in c for c in cmdlines)
        assert not any(p in c for p in passwords for c in cmdlines)
        with pytest.raises(zenoh.ZError):
            zenoh.open(zenoh_config(mode="client", connect=[launch["connect"]]))
        heard: set[str] = set()
        lock = threading.Lock()

        def on_diag(sample: zenoh.Sample) -> None:
            with lock:
                heard.add(str(sample.key_expr))

        config = zenoh_config(connect=[launch["connect"]], config_file=launch["zenoh_config"])
        with zenoh.open(config) as session:
            session.declare_subscriber(keys.diag_all(launch["swarm"]), on_diag)
            assert _poll(lambda: len(heard) == ROBOTS, 60.0), heard
    finally:
        output = finish(proc, 120.0)
    assert proc.returncode == 0, output
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["recorder"]["robots_heard"] == list(range(ROBOTS))
    assert (out / "zenoh").stat().st_mode & 0o777 == 0o700
    for path in (out / "zenoh").iterdir():
        assert path.stat().st_mode & 0o777 == 0o600, path
    for path in [out / "launch.json", *(out / "logs").glob("*.log")]:
        text = path.read_text(errors="replace")
        assert not any(p in text for p in passwords), path
