"""An agent imports only what it runs: the paper's case needs neither scipy, sympy nor matplotlib."""

from __future__ import annotations

import math
import subprocess
import sys
import textwrap
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from cgvf import diagnostics

ROOT = Path(__file__).resolve().parents[2]

AGENT = textwrap.dedent(
    """
    import sys
    import agent.cli
    from agent.agent import Agent, AgentConfig
    from swarm.scenario import load_scenario

    scenario = load_scenario(sys.argv[1])
    robot = Agent(AgentConfig(robot_id=scenario.robots.ids[0], scenario=scenario, duration_s=1.0),
                  lambda key, payload: None)
    robot.step(0.0)
    robot.step(0.02)
    print(" ".join(sorted({m.split(".")[0] for m in sys.modules} & {"scipy", "sympy", "matplotlib"})))
    """
)


SWARM = textwrap.dedent(
    """
    import math, sys
    import agent.cli
    from agent.agent import Agent, AgentConfig
    from swarm import messages as wire
    from swarm.scenario import load_scenario

    scenario = load_scenario(sys.argv[1])  # the launcher's resolved file: the initial states written out
    swarm = scenario.swarm.id
    agents = []

    def publisher(robot):
        def publish(key, payload):
            if key == wire.keys.omega(swarm, robot):
                for other in agents:
                    if other.cfg.robot_id != robot:
                        other.on_robot_states([(payload, key)], now)
        return publish

    for robot in scenario.robots.ids:
        agents.append(Agent(AgentConfig(robot_id=robot, scenario=scenario, duration_s=2.0), publisher(robot)))
    now = 0.0
    for a in agents:
        a.publish_initial(0.0)
    drift = agents[0].drift_floats
    closest = math.inf
    for tick in range(50):  # 1 s at 50 Hz: states heard, target heard, diagnostics sent
        now = 0.02 * tick + (0.2 if tick >= 25 else 0.0)  # and a stall of 0.2 s: coasted
        target = wire.TargetState(tick + 1, now, (now * drift[0], now * drift[1]), drift)
        for a in agents:
            a.on_target_state(target.to_bytes(), wire.keys.target(swarm), now)
            a.step(now)
        for i, a in enumerate(agents):
            for b in agents[i + 1 :]:
                closest = min(closest, math.dist(a._omega, b._omega))
    heard = min(len(a.heard) for a in agents)  # robots each agent received a state from
    coasted = min(a.counters.coasted_s for a in agents) > 0.1
    print("numpy" in sys.modules, heard, closest > scenario.law.safe_radius, coasted)
    """
)


def test_a_swarm_of_agents_of_the_paper_case_runs_without_numpy(tmp_path: Path) -> None:
    """What the launcher hands an agent (``with_explicit_initial``): loaded, built, 22 agents
    hearing each other and the target for 1 s, stalled once (coasting, what a starved agent
    does); numpy is not imported (``cgvf.lazy``)."""
    from swarm.scenario import load_scenario, scenario_to_toml, with_explicit_initial

    resolved = tmp_path / "paper-torus.toml"
    scenario = with_explicit_initial(load_scenario(ROOT / "scenarios" / "paper-torus.toml"))
    resolved.write_text(scenario_to_toml(scenario))
    done = subprocess.run([sys.executable, "-c", SWARM, str(resolved)],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    imported, heard, apart, coasted = done.stdout.split()
    assert int(heard) == 21 and apart == "True"  # every agent heard every other, no pair <= r
    assert coasted == "True"  # every agent coasted over the stall (a starved agent's path)
    assert imported == "False"


def test_an_agent_of_the_paper_case_imports_no_scipy_sympy_or_matplotlib() -> None:
    done = subprocess.run([sys.executable, "-c", AGENT, str(ROOT / "scenarios" / "paper-torus.toml")],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == ""


@pytest.mark.parametrize("count", [2, 22, diagnostics._DENSE_MAX, diagnostics._DENSE_MAX + 1])
def test_omega_min_distance_all_pairs_agrees_with_the_tree(count: int) -> None:
    from scipy.spatial import cKDTree

    omega = np.random.default_rng(count).uniform(-3.0, 3.0, size=(count, 2))
    distance, _ = cKDTree(omega).query(omega, k=2)
    assert diagnostics.omega_min_distance(omega) == pytest.approx(float(distance[:, 1].min()), rel=1e-12)


FIRST_USE = textwrap.dedent(
    """
    import sys, threading
    import cgvf.law, cgvf.networked, swarm.link
    before = "numpy" in sys.modules
    results = []
    def use():
        results.append(cgvf.law.target_rate(3).tolist())  # numpy's first use, in 8 threads at once
    threads = [threading.Thread(target=use) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    import numpy
    rebound = all(m.np is numpy for m in (cgvf.law, cgvf.networked, swarm.link))
    print(before, results == [[-1.0, -1.0]] * 8, rebound)  # ((-1)^n, (-1)^n) for n = 3
    """
)


def test_numpy_is_imported_at_its_first_use_and_then_bound_in_every_waiting_module() -> None:
    done = subprocess.run([sys.executable, "-c", FIRST_USE], capture_output=True, text=True, timeout=60,
                          cwd=ROOT)  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.split() == ["False", "True", "True"]


def test_one_robot_law_is_the_row_the_array_path_builds() -> None:
    from cgvf.law import LawParams, OneRobotLaw
    from cgvf.networked import one_robot_gains, one_robot_params
    from swarm.scenario import build_law_params, load_scenario, one_robot_law

    base = load_scenario(ROOT / "scenarios" / "paper-torus.toml")
    per_robot = replace(base, law=replace(base.law, k=tuple((0.5 + 0.01 * i, 0.6, 0.7) for i in range(22)),
                                          c=tuple(2.0 + 0.1 * i for i in range(22))))  # fmt: skip
    for scenario in (base, per_robot):
        params = build_law_params(scenario)
        k, c = np.asarray(params.k), np.asarray(params.c)
        for index in (0, 7, 21):
            want = one_robot_params(
                LawParams(k=k[index] if k.ndim == 2 else k, c=float(c[index]) if c.ndim == 1 else float(c),
                          sensing_radius=params.sensing_radius, safe_radius=params.safe_radius, m=params.m),
                3,
            )  # fmt: skip
            row = one_robot_law(scenario, index)
            got = row.law_params()
            np.testing.assert_array_equal(got.k, want.k)
            np.testing.assert_array_equal(got.c, want.c)
            assert (got.sensing_radius, got.safe_radius) == (want.sensing_radius, want.safe_radius)
            assert got.m == want.m
            assert row.gains == one_robot_gains(want, 3)
    for bad, field in (((0.6, -1.0, 0.6), "k"), ((0.6, math.nan, 0.6), "k")):
        with pytest.raises(ValueError, match=f"^{field}:"):
            OneRobotLaw.checked(bad, 3.0, 0.6, 0.4, (-1.0, 1.0))
    with pytest.raises(ValueError, match="^c:"):
        OneRobotLaw.checked((0.6,) * 3, 0.0, 0.6, 0.4, (-1.0, 1.0))
    with pytest.raises(ValueError, match="^radii:"):
        OneRobotLaw.checked((0.6,) * 3, 3.0, 0.4, 0.6, (-1.0, 1.0))
    with pytest.raises(ValueError, match="^m:"):
        OneRobotLaw.checked((0.6,) * 3, 3.0, 0.6, 0.4, (0.0, 1.0))
