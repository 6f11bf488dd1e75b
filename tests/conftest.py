"""Fixtures several test modules share, so that an expensive run is made once per session."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / "scenarios" / "paper-torus.toml"


def pytest_sessionstart(session: pytest.Session) -> None:
    # the processes the tests start import the project's bytecode instead of compiling it each
    from swarm.bytecode import ensure_bytecode

    ensure_bytecode()


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    # tests/unit is pure by its rule (no process, no clock): each of its tests is untimed
    unit = REPO / "tests" / "unit"
    for item in items:
        if item.path.is_relative_to(unit):
            item.add_marker(pytest.mark.untimed)


@pytest.fixture(scope="session")
def paper_sim_case1(
    tmp_path_factory: pytest.TempPathFactory,
) -> tuple[Path, subprocess.CompletedProcess[str]]:
    """``cgvf sim scenarios/paper-torus.toml --case case1 --no-report`` as a real process, once:
    (run directory, result). case1 is the file's first case, so it is also what ``cgvf sim``
    and ``cgvf up`` run on that file without ``--case``; every test reads the directory only."""
    out = tmp_path_factory.mktemp("paper-sim") / "case1"
    result = subprocess.run(
        [str(Path(sys.executable).parent / "cgvf"), "sim", str(PAPER), "--case", "case1", "--out", str(out),
         "--no-report"],
        capture_output=True, text=True, timeout=900, cwd=REPO, env={**os.environ, "MPLBACKEND": "Agg"},
        start_new_session=True,
    )  # fmt: skip
    return out, result
