"""Who the launcher starts, and at which priority (lab.launcher.plan, swarm.procs)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from lab.launcher import AGENT_NICE_WITH_VEHICLES, plan
from swarm.procs import AUTOGROUP, ProcessError, ProcessGroup
from swarm.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]


def _plan(path: str):  # type: ignore[no-untyped-def]
    scenario = load_scenario(ROOT / path)
    key_file = Path("/tmp/out/mavlink-signing.key")
    return plan(scenario, ROOT / path, Path("/tmp/out"), "tcp/127.0.0.1:1", 0.0, 10.0, key_file, 20000)


def test_in_mavlink_mode_the_vehicles_outrank_the_controllers() -> None:
    specs = {s.name: s for s in _plan("scenarios/paper-torus-mavlink.toml")}
    assert {"simhost", "bridge", "recorder", "target"} <= set(specs)
    assert [s.nice for n, s in specs.items() if n.startswith("agent-")] == [AGENT_NICE_WITH_VEHICLES] * 22
    assert AGENT_NICE_WITH_VEHICLES > 0
    assert specs["simhost"].nice == specs["bridge"].nice == 0


def test_the_signing_key_goes_by_file_never_on_a_command_line() -> None:
    specs = {s.name: s for s in _plan("scenarios/paper-torus-mavlink.toml")}
    for name in ("simhost", "bridge"):
        argv = specs[name].argv
        assert argv[argv.index("--signing-key-file") + 1] == "/tmp/out/mavlink-signing.key"
        assert not any("key-hex" in arg for arg in argv)


def test_ideal_vehicles_run_every_process_at_the_same_priority() -> None:
    specs = _plan("scenarios/paper-torus.toml")
    assert all(s.nice == 0 for s in specs)
    assert not any(s.name in ("simhost", "bridge") for s in specs)


def _niceness(pid: int) -> int:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return int(fields[16])  # field 19 of proc(5), counted after the command name


def _autogroup_nice(pid: int) -> int:
    # "/autogroup-1234 nice 7"
    return int(Path(f"/proc/{pid}/autogroup").read_text().split()[-1])


def test_a_child_starts_at_the_niceness_asked_for(tmp_path: Path) -> None:
    group = ProcessGroup(tmp_path / "logs", run_tag=str(tmp_path))
    try:
        child = group.start("sleeper", ["sleep", "30"], nice=7)
        assert _niceness(child.pid) == min(os.nice(0) + 7, 19)
        plain = group.start("plain", ["sleep", "30"])
        assert _niceness(plain.pid) == os.nice(0)
        # in a session of its own, so in an autogroup of its own, where only the group's nice
        # value weighs against other groups: it must carry the child's
        if Path(AUTOGROUP).exists():
            assert _autogroup_nice(child.pid) == min(os.nice(0) + 7, 19)
            assert _autogroup_nice(plain.pid) == 0
        with pytest.raises(ProcessError, match="nice must be >= 0"):
            group.start("greedy", ["sleep", "30"], nice=-5)
    finally:
        group.stop(sigint_timeout_s=1.0)
