"""The compiled float path of ``advance_one`` (``cgvf/_core.c``) against the Python one it mirrors.

Every agent runs the compiled path where the package was built with a C compiler; the Python
path is the reference and what runs where it was not. The C code is the Python loop statement for
statement, in the same order of operations and without fused multiply-adds, so over random
states -- neighbours inside the barrier floor, stale and fresh messages, clock errors, several
sub-steps, both vehicle modes, the built-in surfaces and an expression surface through the
callback -- the two agree to 1e-12 (as ``test_networked_scalar`` holds the float path to the
arrays), and almost always to the last bit (only ``hypot`` is the C library's, not Python's).
"""

from __future__ import annotations

import os
import shutil
import sysconfig
from typing import Any

import numpy as np
import pytest

import cgvf.networked as networked
from cgvf.networked import SafetyConfig, StepFloats, advance_one, advance_one_floats
from cgvf.surfaces import Cylinder, Ellipsoid, ExpressionSurface, Plane, Sphere, Surface, Torus
from tests.unit.test_networked_scalar import PARAMS, _assert_close, _random_case

COMPILED = networked._CORE
needs_core = pytest.mark.skipif(COMPILED is None, reason="cgvf._core is not built here")
SURFACES = [
    Torus(), Ellipsoid(1.5, 2.0, 0.7), Sphere(2.0), Cylinder(1.3), Plane(),
    ExpressionSurface(["cos(w1) * w2", "w1 + sin(w2)", "w1 * w2"]),
]  # fmt: skip


def test_the_compiled_core_is_built_where_a_compiler_is() -> None:
    # A silent fallback would leave every agent on the slow path and these tests on one path:
    # wherever the install had a C compiler (CI, make venv), the core must have been built.
    compiler = (sysconfig.get_config_var("CC") or "cc").split()[0]
    if shutil.which(compiler) is None:
        pytest.skip(f"no C compiler ({compiler}) here: the Python path runs")
    if os.environ.get("CGVF_CORE") == "python":
        assert networked.core_name() == "python"
        return
    assert networked.core_name() == "c", "cgvf._core did not build: run `make venv` and read pip's output"


def _rows(view: Any) -> list[tuple[float, ...]]:
    return list(
        zip(
            view.omega_sent[:, 0].tolist(), view.omega_sent[:, 1].tolist(), view.t_sent.tolist(),
            view.speed_bound.tolist(), view.speed_bound_before.tolist(), view.clock_error_s.tolist(),
            strict=True,
        )
    )  # fmt: skip


def _both(
    monkeypatch: pytest.MonkeyPatch, args: tuple[Any, ...], kwargs: dict[str, Any], final_law: bool
) -> tuple[StepFloats, StepFloats]:
    t0, t1, x, omega, hat, hat_rate, view, surface, params, safety = args
    cap = float(min(kwargs["speed_cap"][0], safety.max_relative_speed))
    velocity = kwargs.get("x_velocity")
    call = (
        t0, t1, tuple(x[0].tolist()), tuple(omega[0].tolist()), tuple(hat[0].tolist()), tuple(hat_rate[0].tolist()),
        _rows(view), surface, params, safety, None if velocity is None else tuple(velocity[0].tolist()), cap,
    )  # fmt: skip
    monkeypatch.setattr(networked, "_CORE", COMPILED)
    compiled = advance_one_floats(*call, final_law=final_law)
    monkeypatch.setattr(networked, "_CORE", None)
    python = advance_one_floats(*call, final_law=final_law)
    return compiled, python


def _fields(step: StepFloats) -> list[tuple[str, Any]]:
    law = step.law
    f, f1, f2 = law.point
    return [
        ("x", step.x), ("omega", step.omega), ("min_distance_bound", step.min_distance_bound),
        ("u", law.u), ("omega_rate", law.omega_rate), ("phi", law.phi), ("eta", law.eta),
        ("coordination", law.coordination), ("f", f), ("f1", f1), ("f2", f2),
    ]  # fmt: skip


@needs_core
@pytest.mark.parametrize("surface", SURFACES, ids=lambda s: type(s).__name__)
def test_the_compiled_path_is_the_python_path_over_random_states(
    surface: Surface, monkeypatch: pytest.MonkeyPatch
) -> None:
    rng = np.random.default_rng(41)
    exact = compared = limited = 0
    for _ in range(300):
        args, kwargs = _random_case(rng, surface)
        # with and without the law at the end of the tick (agents skip it between diagnostics)
        compiled, python = _both(monkeypatch, args, kwargs, final_law=bool(rng.random() < 0.5))
        assert compiled.substeps == python.substeps and compiled.limited == python.limited
        limited += python.limited
        for (name, got), (_, want) in zip(_fields(compiled), _fields(python), strict=True):
            assert all(type(v) is float for v in np.ravel(got).tolist()), name
            _assert_close(np.array(got), np.array(want), name)
            compared += 1
            exact += got == want
    assert limited > 20  # the safety rule acted in enough of the cases to be compared
    # the same arithmetic: almost every field to the last bit (hypot is the one C library call
    # whose last bit may differ from Python's)
    assert exact >= 0.99 * compared, f"{exact} of {compared} fields bit for bit"


