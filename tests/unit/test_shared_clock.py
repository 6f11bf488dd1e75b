"""On one machine every process shares one clock: `cgvf up` tells its agents so, and they measure
no offsets (swarm.clock_sync); across hosts, or with test offsets, they measure."""

from __future__ import annotations

from pathlib import Path

from agent.cli import agent_config_from_args, build_parser
from lab.launcher import ChildSpec, with_shared_clock

PAPER = Path(__file__).resolve().parents[2] / "scenarios" / "paper-torus.toml"


def test_only_the_agents_and_the_bridge_get_the_shared_clock_flag() -> None:
    specs = [
        ChildSpec("agent-0", ["cgvf-agent", "--id", "0"], True), ChildSpec("target", ["cgvf-target"], True),
        ChildSpec("bridge", ["cgvf-bridge"], False),
    ]
    shared = with_shared_clock(specs)
    assert shared[0].argv[-1] == "--shared-clock"
    assert shared[1].argv == ["cgvf-target"]
    assert shared[2].argv == ["cgvf-bridge", "--shared-clock"]


def test_the_bridge_measures_the_targets_clock_unless_it_shares_it() -> None:
    from bridge.cli import build_parser as bridge_parser
    from bridge.cli import config_from_args

    base = ["--scenario", str(PAPER), "--ids", "0-1", "--connect", "tcp/127.0.0.1:7447"]
    assert config_from_args(bridge_parser().parse_args(base)).measure_target_clock is True
    assert config_from_args(bridge_parser().parse_args([*base, "--shared-clock"])).measure_target_clock is False


def test_the_flag_turns_measuring_off_and_its_absence_keeps_it_on() -> None:
    base = ["--scenario", str(PAPER), "--id", "3", "--connect", "tcp/127.0.0.1:7447"]
    assert agent_config_from_args(build_parser().parse_args(base)).measure_clocks is True
    assert agent_config_from_args(build_parser().parse_args([*base, "--shared-clock"])).measure_clocks is False
