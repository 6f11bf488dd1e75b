"""The virtual target v*: Omega*(t) of eq. (dynamic_virtual_target), broadcast at a fixed rate.

Omega*(t) = Omega*(0) + t dOmega*/dt with dOmega*/dt = ((-1)^n m_{n+2}, -(-1)^n m_{n+1}).
Robots that hear it (``target.heard_by``) use it directly; the others estimate it with the
consensus estimator (cgvf.estimator) from their neighbours' estimates. The broadcast passes
through each receiver's link model like any other message.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from cgvf.law import target_rate
from swarm import messages as wire
from swarm.clock import Clock
from swarm.scenario import Scenario


@dataclass(frozen=True)
class TargetConfig:
    """The target process: the scenario, its broadcast rate [Hz] and when to stop [s]."""

    scenario: Scenario
    rate_hz: float
    duration_s: float

    def __post_init__(self) -> None:
        if not self.rate_hz > 0:
            raise ValueError(f"target.rate_hz: must be > 0, got {self.rate_hz}")


def target_state(cfg: TargetConfig, seq: int, t: float) -> wire.TargetState:
    """The broadcast at swarm time ``t`` [s]."""
    rate = target_rate(cfg.scenario.n, cfg.scenario.law.m)
    omega = np.asarray(cfg.scenario.target.omega0, dtype=float) + t * rate
    return wire.TargetState(seq, t, tuple(omega), tuple(rate))


def run(
    cfg: TargetConfig,
    session: Any,
    clock: Clock,
    stop: threading.Event | None = None,
    on_pre_epoch: Callable[[], None] | None = None,
) -> int:
    """Broadcast until ``cfg.duration_s``; returns the number of messages sent.

    ``on_pre_epoch`` runs with every broadcast before the epoch (the start barrier's announcer
    repeats the epoch there, for followers whose subscription was not yet matched).
    """
    stop = stop or threading.Event()
    swarm = cfg.scenario.swarm.id
    publisher = session.declare_publisher(wire.keys.target(swarm))
    token = session.liveliness().declare_token(wire.keys.alive(swarm, "target", 0))
    period = 1.0 / cfg.rate_hz
    seq = 0
    tick = 0.0
    try:
        # before the epoch too: the target's state at t = 0 is what robots start from
        while not stop.is_set() and clock.now() < 0.0:
            seq += 1
            publisher.put(target_state(cfg, seq, 0.0).to_bytes())
            if on_pre_epoch is not None:
                on_pre_epoch()
            clock.sleep_until(min(0.0, clock.now() + 0.1), stop)
        while not stop.is_set():
            if not clock.sleep_until(tick, stop):
                break
            t = min(clock.now(), cfg.duration_s)
            seq += 1
            publisher.put(target_state(cfg, seq, t).to_bytes())
            if t >= cfg.duration_s:
                break
            tick = max(tick + period, clock.now())
            tick = min(tick, cfg.duration_s)
    finally:
        token.undeclare()
        publisher.undeclare()
    return seq
