"""Exit codes shared by ``cgvf up`` and ``cgvf sim``, and the run-health line (swarm.verdicts)."""

from __future__ import annotations

import numpy as np
import pytest

from lab import launcher
from lab.cli import build_parser
from swarm.verdicts import HEALTH_LIMITS, health_line, run_exit_code, run_health


def _metrics(convergence: bool = True, maneuvering: bool = True, ordering: bool = True) -> dict:
    return {
        "surface_convergence": {"ok": convergence},
        "surface_maneuvering": {"ok": maneuvering},
        "ordering_flexible": {"ok": ordering},
    }


def test_zero_only_when_every_objective_is_met() -> None:
    assert run_exit_code(_metrics()) == 0
    assert run_exit_code(_metrics(maneuvering=False)) == 1
    assert run_exit_code(_metrics(ordering=False)) == 1  # includes the barrier r breached
    assert run_exit_code({"surface_convergence": {"ok": True}}) == 1  # a missing objective is not met


def test_exit_zero_makes_a_completed_run_zero() -> None:
    assert run_exit_code(_metrics(convergence=False), exit_zero=True) == 0


def test_up_and_sim_share_the_codes_and_the_flag() -> None:
    assert launcher.EXIT_OBJECTIVES == 1 and launcher.EXIT_USAGE == 2
    up = launcher.config_from_args(
        build_parser("up").parse_args(["up", "s.toml", "--out", "d", "--exit-zero", "--start-timeout-s", "9"])
    )
    assert up.exit_zero and up.start_timeout_s == 9.0 and up.start_delay_s is None
    sim = build_parser().parse_args(["sim", "s.toml", "--out", "d", "--exit-zero"])
    assert sim.exit_zero
    with pytest.raises(SystemExit) as info:
        build_parser("up").parse_args(["up", "s.toml", "--out", "d", "--require-objectives"])
    assert info.value.code == 2


def _cols(t: np.ndarray, x: np.ndarray) -> dict:
    return {"t": t, "x": x}


def test_run_health_names_late_starts_stalls_missed_deadlines_and_vehicles_that_never_flew() -> None:
    t = np.arange(0.0, 10.0, 0.1)
    moving = np.stack([t, np.zeros_like(t), np.zeros_like(t)], axis=1)
    still = np.zeros((len(t), 3))
    stalled = np.concatenate([t[t < 3.0], t[t > 6.0]])
    columns = {
        0: _cols(t, moving),
        1: _cols(t[t > 4.0], moving[t > 4.0]),  # started late
        2: _cols(stalled, np.stack([stalled, 0 * stalled, 0 * stalled], axis=1)),  # silent 3-6 s
        3: _cols(t, still),  # never flew
    }
    health = run_health(columns, [0, 1, 2, 3, 4], 300, 50.0, 10.0, mavlink=True)
    assert health["late_starts"] == {"1": pytest.approx(4.1), "4": float("inf")}
    assert set(health["stalls"]) == {"2"} and health["stalls"]["2"] == pytest.approx(3.15, abs=0.1)
    assert health["never_flew"] == [3]
    assert health["missed_deadline_fraction"] == pytest.approx(300 / (50.0 * 10.0 * 5))
    line = health_line({"run_health": health})
    assert line is not None and line.startswith("!! RUN HEALTH: 300 missed deadlines")
    assert "late starts: robots 1, 4" in line and "stalls: robots 2" in line
    assert "vehicles that never flew: 3" in line
    assert "\n" not in line


def test_a_healthy_run_has_no_line() -> None:
    t = np.arange(0.0, 10.0, 0.1)
    x = np.stack([t, 0 * t, 0 * t], axis=1)
    health = run_health({0: _cols(t, x), 1: _cols(t, x)}, [0, 1], 0, 50.0, 10.0, mavlink=True)
    assert health["warnings"] == [] and health_line({"run_health": health}) is None
    assert health["limits"] == HEALTH_LIMITS
    # ideal vehicles are never judged "never flew"
    still = run_health({0: _cols(t, 0 * x)}, [0], 0, 50.0, 10.0, mavlink=False)
    assert still["never_flew"] == []
