"""The launcher's restart of a child that died mid-run (pure parts: argv and flags)."""

from __future__ import annotations

import argparse

import pytest

from lab.launcher import DEFAULT_RESTART_LIMIT, add_up_arguments, config_from_args, restart_argv


@pytest.mark.parametrize("flag", ["--start-timeout-s", "--start-timeout"])
def test_a_restarted_child_gets_the_run_epoch_instead_of_the_start_barrier(flag: str) -> None:
    argv = ["cgvf-target", "--swarm", "s", flag, "150.0", "--duration-s", "20.0"]
    expected = ["cgvf-target", "--swarm", "s", "--epoch", "1234.5", "--duration-s", "20.0"]
    assert restart_argv(argv, 1234.5) == expected


def test_what_plan_starts_is_restarted_with_the_run_epoch() -> None:
    """The children's argv as the launcher writes it: the restart must find its barrier flag."""
    from pathlib import Path

    from lab.launcher import plan
    from swarm.scenario import load_scenario

    path = Path(__file__).resolve().parents[2] / "scenarios" / "paper-torus.toml"
    for spec in plan(load_scenario(path), path, Path("/tmp/out"), "tcp/127.0.0.1:1", None, 10.0):
        if spec.name != "router":
            assert "--epoch" in restart_argv(spec.argv, 99.0), spec.argv


def test_a_child_started_with_an_epoch_keeps_the_run_epoch() -> None:
    argv = ["cgvf-agent", "--epoch", "1.0", "--id", "3"]
    assert restart_argv(argv, 1.0) == argv


def test_the_router_is_restarted_with_its_own_argv() -> None:
    argv = ["cgvf", "router", "--listen", "tcp/127.0.0.1:7447", "--zenoh-config", "/run/zenoh/router.json5"]
    assert restart_argv(argv, 5.0) == argv


def _parse(*flags: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_up_arguments(parser)
    return parser.parse_args(["s.toml", "--out", "o", *flags])


def test_restart_limit_flag() -> None:
    assert config_from_args(_parse()).restart_limit == DEFAULT_RESTART_LIMIT
    assert config_from_args(_parse("--restart-limit", "0")).restart_limit == 0


def test_a_negative_restart_limit_is_refused_naming_the_flag(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        _parse("--restart-limit", "-1")
    assert "--restart-limit: must be an integer >= 0" in capsys.readouterr().err
