"""Scenario files: validation names the field, cases merge, resolved TOML round-trips."""

from __future__ import annotations

import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from swarm.scenario import (
    Scenario,
    ScenarioError,
    build_law_params,
    build_surface,
    initial_state,
    load_scenario,
    loads_scenario,
    scenario_to_toml,
)

REPO = Path(__file__).resolve().parents[2]

BASE = """
name = "t"
[surface]
kind = "torus"
major_radius = 6.0
minor_radius = 2.0
[law]
k = [0.6, 0.6, 0.6]
c = 3.0
sensing_radius = 0.6
safe_radius = 0.4
[robots]
count = 4
seed = 1
"""


def test_defaults_are_the_papers_case() -> None:
    scenario = loads_scenario(BASE)
    assert scenario.n == 3
    assert scenario.law.k == ((0.6, 0.6, 0.6),)
    assert scenario.law.m == (-1.0, 1.0)
    assert scenario.run.duration_s == 60.0
    assert scenario.target.heard_by_all
    assert scenario.robots.ids == (0, 1, 2, 3)


@pytest.mark.parametrize(
    ("patch", "field"),
    [
        (
            "[law]\nk = 0.6\nsensing_radius = 0.6\nsafe_radius = 0.7\n",
            "law.safe_radius: must be < law.sensing_radius (0.6), got 0.7",
        ),
        ("[law]\nk = -1.0\n", "law.k: must be a number > 0, got -1.0"),
        ("[law]\nk = [0.6, 0.6]\n", "law.k: must be a list of 3 numbers, got 2"),
        ("[law]\nk = [0.6, 0.0, 0.6]\n", "law.k[1]: must be a number > 0"),
        ("[law]\nk = [[0.6, 0.6, 0.6]]\n", "law.k: per-robot gains need 4 rows"),
        ('[law]\nc = "3"\n', 'law.c: must be a number > 0, got "3"'),
        ("[law]\nc = [1.0, 2.0]\n", "law.c: must be a list of 4 numbers, got 2"),
        ("[law]\nm = [0.0, 1.0]\n", "law.m[0]: must be non-zero"),
        ("[law]\nsensing_raduis = 0.6\n", "law.sensing_raduis: unknown key (did you mean sensing_radius?)"),
        ('[robots]\ncount = "x"\n', 'robots.count: must be an integer >= 1 and <= 10000, got "x"'),
        ("[robots]\ncount = 0\n", "robots.count: must be an integer >= 1 and <= 10000, got 0"),
        ("[robots]\ncount = 2.5\n", "robots.count: must be an integer >= 1 and <= 10000, got 2.5"),
        ("[robots]\ncount = true\n", "robots.count: must be an integer >= 1 and <= 10000, got true"),
        ("[robots]\nseed = -3\n", "robots.seed: must be an integer >= 0"),
        ("[robots]\nomega_spread_rad = 0\n", "robots.omega_spread_rad: must be a number > 0"),
        ("[robots]\ncolour = 1\n", "robots.colour: unknown key"),
        (
            "[[robots.initial]]\nid = 0\nx = [1.0, 2.0]\nomega = [0.0, 0.0]\n",
            "robots.initial[0].x: must be a list of 3 numbers",
        ),
        (
            "[[robots.initial]]\nid = 0\nx = [1.0, 2.0, 3.0]\n",
            "robots.initial[0].omega: required key is missing",
        ),
        (
            "[[robots.initial]]\nid = 0\nx = [0.0, 0.0, 0.0]\nomega = [0.0, 0.0]\n"
            "[[robots.initial]]\nid = 1\nx = [0.0, 0.0, 0.0]\nomega = [0.3, 0.0]\n",
            "robots.initial[1].omega: Assumption 2",
        ),
        (
            "[[robots.initial]]\nid = 7\nx = [0.0, 0.0, 0.0]\nomega = [0.0, 0.0]\n"
            "[[robots.initial]]\nid = 7\nx = [0.0, 0.0, 0.0]\nomega = [1.0, 0.0]\n",
            "robots.initial[1].id: robot id 7 used twice",
        ),
        (
            "[[robots.initial]]\nid = 0\nx = [0.0, 0.0, 0.0]\nomega = [0.0, 0.0]\nspeed = 1\n",
            "robots.initial[0].speed: unknown key",
        ),
        ('[surface]\nkind = "donut"\n', "surface.kind: must be one of torus | sphere"),
        ("[target]\nomega0 = [0.0]\n", "target.omega0: must be a list of 2 numbers, got 1"),
        ("[target]\nrate_hz = 0\n", "target.rate_hz: must be a number > 0 and <= 1000, got 0"),
        ('[target]\nheard_by = "some"\n', 'target.heard_by: must be "all" or a list of robot ids'),
        ("[target]\nheard_by = [0, 9]\n", "target.heard_by[1]: no robot with id 9 (robots have ids 0..3)"),
        ("[target]\nheard_by = [1, 1]\n", "target.heard_by[1]: robot id 1 listed twice"),
        ('[estimator]\ngraph = "star"\n', "estimator.graph: must be one of ring | complete | path"),
        ("[estimator]\ngraph = [[0, 0]]\n", "estimator.graph[0]: an edge must join two different robots"),
        ("[estimator]\ngraph = [[0, 5]]\n", "estimator.graph[0]: no robot with id 5"),
        ("[estimator]\ngain = -1\n", "estimator.gain: must be a number > 0"),
        ("[run]\nduration_s = 0\n", "run.duration_s: must be a number > 0, got 0"),
        ("[run]\nduration_s = 10\nsample_dt_s = 20\n", "run.sample_dt_s: must be a number > 0 and <= 10"),
        ('[run]\nmethod = "euler"\n', "run.method: must be one of RK45"),
        ("[run]\nmetrics_window_s = inf\n", "run.metrics_window_s: must be a number > 0"),
        ('[swarm]\nid = "a/b"\n', "swarm.id: must be letters, digits"),
        ('[swarm]\nvehicles = "drones"\n', "swarm.vehicles: must be one of ideal | mavlink"),
        ("[swarm]\ncontrol_rate_hz = -50\n", "swarm.control_rate_hz: must be a number > 0"),
        ("[swarm]\nsubstep_s = 0.05\n", "swarm.substep_s: must be < 0.05 s (2 h gap_rate < 1), got 0.05"),
        ("[swarm]\nsubstep_s = 0\n", "swarm.substep_s: must be a number > 0"),
        ("[swarm]\ndiagnostics_rate_hz = 0\n", "swarm.diagnostics_rate_hz: must be a number > 0"),
        ("[mavlink]\ncommand_lag_s = 11\n", "mavlink.command_lag_s: must be a number >= 0 and <= 10"),
        ("[link]\nloss = 1.5\n", "link.loss: must be a number >= 0 and <= 1, got 1.5"),
        ("[link]\nreorder = 1\n", "link.reorder: must be true or false, got 1"),
        ("[link.burst]\np_good_to_bad = 0.1\n", "link.burst.p_bad_to_good: required key is missing"),
        ("[[link.override]]\nfrom = 99\nloss = 0.5\n", "link.override[0].from: no robot with id 99"),
        (
            "[[link.override]]\nfrom = 1\nlos = 0.5\n",
            "link.override[0].los: unknown key (did you mean loss?)",
        ),
        ('[mavlink]\nprofile = "inav"\n', "mavlink.profile: must be one of ardupilot | px4"),
        ("[mavlink]\nbase_port = 80\n", "mavlink.base_port: must be an integer >= 1024"),
        ("[mavlink]\nhome = [91.0, 8.5, 400.0]\n", "mavlink.home[0]: latitude must be in [-90, 90]"),
        ('[mavlink]\nsigning = "yes"\n', 'mavlink.signing: must be true or false, got "yes"'),
        ('[[mavlink.vehicle]]\nid = 12\nprofile = "px4"\n', "mavlink.vehicle[0].id: no robot with id 12"),
        ("[lawx]\nk = 1\n", "lawx: unknown key (did you mean law?)"),
        ("[cases.a]\nrun = { duraton_s = 5 }\n", "run.duraton_s: unknown key (did you mean duration_s?)"),
        ("name = 3\n", "name: must be a string, got 3"),
    ],
)
def test_bad_values_name_the_field(patch: str, field: str) -> None:
    text = _patched(BASE, patch)
    with pytest.raises(ScenarioError) as info:
        loads_scenario(text)
    message = str(info.value)
    assert "\n" not in message
    assert field in message


