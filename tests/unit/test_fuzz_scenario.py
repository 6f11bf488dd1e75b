"""Fuzz the scenario loader and the expression parser (issue 8, fuzz; issue 8 part 6: bad scenarios).

``swarm.scenario.loads_scenario`` gets random text, TOML-ish text, and the real scenarios of
``scenarios/`` with random values (any TOML type, NaN, inf, huge integers, odd strings) put into
their real keys; only :class:`ScenarioError` may come out, with a one-line message. The expression
surface's parser (``make_surface("expression", ...)``) gets random arithmetic and random text; only
:class:`SurfaceError` may come out, and each call returns within a second of CPU time (CPU, not wall
clock, so other work on a shared machine cannot fail it; the bound is the issue's "bounded in time").

Hook surfaces are left out on purpose: a hook runs user code, which a fuzzer must not pick at random.
"""

from __future__ import annotations

import math
import time
import tomllib
from pathlib import Path
from typing import Any

import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cgvf.surfaces import SurfaceError, make_surface
from swarm.fields import ScenarioError
from swarm.scenario import loads_scenario

FUZZ = settings(
    derandomize=True, deadline=None, max_examples=150, suppress_health_check=[HealthCheck.too_slow]
)
SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"
BASES = {
    path.name: tomllib.loads(path.read_text(encoding="utf-8")) for path in sorted(SCENARIOS.glob("*.toml"))
}
CPU_BOUND_S = 1.0

toml_scalars = st.one_of(
    st.integers(-(2**63), 2**63 - 1),
    st.sampled_from((0, 1, -1, 2, 254, 255, 256, 1023, 1024, 65535, 65536, 100_000, 2**31, 10**9)),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from((math.nan, math.inf, -math.inf, 0.0, -0.0, 1e-300, 1e300, 1e9)),
    st.booleans(),
    st.text(max_size=20),
    st.sampled_from(("all", "torus", "mavlink", "ideal", "hook", "os:system", "(9**9)**(9**9)", "")),
)
toml_values = st.recursive(
    toml_scalars,
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(min_size=1, max_size=8), inner, max_size=3)
    ),
    max_leaves=8,
)


def one_line_scenario_error(text: str) -> None:
    try:
        loads_scenario(text)
    except ScenarioError as error:
        message = str(error)
        assert message and "\n" not in message, repr(message)


def leaves(table: dict[str, Any], prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    """Every key path of a parsed TOML document, tables and values alike."""
    paths = []
    for key, value in table.items():
        paths.append((*prefix, key))
        if isinstance(value, dict):
            paths += leaves(value, (*prefix, key))
    return paths


def with_value(table: dict[str, Any], path: tuple[str, ...], value: Any) -> dict[str, Any]:
    out = dict(table)
    if len(path) == 1:
        out[path[0]] = value
    else:
        out[path[0]] = with_value(out[path[0]], path[1:], value)
    return out


def is_hook(table: dict[str, Any]) -> bool:
    text = repr(table)
    return "hook" in text


@FUZZ
@given(text=st.text(max_size=400))
def test_random_text_gives_only_a_one_line_scenario_error(text: str) -> None:
    one_line_scenario_error(text)


@FUZZ
@given(
    lines=st.lists(
        st.one_of(
            st.builds(
                lambda t: f"[{t}]",
                st.sampled_from(
                    (
                        "surface",
                        "law",
                        "robots",
                        "run",
                        "swarm",
                        "mavlink",
                        "target",
                        "link",
                        "cases.x",
                        "estimator",
                    )
                )
                | st.text(),
            ),
            st.builds(
                lambda k, v: f"{k} = {v}",
                st.sampled_from(
                    (
                        "kind",
                        "count",
                        "k",
                        "c",
                        "seed",
                        "duration_s",
                        "f",
                        "major_radius",
                        "vehicles",
                        "base_port",
                    )
                )
                | st.text(max_size=8),
                st.text(max_size=30),
            ),
            st.text(max_size=30),
        ),
        max_size=12,
    )
)
def test_toml_ish_text_gives_only_a_one_line_scenario_error(lines: list[str]) -> None:
    one_line_scenario_error("\n".join(lines))


@settings(FUZZ, max_examples=80)
@given(base=st.sampled_from(sorted(BASES)), data=st.data(), value=toml_values)
def test_random_values_in_real_keys_give_only_a_one_line_scenario_error(
    base: str, data: st.DataObject, value: Any
) -> None:
    table = BASES[base]
    path = data.draw(st.sampled_from(leaves(table)))
    changed = with_value(table, path, value)
    if is_hook(changed):
        return
    try:
        text = tomli_w.dumps(changed)
    except (TypeError, ValueError):
        return  # not representable as TOML (tomli_w refuses it): not an input a file can hold
    one_line_scenario_error(text)


# --------------------------------------------------------------------------- expressions

SYMBOLS = ("w1", "w2", "a", "b", "x", "pi", "E", "sin", "__import__", "os")
FUNCTIONS = ("sin", "cos", "tan", "exp", "log", "sqrt", "tanh", "atan2", "abs", "open", "eval")
numbers = st.one_of(
    st.integers(-(10**6), 10**6).map(str),
    st.sampled_from(
        ("9", "99", "9**9", "1e308", "1e-308", "0", "0.0", "10**100", "2**64", "1j", "nan", "inf")
    ),
    st.floats(allow_nan=False, allow_infinity=False).map(repr),
)
expressions = st.recursive(
    numbers | st.sampled_from(SYMBOLS),
    lambda inner: st.one_of(
        st.builds(
            lambda x, op, y: f"({x}){op}({y})",
            inner,
            st.sampled_from(("+", "-", "*", "/", "**", "%", "//", "^", "@", "<<", " and ", " if 1 else ")),
            inner,
        ),
        st.builds(lambda f, x: f"{f}({x})", st.sampled_from(FUNCTIONS), inner),
        st.builds(lambda f, x, y: f"{f}({x}, {y})", st.sampled_from(FUNCTIONS), inner, inner),
        st.builds(lambda x: f"-({x})", inner),
        st.builds(lambda x: f"{x}.__class__", inner),
    ),
    max_leaves=12,
)


def surface_error_within_a_cpu_second(f: list[Any], constants: Any) -> None:
    start = time.process_time()
    try:
        make_surface("expression", f=f, constants=constants)
    except SurfaceError as error:
        assert "\n" not in str(error)
    spent = time.process_time() - start
    assert spent < CPU_BOUND_S, f"{spent:.2f} s of CPU for f = {f!r}"


@settings(FUZZ, max_examples=120)
@given(
    f=st.lists(expressions, min_size=1, max_size=4),
    constants=st.none()
    | st.dictionaries(
        st.sampled_from(("a", "b", "w1", "pi", "1x", "")),
        st.floats() | st.integers() | st.text(max_size=5),
        max_size=2,
    ),
)
def test_random_expressions_give_only_surface_error_within_a_second(f: list[str], constants: Any) -> None:
    surface_error_within_a_cpu_second(f, constants)


@settings(FUZZ, max_examples=120)
@given(
    f=st.lists(st.text(max_size=60) | st.integers() | st.floats() | st.none(), max_size=4)
    | st.text(max_size=20)
)
def test_random_text_as_an_expression_gives_only_surface_error(f: Any) -> None:
    surface_error_within_a_cpu_second(f, None)


def test_the_issue_s_huge_power_is_refused_within_a_second() -> None:
    for text in ("(9**9)**(9**9)", "9**9**9**9", "exp(exp(exp(exp(99))))", "(w1**999)**999"):
        surface_error_within_a_cpu_second([text, "w2", "w1 + w2"], None)
