"""The agent's receive shortcuts (``Agent.on_robot_states`` with ``fast_receive``, and on an ideal
link the link model's tally and the states kept out of the delay line, ``LinkModel.ideal_fifo``)
against every state through ``wire.decode_or_count``, the links' general path and the delay line:
the same counters, rejects, sequence guard, link model, pending deliveries and neighbours after
every batch of a stream mixing every kind of state a receiver meets (well formed, lost, repeated,
reordered, forged, malformed, from the future, its own, the slow key's copies), all-to-all and with
the cells, on an ideal and on a lossy, delaying link, taken at the tick or before all is due."""

from __future__ import annotations

import math
import random
from dataclasses import asdict
from typing import Any

import pytest
from support import torus_scenario_toml

from agent.agent import Agent, AgentConfig
from swarm import messages as wire
from swarm.scenario import loads_scenario

LINKS = {
    "ideal": "",
    "lossy": """
[link]
loss = 0.2
delay_s = 0.03
jitter_s = 0.02
reorder = true
seed = 4
[link.burst]
p_good_to_bad = 0.1
p_bad_to_good = 0.3
""",
}


def agent_pair(cells: bool, link: str) -> tuple[Agent, Agent]:
    sections = LINKS[link] + ("[swarm]\nneighbourhood_cell_rad = 1.2\n" if cells else "")
    scenario = loads_scenario(torus_scenario_toml("rx", robots=8, seed=2, duration_s=10.0, sections=sections))
    agents = []
    for fast in (True, False):
        agent = Agent(AgentConfig(robot_id=0, scenario=scenario, duration_s=10.0), lambda key, payload: None)
        agent.fast_receive = fast
        assert agent.link.ideal_fifo == (link == "ideal")
        if not fast:
            agent.link.ideal_fifo = False  # the links' own path and the delay line
        agents.append(agent)
    return agents[0], agents[1]


def stream(rng: random.Random, swarm: str, cells: bool, batches: int) -> list[list[tuple[bytes, str]]]:
    """Batches of ``(payload, key)``: mostly consecutive states of robots 1-7, with every kind
    of fault mixed in."""
    seq = dict.fromkeys(range(8), 0)
    out = []
    for k in range(batches):
        t = 0.02 * k
        batch = []
        for _ in range(rng.randint(0, 12)):
            robot = rng.randrange(8)  # 0 is the receiver itself
            roll = rng.random()
            if roll < 0.6:
                seq[robot] += rng.choice((1, 1, 1, 2, 5))
                s = seq[robot]
            elif roll < 0.7:
                s = max(seq[robot] - rng.randint(0, 3), 0)  # repeated or reordered
            else:
                s = rng.choice((seq[robot] + 10_000, 2**32 - 1, rng.randrange(2**32)))  # a jump
            t_send = t - rng.uniform(0.0, 0.05)
            if rng.random() < 0.03:
                t_send = t + rng.choice((0.5, 2.0, 50.0))  # ahead of the clock, within or not
            omega = (rng.uniform(-3, 3), rng.uniform(-3, 3))
            payload = wire.RobotState(robot, s, t_send, omega, (0.1, -0.1), rng.uniform(0.05, 2.0)).to_bytes()
            sender = robot
            fault = rng.random()
            if fault < 0.03:
                payload = payload[:-3]  # short
            elif fault < 0.05:
                payload = b"CX" + payload[2:]  # magic
            elif fault < 0.07:
                payload = payload[:2] + bytes([wire.VERSION + 1]) + payload[3:]  # version
            elif fault < 0.09:
                payload = payload[:3] + bytes([wire.TargetState.TYPE]) + payload[4:]  # type
            elif fault < 0.11:
                payload = payload[:-8] + struct_nan()  # a non-finite speed bound
            elif fault < 0.14:
                sender = (robot + 1) % 8  # on another robot's key: forged
            elif fault < 0.15:
                payload = b"\x00garbage"
            elif fault < 0.16:
                payload = b"CG"  # shorter than a header
            if cells:
                cell = (math.floor(omega[0] / 1.2), math.floor(omega[1] / 1.2))
                on_cell = (payload, wire.keys.omega_cell(swarm, cell, sender))
                on_slow = (payload, wire.keys.omega_slow(swarm, sender))
                copies = rng.choice(([on_cell], [on_cell], [on_slow], [on_cell, on_slow], [on_slow, on_cell]))
                batch.extend(copies)
            else:
                key = wire.keys.omega(swarm, sender)
                if rng.random() < 0.02:
                    key = f"cgvf/{swarm}/cmd/{sender}"  # the wrong kind
                batch.append((payload, key))
        out.append(batch)
    return out


def struct_nan() -> bytes:
    import struct

    return struct.pack("<d", math.nan)


def observed(agent: Agent) -> dict[str, Any]:
    guard = agent.guard
    return {
        "counters": asdict(agent.counters),
        "rejects": agent.rejects.as_dict(),
        "guard": (dict(guard._last), dict(guard._candidate), guard.rejected, guard.resyncs),
        "links": {sender: asdict(stats) for sender, stats in agent.link.stats().items()},
        "totals": asdict(agent.link.totals()),
        "pending": sorted(agent.pending()),
    }


