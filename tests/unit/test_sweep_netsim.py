"""The fast networked simulator is the reference one, restated on dense arrays: both run the
same cases and must agree to rounding (trajectories, the law's outputs, the link counters).
If the dense engine dropped a delivery, applied one out of order, mis-stepped the promises or
left the safety filter out, the trajectories would part by far more than the tolerance."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from lab.netsim import simulate_networked, simulate_networked_reference
from swarm.scenario import load_scenario

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"


def _agree(scenario: Any, **kwargs: Any) -> tuple[dict[str, Any], dict[str, Any]]:
    fast, fast_links = simulate_networked(scenario, **kwargs)
    link = {k: kwargs.pop(k) for k in ("jitter_s", "burst") if k in kwargs}
    if link:  # the reference takes the whole link table
        from lab.netsim import _link_config

        kwargs["link_config"] = _link_config(
            scenario, kwargs.pop("delay_s", None), kwargs.pop("loss", None), link.get("jitter_s"),
            link.get("burst"),
        )  # fmt: skip
    ref, ref_links = simulate_networked_reference(scenario, **kwargs)
    assert fast_links == ref_links
    assert set(fast) == set(ref)
    for key in ref:
        if key == "robot_ids":
            assert list(fast[key]) == list(ref[key])
            continue
        assert fast[key].shape == ref[key].shape, key
        np.testing.assert_allclose(fast[key], ref[key], rtol=0, atol=1e-8, err_msg=key)
    return fast, fast_links


def test_dense_engine_equals_the_reference_with_delay_and_loss() -> None:
    scenario = load_scenario(SCENARIOS / "paper-torus.toml", case="case1")
    arrays, links = _agree(scenario, delay_s=0.1, loss=0.2, duration_s=1.5)
    assert links["dropped_loss"] > 0 and links["delayed"] == links["delivered"]
    # the case is not trivial: the safety rule and the barrier act in the first second
    assert np.ptp(arrays["omega"][:, :, 0]) > 0.1


def test_dense_engine_equals_the_reference_with_jitter_bursts_and_the_estimator() -> None:
    scenario = load_scenario(SCENARIOS / "paper-torus-estimator.toml")
    burst = {"p_good_to_bad": 0.05, "p_bad_to_good": 0.3}
    _, links = _agree(scenario, delay_s=0.02, loss=0.05, jitter_s=0.03, burst=burst, duration_s=1.5)
    assert links["dropped_burst"] > 0


def test_dense_engine_on_ideal_links() -> None:
    scenario = load_scenario(SCENARIOS / "paper-torus.toml", case="case2")
    _agree(scenario, delay_s=0.0, loss=0.0, duration_s=1.0, seed=3)


@pytest.mark.parametrize("rate", [10.0])
def test_a_grid_coarser_than_the_substep_takes_the_reference_path(rate: float) -> None:
    scenario = load_scenario(SCENARIOS / "paper-torus.toml", overrides={"swarm.control_rate_hz": rate})
    fast, _ = simulate_networked(scenario, duration_s=0.3, substeps_per_tick=1)
    ref, _ = simulate_networked_reference(scenario, duration_s=0.3, substeps_per_tick=1)
    np.testing.assert_array_equal(fast["omega"], ref["omega"])