def _patched(base: str, patch: str) -> str:
    """BASE with the patch's tables merged (a table in the patch replaces keys of the same table)."""
    data = tomllib.loads(base)
    extra = tomllib.loads(patch)
    if "initial" in extra.get("robots", {}):
        del data["robots"]["count"]  # the explicit list decides the count
    for key, value in extra.items():
        if isinstance(value, dict) and isinstance(data.get(key), dict):
            data[key].update(value)
        else:
            data[key] = value
    return tomli_w.dumps(data)


def test_patch_helper_really_merges() -> None:
    text = _patched(BASE, "[law]\nc = 7.0\n")
    assert loads_scenario(text).law.c == (7.0,)
    assert loads_scenario(text).law.sensing_radius == 0.6


@pytest.mark.parametrize(
    ("text", "where"),
    [
        ('name = "t"\n[law\nk = 1\n', "<string>:2: invalid TOML"),
        ('name = "t"\n\n\nk = [1, 2\n', "<string>:4: invalid TOML"),
        ('name = "t"\nname = "u"\n', "<string>:2: invalid TOML"),
    ],
)
def test_toml_syntax_errors_give_line(text: str, where: str) -> None:
    with pytest.raises(ScenarioError, match=None) as info:
        loads_scenario(text)
    assert str(info.value).startswith(where)