def neighbours(agent: Agent) -> dict[int, tuple[Any, ...]]:
    return {
        robot: (v.omega, v.t_sent, v.speed_bound, v.speed_bound_before)
        for robot, v in agent.neighbours.items()
    }


@pytest.mark.parametrize("cells", [False, True], ids=["all-to-all", "cells"])
@pytest.mark.parametrize("link", sorted(LINKS))
def test_the_shortcut_leaves_what_the_checked_path_leaves(cells: bool, link: str) -> None:
    fast, checked = agent_pair(cells, link)
    swarm = fast.cfg.scenario.swarm.id
    rng = random.Random(f"{cells}-{link}")
    last = -math.inf
    for k, batch in enumerate(stream(rng, swarm, cells, 400)):
        t = 0.02 * k + 0.001
        if k % 97 == 50:  # a robot restarts: its sequence is accepted from anywhere again
            for agent in (fast, checked):
                agent.on_liveliness(3, True)
        for agent in (fast, checked):
            agent.on_robot_states(batch, t, last)
        assert observed(fast) == observed(checked), f"batch {k}"
        # some taken before all is due: a part waits (on an ideal link, in the line) for the next
        # batch's take, which then holds states of one sender from both
        t_take = t - 0.012 if k % 5 == 3 else t
        for agent in (fast, checked):
            agent._take_inbox(t_take)
        assert neighbours(fast) == neighbours(checked), f"batch {k}"
        last = t
    # the stream did exercise what it is meant to
    rejects = checked.rejects.as_dict()
    for reason in ("short", "length", "magic", "version", "type", "non_finite", "id_mismatch",
                   "seq_backwards", "seq_jump", "from_future"):  # fmt: skip
        assert rejects.get(reason, 0) > 0, (reason, rejects)
    assert len(checked.neighbours) == 7 and checked.counters.messages_rx > 500
    if cells:
        assert checked.counters.states_duplicate > 100
    totals = checked.link.totals()
    assert totals.delayed > 0  # on the ideal link too: a FIFO's clamp
    if link == "lossy":
        assert totals.dropped_loss > 0 and totals.dropped_burst > 0


def test_well_formed_states_on_known_keys_take_the_shortcut(monkeypatch: pytest.MonkeyPatch) -> None:
    fast, _ = agent_pair(False, "ideal")
    swarm = fast.cfg.scenario.swarm.id
    calls = []
    full = wire.decode_or_count

    def counting(*args: Any, **kwargs: Any) -> Any:
        calls.append(args[2])
        return full(*args, **kwargs)

    monkeypatch.setattr(wire, "decode_or_count", counting)
    monkeypatch.setattr(wire, "_KEYS_SEEN", set())  # no key known yet
    for k in range(50):
        batch = [
            (wire.RobotState(j, k + 1, 0.02 * k, (0.1 * j, 0.0), (0.0, 0.0), 1.0).to_bytes(),
             wire.keys.omega(swarm, j))
            for j in (1, 2, 3)
        ]  # fmt: skip
        fast.on_robot_states(batch, 0.02 * k + 0.001)
    # each key once, when first heard (its check is then remembered); never again
    assert sorted(calls) == [wire.keys.omega(swarm, j) for j in (1, 2, 3)]
    assert fast.counters.messages_rx == 150 and not fast.rejects.as_dict()


def test_robot_state_fields_is_from_bytes_or_nothing(monkeypatch: pytest.MonkeyPatch) -> None:
    state = wire.RobotState(5, 17, 1.25, (0.5, -0.25), (0.1, 0.2), 0.75)
    payload, key = state.to_bytes(), wire.keys.omega("demo", 5)
    assert wire.robot_state_fields(payload, "cgvf/demo/omega/5x") is None  # a key never checked
    decoded = wire.RobotState.from_bytes(payload, key)  # checks the key, and remembers it
    got = wire.robot_state_fields(payload, key)
    assert got == (5, 17, 1.25, (0.5, -0.25), 0.75)
    assert got == (decoded.robot_id, decoded.seq, decoded.t_send, decoded.omega_rad, decoded.speed_bound_rad_s)
    assert wire.robot_state_fields(payload, wire.keys.omega("demo", 6)) is None  # another robot's key
    assert wire.robot_state_fields(payload[:-1], key) is None
    assert wire.robot_state_fields(b"CX" + payload[2:], key) is None
    assert wire.robot_state_fields(payload[:-8] + struct_nan(), key) is None
    assert wire.robot_state_fields(payload, key.encode()) is None  # type: ignore[arg-type]
    too_large = wire.RobotState._STRUCT.pack(wire.MAGIC, wire.VERSION, 1, 2**31, 1, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    far_key = f"cgvf/demo/omega/{2**31}"
    monkeypatch.setattr(wire, "_KEYS_SEEN", {(far_key, "omega", 2**31)})  # even on a key taken for good
    assert wire.robot_state_fields(too_large, far_key) is None
