"""Link model: measured statistics match the configuration; reproducible; FIFO unless reorder.

Statistical tolerances: n = 50000 messages per check, and each estimate must lie within
4 standard errors of its configured value (a false failure rate of ~6e-5 per check). The seeds
are fixed, so a run is deterministic; the tolerance says the check would also pass for other seeds.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm.link import (
    BurstConfig,
    DelayLine,
    LinkConfig,
    LinkModel,
    LinkOverride,
    parse_link_config,
)

N = 50_000
PERIOD_S = 0.02  # 50 Hz


def _run(config: LinkConfig, sender: int | str = 1, receiver: int = 2, n: int = N) -> list[float | None]:
    model = LinkModel(config, receiver)
    return [model.decide(sender, k * PERIOD_S) for k in range(n)]


def test_bernoulli_loss_rate() -> None:
    p = 0.2
    out = _run(LinkConfig(loss=p, seed=7))
    measured = sum(d is None for d in out) / N
    assert abs(measured - p) < 4 * math.sqrt(p * (1 - p) / N)


def _runs(dropped: list[bool], value: bool) -> list[int]:
    lengths, current = [], 0
    for d in dropped:
        if d == value:
            current += 1
        elif current:
            lengths.append(current)
            current = 0
    return lengths


def test_gilbert_elliott_burst_lengths_and_loss() -> None:
    burst = BurstConfig(p_good_to_bad=0.05, p_bad_to_good=0.25, loss_good=0.0, loss_bad=1.0)
    out = _run(LinkConfig(burst=burst, seed=3))
    dropped = [d is None for d in out]
    bursts = np.array(_runs(dropped, True))
    # bursts are geometric with mean 1/p_bg = 4, variance (1-p)/p^2
    p = burst.p_bad_to_good
    mean_expected, std_expected = 1 / p, math.sqrt(1 - p) / p
    assert abs(bursts.mean() - mean_expected) < 4 * std_expected / math.sqrt(len(bursts))
    gaps = np.array(_runs(dropped, False))
    q = burst.p_good_to_bad
    assert abs(gaps.mean() - 1 / q) < 4 * (math.sqrt(1 - q) / q) / math.sqrt(len(gaps))
    # the stationary loss: correlated samples, so the standard error uses the burst count
    measured = sum(dropped) / N
    assert burst.expected_loss == pytest.approx(1 / 6)
    assert abs(measured - burst.expected_loss) < 4 * math.sqrt(burst.expected_loss / len(bursts))


def test_totals_are_the_sum_over_every_link() -> None:
    # totals() is kept as the links count (an agent reads it at its diagnostics rate): it must be
    # the per-link counters summed, for every counter, with lossy, bursty, delayed, reordering links
    config = LinkConfig(
        loss=0.1, burst=BurstConfig(0.05, 0.25), delay_s=0.01, jitter_s=0.05, reorder=True, seed=4,
        overrides=(LinkOverride(3, 9, loss=0.0, burst=None, delay_s=0.0, jitter_s=0.0),),
    )  # fmt: skip
    model = LinkModel(config, 9)
    rng = np.random.default_rng(5)
    for k in range(20_000):
        sender = int(rng.integers(0, 6))
        model.decide(sender, k * 0.001, k * 0.001 - float(rng.uniform(0.0, 0.004)))
    summed = {name: sum(getattr(stats, name) for stats in model.stats().values())
              for name in model.totals().as_dict()}  # fmt: skip
    assert model.totals().as_dict() == summed
    assert all(summed[name] > 0 for name in ("dropped_loss", "dropped_burst", "delayed", "reordered"))
    assert summed["received"] == 20_000


def test_burst_and_bernoulli_counted_separately() -> None:
    model = LinkModel(LinkConfig(loss=0.1, burst=BurstConfig(0.05, 0.25), seed=1), 0)
    for k in range(N):
        model.decide(5, k * PERIOD_S)
    stats = model.stats()[5]
    assert stats.received == N
    assert stats.delivered + stats.dropped_loss + stats.dropped_burst == N
    # Bernoulli loss applies only to what the chain let through
    survivors = N - stats.dropped_burst
    assert abs(stats.dropped_loss / survivors - 0.1) < 4 * math.sqrt(0.09 / survivors)
    assert abs(stats.dropped_burst / N - 1 / 6) < 0.02


def test_delay_distribution_uniform_jitter() -> None:
    delay, jitter = 0.1, 0.04
    model = LinkModel(LinkConfig(delay_s=delay, jitter_s=jitter, reorder=True, seed=11), 0)
    t = np.arange(N) * PERIOD_S
    delays = np.array([model.decide(1, float(tk)) - tk for tk in t])  # type: ignore[operator]
    std = jitter / math.sqrt(12)
    assert abs(delays.mean() - (delay + jitter / 2)) < 4 * std / math.sqrt(N)
    # standard error of the sample std of a uniform: std * sqrt((kurtosis - 1) / (4 N)), kurtosis 9/5
    assert abs(delays.std() - std) < 4 * std * math.sqrt(0.8 / (4 * N))
    assert delays.min() >= delay - 1e-12
    assert delays.min() < delay + jitter * 1e-3  # the lower bound is reached
    assert delays.max() <= delay + jitter + 1e-12
    assert model.totals().delayed == N


def test_delay_counts_from_sender_stamp() -> None:
    model = LinkModel(LinkConfig(delay_s=0.1), 0)
    assert model.decide(1, t_receive=10.03, t_send=10.0) == pytest.approx(10.1)
    # already older than the configured delay: delivered at once, never in the past
    assert model.decide(1, t_receive=20.5, t_send=20.0) == 20.5


def test_same_seed_same_decisions_independent_of_other_links() -> None:
    config = LinkConfig(loss=0.3, delay_s=0.05, jitter_s=0.05, reorder=True, seed=42)
    alone = LinkModel(config, 0)
    mixed = LinkModel(config, 0)
    a = [alone.decide(1, k * PERIOD_S) for k in range(2000)]
    b = []
    for k in range(2000):
        mixed.decide(2, k * PERIOD_S)  # other traffic interleaved
        mixed.decide("target", k * PERIOD_S)
        b.append(mixed.decide(1, k * PERIOD_S))
    assert a == b
    other_seed = LinkModel(LinkConfig(loss=0.3, delay_s=0.05, jitter_s=0.05, reorder=True, seed=43), 0)
    assert [other_seed.decide(1, k * PERIOD_S) for k in range(2000)] != a
    # links differ from each other (seeded by sender and receiver)
    assert [LinkModel(config, 0).decide(2, k * PERIOD_S) for k in range(2000)] != a
    assert [LinkModel(config, 3).decide(1, k * PERIOD_S) for k in range(2000)] != a


def test_fifo_without_reorder_and_overtaking_with_it() -> None:
    base = dict(delay_s=0.05, jitter_s=0.2, seed=5)  # jitter >> period: overtaking is likely
    fifo = _run(LinkConfig(**base, reorder=False), n=5000)  # type: ignore[arg-type]
    assert all(b >= a for a, b in zip(fifo, fifo[1:], strict=False))  # type: ignore[operator]
    free = LinkModel(LinkConfig(**base, reorder=True), 2)  # type: ignore[arg-type]
    times = [free.decide(1, k * PERIOD_S) for k in range(5000)]
    overtaken = sum(b < a for a, b in zip(times, times[1:], strict=False))  # type: ignore[operator]
    assert overtaken > 100
    assert free.stats()[1].reordered > 100


def test_ideal_links_pass_through() -> None:
    model = LinkModel(LinkConfig(), 0)
    assert [model.decide(1, t) for t in (0.0, 0.02, 0.04)] == [0.0, 0.02, 0.04]
    assert model.totals().as_dict() == dict(received=3, dropped_loss=0, dropped_burst=0, delivered=3,
                                            delayed=0, reordered=0)


@pytest.mark.parametrize("seed", range(6))
def test_the_ideal_fifo_tally_decides_as_the_links_do(seed: int) -> None:
    """``LinkModel.ideal_fifo`` (every link ideal and FIFO) against the general path on the same
    config: the same fates, per-sender stats and totals after every batch, over arrivals that
    go back in time (clamped and counted delayed), repeat, jump ahead, are NaN or infinite."""
    rng = np.random.default_rng(seed)
    tally, links = LinkModel(LinkConfig(), 0), LinkModel(LinkConfig(), 0)
    links.ideal_fifo = False
    assert tally.ideal_fifo
    senders: list[int | str] = [1, 2, 3, 7, "target"]
    t = 0.0
    for _ in range(300):
        batch = []
        for _ in range(int(rng.integers(0, 9))):
            roll = rng.random()
            t += float(rng.uniform(0.0, 0.01))
            at = t
            if roll < 0.15:
                at = t - float(rng.uniform(0.0, 0.1))  # earlier than the sender's last
            elif roll < 0.2:
                at = float(rng.choice([math.nan, math.inf, -math.inf]))
            elif roll < 0.25:
                at = float(np.floor(t * 10) / 10)  # a repeat of an earlier arrival
            t_send = None if rng.random() < 0.3 else at - 0.001
            batch.append((senders[int(rng.integers(len(senders)))], at, t_send))
        got, want = tally.decide_many(batch), links.decide_many(batch)
        assert [repr(x) for x in got] == [repr(x) for x in want]  # repr: NaN equal to NaN
        assert tally.stats() == links.stats()
        assert tally.totals() == links.totals()
    totals = links.totals()
    assert totals.delayed > 50 and totals.received > 1000 and totals.reordered == 0


@pytest.mark.parametrize("settings", [{"loss": 0.1}, {"delay_s": 0.01}, {"jitter_s": 0.01}, {"reorder": True},
                                      {"burst": BurstConfig(0.1, 0.5)},
                                      {"overrides": (LinkOverride(sender=3, receiver="*", loss=0.0),)}])
def test_the_ideal_fifo_tally_is_only_for_a_model_without_impairments(settings: dict[str, object]) -> None:
    assert LinkModel(LinkConfig(), 0).ideal_fifo
    assert not LinkModel(LinkConfig(**settings), 0).ideal_fifo  # type: ignore[arg-type]


def test_overrides_per_link() -> None:
    config = parse_link_config({
        "loss": 0.1,
        "override": [
            {"from": 3, "to": 4, "loss": 0.5},
            {"from": "target", "to": "*", "delay_s": 0.2},
            {"from": "*", "to": 9, "loss": 0.0, "reorder": True},
        ],
    })
    assert config.for_link(3, 4).loss == 0.5
    assert config.for_link(4, 3).loss == 0.1
    assert config.for_link("target", 7).delay_s == 0.2 and config.for_link("target", 7).loss == 0.1
    assert config.for_link(3, 9).loss == 0.0 and config.for_link(3, 9).reorder
    assert parse_link_config(config.as_dict()) == config
    measured = sum(d is None for d in _run(config, sender=3, receiver=4, n=N)) / N
    assert abs(measured - 0.5) < 4 * math.sqrt(0.25 / N)


@pytest.mark.parametrize(
    ("mapping", "message"),
    [
        ({"loss": 1.5}, r"link.loss: must be a number >= 0 and <= 1, got 1.5"),
        ({"loss": "x"}, r'link.loss: must be a number >= 0 and <= 1, got "x"'),
        ({"delay_s": -0.1}, r"link.delay_s: must be a number >= 0, got -0.1"),
        ({"jitter_s": math.nan}, r"link.jitter_s: must be a number >= 0, got nan"),
        ({"reorder": 1}, r"link.reorder: must be true or false"),
        ({"seed": -1}, r"link.seed: must be an integer >= 0"),
        ({"lost": 0.1}, r"link.lost: unknown key \(did you mean loss\?\)"),
        ({"burst": {"p_good_to_bad": 0.1}}, r"link.burst.p_bad_to_good: required key is missing"),
        ({"burst": {"p_good_to_bad": 0.1, "p_bad_to_good": 0.0}},
         r"link.burst.p_bad_to_good: must be a number > 0 and <= 1"),
        ({"override": [{"from": -2, "loss": 0.1}]}, r"link.override\[0\].from: must be an integer >= 0"),
        ({"override": [{"from": 1, "to": 2, "loss": 2}]},
         r"link.override\[0\].loss: must be a number >= 0 and <= 1"),
    ],
)
def test_bad_config_names_the_field(mapping: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        parse_link_config(mapping)


def test_delay_line_releases_in_delivery_order() -> None:
    line: DelayLine[str] = DelayLine()
    line.push(0.3, "c")
    line.push(0.1, "a")
    line.push(0.2, "b1")
    line.push(0.2, "b2")
    assert line.next_due() == 0.1
    assert line.pop_due(0.05) == []
    assert line.pop_due(0.2) == ["a", "b1", "b2"]
    assert len(line) == 1 and line.pop_due(1.0) == ["c"] and line.next_due() is None


def test_override_dataclass_wildcards() -> None:
    assert LinkOverride().matches(1, 2)
    from_target = LinkOverride(sender="target")
    assert from_target.matches("target", 2) and not from_target.matches(1, 2)


# swarm.clock lives with the link model's tests: both are the time side of receiving.


def test_swarm_clock_counts_from_the_epoch() -> None:
    import threading
    import time

    from swarm.clock import SwarmClock

    clock = SwarmClock(epoch=time.time() - 100.0)
    assert 99.9 < clock.now() < 110.0
    stop = threading.Event()
    stop.set()
    assert clock.sleep_until(clock.now() + 60.0, stop) is False  # a set stop returns at once
    target = clock.now() + 0.02
    assert clock.sleep_until(target) and clock.now() >= target
    with pytest.raises(ValueError, match="epoch"):
        SwarmClock(math.nan)


def test_virtual_clock_moves_only_when_told() -> None:
    from swarm.clock import VirtualClock

    clock = VirtualClock(1.0)
    assert clock.now() == 1.0 and clock.advance(0.5) == 1.5
    assert clock.sleep_until(3.0) and clock.now() == 3.0
    assert clock.sleep_until(2.0) and clock.now() == 3.0  # never backwards
    with pytest.raises(ValueError, match="dt_s"):
        clock.advance(-1.0)