def test_file_errors_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="no such scenario file"):
        load_scenario(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[surface\n")
    with pytest.raises(ScenarioError) as info:
        load_scenario(bad)
    assert str(info.value).startswith(f"{bad}:1: invalid TOML")


CASES = (
    BASE
    + """
[cases.first]
robots = { seed = 11 }
[cases.second]
robots = { seed = 12, count = 6 }
law = { c = 2.0 }
"""
)


def test_cases_merge_deep_and_default_to_first() -> None:
    first = loads_scenario(CASES)
    assert first.case == "first" and first.robots.seed == 11 and first.robots.count == 4
    second = loads_scenario(CASES, case="second")
    assert second.robots.seed == 12 and second.robots.count == 6
    # deep merge: the rest of [law] stays
    assert second.law.c == (2.0,) and second.law.k == ((0.6, 0.6, 0.6),)
    with pytest.raises(ScenarioError, match=r"case: no case named \"third\" \(available: first, second\)"):
        loads_scenario(CASES, case="third")
    with pytest.raises(ScenarioError, match="case: the scenario defines no"):
        loads_scenario(BASE, case="first")


def test_case_key_selects_default_case() -> None:
    scenario = loads_scenario('case = "second"\n' + CASES)
    assert scenario.case == "second" and scenario.robots.seed == 12


def test_overrides_apply_last_and_are_validated() -> None:
    scenario = loads_scenario(CASES, case="second", overrides={"run.duration_s": 5.0, "robots.seed": 3})
    assert scenario.run.duration_s == 5.0 and scenario.robots.seed == 3
    with pytest.raises(ScenarioError, match="run.duration_s: must be a number > 0, got -1"):
        loads_scenario(BASE, overrides={"run.duration_s": -1})
    with pytest.raises(ScenarioError, match="runs.duration_s: unknown scenario field"):
        loads_scenario(BASE, overrides={"runs.duration_s": 1.0})


ROUND_TRIP = (
    'description = "every kind of value: \\"quotes\\", unicode \u03a9, tabs\\t"\n'
    + BASE.replace("count = 4\nseed = 1\n", "")
    + """[[robots.initial]]
id = 3
x = [8.0, 0.0, 0.0]
omega = [0.0, 0.0]
[[robots.initial]]
id = 5
x = [7.5, 1.0, 0.5]
omega = [0.5, 0.5]
[target]
heard_by = [5]
[estimator]
graph = [[3, 5]]
gain = 2.5
[link]
loss = 0.1
[link.burst]
p_good_to_bad = 0.01
p_bad_to_good = 0.2
loss_good = 0.0
loss_bad = 1.0
[[link.override]]
from = "target"
to = 5
delay_s = 0.25
[[mavlink.vehicle]]
id = 3
profile = "px4"
"""
)


def test_round_trip_scenario_toml_scenario() -> None:
    original = loads_scenario(ROUND_TRIP)
    text = scenario_to_toml(original)
    again = loads_scenario(text)
    assert again == original
    assert isinstance(again, Scenario)
    assert again.robots.ids == (3, 5)
    assert again.mavlink.profile_of(3) == "px4" and again.mavlink.profile_of(5) == "ardupilot"
    assert again.link.burst is not None and again.link.burst.loss_bad == 1.0
    # the resolved file is complete: every section is written out
    data = tomllib.loads(text)
    assert {"surface", "law", "target", "estimator", "robots", "run", "swarm", "link", "mavlink"} <= set(data)
    assert "cases" not in data


def test_round_trip_keeps_the_case() -> None:
    original = loads_scenario(CASES, case="second")
    again = loads_scenario(scenario_to_toml(original))
    assert again == original and again.case == "second"
    assert loads_scenario(scenario_to_toml(original), case="second") == original


def test_per_robot_gains_round_trip_and_build() -> None:
    text = _patched(
        BASE,
        "[law]\nk = [[0.6, 0.6, 0.6], [0.5, 0.5, 0.5], [0.4, 0.4, 0.4], [1, 1, 1]]\n"
        "c = [1.0, 2.0, 3.0, 4.0]\n",
    )
    scenario = loads_scenario(text)
    assert loads_scenario(scenario_to_toml(scenario)) == scenario
    params = build_law_params(scenario)
    assert np.asarray(params.k).shape == (4, 3)
    assert np.asarray(params.c).shape == (4,)


def test_build_law_and_surface_from_paper_values() -> None:
    scenario = loads_scenario(BASE)
    params = build_law_params(scenario)
    assert params.R == 0.6 and params.r == 0.4
    np.testing.assert_allclose(params.k, [0.6, 0.6, 0.6])
    surface = build_surface(scenario)
    point = surface.evaluate(np.array([[0.0, 0.0]]))
    np.testing.assert_allclose(point.f, [[8.0, 0.0, 0.0]])


def test_explicit_initial_state_used_as_given() -> None:
    x0, omega0, report = initial_state(loads_scenario(ROUND_TRIP))
    np.testing.assert_allclose(x0, [[8.0, 0.0, 0.0], [7.5, 1.0, 0.5]])
    np.testing.assert_allclose(omega0, [[0.0, 0.0], [0.5, 0.5]])
    assert "Assumption 2 holds" in report


def test_generated_initial_state_satisfies_assumption_2() -> None:
    pytest.importorskip("cgvf.simulate")
    scenario = loads_scenario(BASE.replace("count = 4", "count = 22"))
    x0, omega0, report = initial_state(scenario)
    assert x0.shape == (22, 3) and omega0.shape == (22, 2)
    dist = np.linalg.norm(omega0[:, None] - omega0[None, :], axis=2) + np.eye(22) * 1e9
    assert dist.min() > scenario.law.safe_radius
    assert "Assumption 2" in report


@pytest.mark.parametrize("path", sorted((REPO / "scenarios").glob("*.toml")), ids=lambda p: p.name)
def test_shipped_scenarios_load_and_round_trip(path: Path) -> None:
    scenario = load_scenario(path)
    assert loads_scenario(scenario_to_toml(scenario)) == scenario


def test_the_compensated_lag_defaults_to_the_vehicles_own() -> None:
    plain = loads_scenario(BASE)
    assert plain.mavlink.command_lag_s is None
    assert plain.mavlink.lag_compensated_s == plain.mavlink.velocity_lag_s == 0.1
    real = loads_scenario(_patched(BASE, "[mavlink]\nvelocity_lag_s = 0.1\ncommand_lag_s = 0.25\n"))
    assert real.mavlink.lag_compensated_s == 0.25
    again = loads_scenario(scenario_to_toml(real))  # the resolved file a run writes keeps it
    assert again.mavlink.command_lag_s == 0.25 and again.swarm.substep_s == real.swarm.substep_s == 0.02


@pytest.mark.parametrize(
    ("patch", "field"),
    [
        ("[robots]\ncount = 100000\n", "robots.count: must be an integer >= 1 and <= 10000, got 100000"),
        (
            '[swarm]\nvehicles = "mavlink"\n[robots]\ncount = 300\n',
            "robots.count: must be an integer >= 1 and <= 254, got 300",
        ),
        ("[swarm]\ncontrol_rate_hz = 1e9\n", "swarm.control_rate_hz: must be a number > 0 and <= 1000"),
        ("[target]\nrate_hz = 1e9\n", "target.rate_hz: must be a number > 0 and <= 1000"),
        (
            "[mavlink]\ntelemetry_rate_hz = 1e6\n",
            "mavlink.telemetry_rate_hz: must be a number > 0 and <= 1000",
        ),
    ],
)
def test_limits_are_checked_first_with_the_real_reason(patch: str, field: str) -> None:
    with pytest.raises(ScenarioError) as info:
        loads_scenario(_patched(BASE, patch))
    assert field in str(info.value)


def test_a_hook_runs_only_when_allowed_and_never_from_the_standard_library(tmp_path: Path) -> None:
    marker = tmp_path / "ran"
    module = tmp_path / "hook_surface_mod.py"
    module.write_text(
        "from pathlib import Path\n"
        "from cgvf.surfaces import Torus\n"
        f"def make(**_params):\n    Path({str(marker)!r}).write_text('x')\n    return Torus(6.0, 2.0)\n"
    )
    sys.path.insert(0, str(tmp_path))
    try:
        hook = '[surface]\nkind = "hook"\nhook = "hook_surface_mod:make"\n'
        with pytest.raises(ScenarioError, match="surface.hook: hook_surface_mod:make is Python code"):
            loads_scenario(_patched(BASE, hook))
        assert not marker.exists()
        for stdlib in ("os:system", "subprocess:getoutput"):
            text = _patched(BASE, f'[surface]\nkind = "hook"\nhook = "{stdlib}"\nallow_hook = true\n')
            with pytest.raises(ScenarioError, match="standard-library module"):
                loads_scenario(text)
        allowed = loads_scenario(_patched(BASE, hook + "allow_hook = true\n"))
        assert marker.exists()
        again = loads_scenario(scenario_to_toml(allowed))  # the children of cgvf up load this
        assert again.surface.params["allow_hook"] is True
    finally:
        sys.path.remove(str(tmp_path))


def test_assumption_2_names_the_pair_the_all_pairs_matrix_names() -> None:
    # the check runs in floats (an agent loads its scenario without numpy); its reference is the
    # all-pairs distance matrix and its first minimum, on random and on grid (tied) states
    from swarm.scenario import RobotInitial, RobotsConfig, ScenarioError, _check_assumption_2

    def matrix(w: np.ndarray, r: float) -> tuple[int, int, str] | None:
        dist = np.linalg.norm(w[:, None] - w[None], axis=2) + np.diag(np.full(len(w), np.inf))
        i, j = np.unravel_index(np.argmin(dist), dist.shape)
        return None if dist[i, j] > r else (*sorted((int(i), int(j))), f"{float(dist[i, j]):.6g}")

    rng = np.random.default_rng(5)
    raised = 0
    for trial in range(400):
        count = int(rng.integers(2, 30))
        w = rng.integers(-5, 6, (count, 2)) * 0.3 if trial % 2 else rng.uniform(-3, 3, (count, 2))
        r = float(rng.choice([0.1, 0.3, 0.4, 0.5]))
        robots = RobotsConfig.__new__(RobotsConfig)
        object.__setattr__(robots, "initial", tuple(RobotInitial(k, (0.0, 0.0, 0.0), (float(a), float(b)))
                                                    for k, (a, b) in enumerate(w)))  # fmt: skip
        want = matrix(w, r)
        if want is None:
            _check_assumption_2(robots, r)
            continue
        lo, hi, value = want
        with pytest.raises(ScenarioError) as caught:
            _check_assumption_2(robots, r)
        assert str(caught.value).startswith(f"robots.initial[{hi}].omega: Assumption 2")
        assert str(caught.value).endswith(f"got {value} to robots.initial[{lo}]")
        raised += 1
    assert 100 < raised < 400  # both outcomes, ties among them
