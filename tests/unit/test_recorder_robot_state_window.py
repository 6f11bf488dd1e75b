"""The recorder hears RobotState only until ROBOT_STATE_UNTIL_S (issue 13): its largest input, of which
the trajectory needs nothing after the start. A fake session records what is declared and
undeclared; the clock is injected."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

from recorder.cli import ROBOT_STATE_UNTIL_S, RecorderConfig, run


class _Declared:
    def __init__(self, log: list[tuple[str, str, float]], key: str, now: Any) -> None:
        self.log, self.key, self.now = log, key, now
        log.append(("declare", key, now()))

    def undeclare(self) -> None:
        self.log.append(("undeclare", self.key, self.now()))


class _Session:
    def __init__(self, now: Any) -> None:
        self.log: list[tuple[str, str, float]] = []
        self.now = now

    def declare_subscriber(self, key: Any, callback: Any) -> _Declared:
        return _Declared(self.log, str(key), self.now)

    def liveliness(self) -> _Session:
        return self

    def declare_token(self, key: Any) -> _Declared:
        return _Declared(self.log, str(key), self.now)


def test_robot_state_is_unsubscribed_after_its_window_and_the_rest_at_the_end(tmp_path: Path) -> None:
    wall = [1000.0]

    def clock() -> float:
        wall[0] += 0.25  # each look at the clock: a quarter of a second of swarm time
        return wall[0]

    cfg = RecorderConfig(
        scenario_path=tmp_path / "s.toml", case=None, swarm_id="w", epoch_s=1000.0, out_dir=tmp_path,
        end_s=8.0, sample_dt_s=0.05, robot_ids=(0,),
    )  # fmt: skip
    session = _Session(lambda: wall[0] - 1000.0)
    run(cfg, session, threading.Event(), clock=clock, poll_s=0.0)
    undeclared = {key: t for kind, key, t in session.log if kind == "undeclare"}
    # the full-rate states of both schemes: all-to-all keys and the neighbourhood cells' keys
    states = [key for key in undeclared if "/omega/" in key]
    assert len(states) == 2, session.log
    for key in states:
        assert ROBOT_STATE_UNTIL_S <= undeclared.pop(key) < ROBOT_STATE_UNTIL_S + 1.0
    assert len(undeclared) >= 5  # diag, target, stats, and the two tokens
    assert all(t >= cfg.end_s for t in undeclared.values()), session.log