def test_the_array_form_is_the_float_form() -> None:
    # advance_one (arrays in and out, what the tests and lab.netsim call) is advance_one_floats
    # on the same rows, every field to the last bit
    rng = np.random.default_rng(5)
    for _ in range(50):
        args, kwargs = _random_case(rng, Torus())
        t0, t1, x, omega, hat, hat_rate, view, surface, params, safety = args
        cap = float(min(kwargs["speed_cap"][0], safety.max_relative_speed))
        velocity = kwargs.get("x_velocity")
        arrays = advance_one(t0, t1, x, omega, hat, hat_rate, _rows(view), surface, params, safety, velocity, cap)
        floats = advance_one_floats(
            t0, t1, tuple(x[0].tolist()), tuple(omega[0].tolist()), tuple(hat[0].tolist()),
            tuple(hat_rate[0].tolist()), _rows(view), surface, params, safety,
            None if velocity is None else tuple(velocity[0].tolist()), cap,
        )  # fmt: skip
        law = arrays.law
        assert arrays.x[0].tolist() == list(floats.x) and arrays.omega[0].tolist() == list(floats.omega)
        assert arrays.min_distance_bound.tolist() == [floats.min_distance_bound]
        assert arrays.substeps == floats.substeps and arrays.limited.tolist() == [floats.limited]
        for name in ("u", "omega_rate", "phi", "eta", "coordination"):
            assert getattr(law, name)[0].tolist() == list(getattr(floats.law, name)), name
        for got, want in zip(law.point, floats.law.point, strict=True):
            assert got[0].tolist() == list(want)
        with pytest.raises(ValueError, match="read-only"):
            arrays.omega[0, 0] = 1.0  # one array under every field: a write would change others


@needs_core
def test_the_compiled_path_passes_on_the_surfaces_errors(monkeypatch: pytest.MonkeyPatch) -> None:
    # an exception in the surface's evaluation reaches the caller (it is not swallowed), and a
    # point of the wrong size is refused with the size named
    class Broken(Torus):
        def evaluate_one(self, w1: float, w2: float) -> Any:
            raise FloatingPointError("the surface failed")

    class Short(Torus):
        def evaluate_one(self, w1: float, w2: float) -> Any:
            f, f1, f2 = super().evaluate_one(w1, w2)
            return f[:2], f1, f2

    monkeypatch.setattr(networked, "_CORE", COMPILED)
    call = (0.0, 0.02, np.zeros((1, 3)), np.zeros((1, 2)), np.zeros((1, 2)), np.zeros((1, 2)), [])
    with pytest.raises(FloatingPointError, match="the surface failed"):
        advance_one(*call, Broken(), PARAMS, SafetyConfig(), None, 1.0)
    with pytest.raises(ValueError, match="f: 2 values where the surface has n = 3"):
        advance_one(*call, Short(), PARAMS, SafetyConfig(), None, 1.0)
    with pytest.raises(ValueError, match="a neighbour"):
        advance_one(*call[:6], [(0.5, 0.5, 0.0)], Torus(), PARAMS, SafetyConfig(), None, 1.0)


def test_an_unknown_core_is_refused_with_the_variable_named(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CGVF_CORE", "fortran")
    with pytest.raises(ValueError, match="CGVF_CORE='fortran': expected auto, c or python"):
        networked._load_core()
    monkeypatch.setenv("CGVF_CORE", "python")
    assert networked._load_core() is None


@needs_core
def test_the_compiled_relevance_filter_keeps_what_the_python_one_keeps() -> None:
    # the same edge cases as the Python filter's test: within 0.05 rad of the bound, both sides
    from cgvf.networked import _relevant_one
    from tests.unit.test_networked_scalar import relevance_cases

    assert COMPILED is not None
    kept_some = dropped_some = 0
    for _, rows, omega, t0, t1, drift, cap, safety in relevance_cases(np.random.default_rng(31), 400):
        wx, wy, dx, dy = float(omega[0, 0]), float(omega[0, 1]), float(drift[0]), float(drift[1])
        R, r = PARAMS.sensing_radius, PARAMS.safe_radius
        python = _relevant_one(rows, wx, wy, t0, t1, dx, dy, cap, safety, R, r)
        compiled = COMPILED.relevant(
            rows, wx, wy, t0, t1, dx, dy, cap, safety.promise_window_s, safety.max_relative_speed,
            safety.gap_rate, R, r,
        )  # fmt: skip
        assert compiled == [rows.index(item) for item in python]
        kept_some += bool(compiled)
        dropped_some += len(compiled) < len(rows)
    assert kept_some > 100 and dropped_some > 100
