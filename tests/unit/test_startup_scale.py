"""Start-up of large runs (issue 13): the barrier's timeout scales with the number of processes, the
wait line says how many are ready and stays one line at N = 100, and the closing line gives
launch -> ready times. Pure: fakes stand in for the Zenoh watchers."""

from __future__ import annotations

import io
import time
from types import SimpleNamespace

import lab.launcher as launcher
from lab.launcher import (
    DEFAULT_START_TIMEOUT_S,
    START_TIMEOUT_PER_PROCESS_S,
    UpConfig,
    _await_barrier,
    start_timeout_for,
    startup_text,
)
from swarm.barrier import describe_missing


def test_the_start_timeout_scales_with_the_processes_unless_given() -> None:
    assert start_timeout_for(26) == DEFAULT_START_TIMEOUT_S
    assert start_timeout_for(104) == START_TIMEOUT_PER_PROCESS_S * 104 > DEFAULT_START_TIMEOUT_S
    assert start_timeout_for(104, 9.0) == 9.0


def test_a_wait_for_a_hundred_agents_names_a_few_and_counts_the_rest() -> None:
    missing = {("agent", i) for i in range(100)} | {("recorder", 0)}
    text = describe_missing(missing)
    assert text == "agents 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11 and 88 more; recorder"


def test_startup_text_gives_first_half_and_all() -> None:
    assert startup_text([11.0, 13.0, 12.0, 14.0], 10.0, 4) == (
        "launch -> ready: first 1.0 s, half 2.0 s, all 4 4.0 s"
    )
    assert startup_text([11.0], 10.0, 4) == "launch -> ready: first 1.0 s, half 1.0 s, 1 of 4 1.0 s"
    assert startup_text([], 10.0, 4) == "launch -> ready: none seen"


class _Watcher:
    """Ready tokens arriving one per poll of the launcher."""

    def __init__(self, expected: set[tuple[str, int]]) -> None:
        self.pending = sorted(expected)
        self.ready: list[tuple[tuple[str, int], float]] = []

    def _arrive(self) -> None:
        if self.pending:
            self.ready.append((self.pending.pop(0), time.monotonic()))

    def missing(self, expected: set[tuple[str, int]]) -> set[tuple[str, int]]:
        return expected - {k for k, _ in self.ready}

    def describe(self, expected: set[tuple[str, int]]) -> str:
        self._arrive()
        return describe_missing(self.missing(expected))

    def ready_times(self, expected: set[tuple[str, int]]) -> list[float]:
        return [t for k, t in self.ready if k in expected]


def test_the_wait_line_counts_the_ready_and_says_launch_to_ready(tmp_path, monkeypatch) -> None:
    expected = {("agent", i) for i in range(3)} | {("recorder", 0)}
    watcher = _Watcher(expected)
    clock = SimpleNamespace(known=False, epoch=None)

    class _Epoch:
        def __init__(self) -> None:
            self.clock = clock

    class _Group:
        def unexpected_deaths(self) -> list[object]:
            if not watcher.pending and not watcher.missing(expected):
                clock.known, clock.epoch = True, time.time() + 2.0  # the target announces
            return []

    stream = io.StringIO()
    progress = SimpleNamespace(ready=watcher, epoch=_Epoch())
    lines: list[str] = []
    cfg = UpConfig(scenario_path=tmp_path / "s.toml", out_dir=tmp_path, progress=False)
    # without a terminal the launcher's progress line goes to a StringIO: this one, to be read
    monkeypatch.setattr(launcher, "io", SimpleNamespace(StringIO=lambda: stream))
    epoch = _await_barrier(cfg, _Group(), progress, expected, lines.append, 5.0, time.monotonic())
    assert epoch is not None
    assert "1/4 ready, waiting for agents 1, 2; recorder" in stream.getvalue()
    assert len(lines) == 1 and "launch -> ready: first" in lines[0] and "all 4" in lines[0], lines


def test_without_vehicles_every_agent_runs_at_the_users_priority_at_any_scale() -> None:
    # at nice 5 (their autogroups too) the 50-robot case ran half the steps: bench/README.md "Autogroups"
    from pathlib import Path

    from lab.launcher import plan
    from swarm.scenario import load_scenario

    root = Path(__file__).resolve().parents[2]
    for name in ("paper-torus.toml", "scale-50.toml", "scale-100.toml"):
        path = root / "scenarios" / name
        specs = {s.name: s for s in plan(load_scenario(path), path, Path("/tmp/out"), "tcp/127.0.0.1:1",
                                         None, 10.0)}  # fmt: skip
        assert {s.nice for n, s in specs.items() if n.startswith("agent-")} == {0}, name
        assert specs["recorder"].nice == specs["target"].nice == 0
