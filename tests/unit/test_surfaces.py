"""Every surface's f, Jacobian and second derivatives against central finite differences (tests only),
the expression surface against the built-in torus, and the errors a user sees."""

from __future__ import annotations

import numpy as np
import pytest

from cgvf.surfaces import (
    Cylinder,
    Ellipsoid,
    ExpressionSurface,
    GraphSurface,
    Plane,
    Sphere,
    Surface,
    SurfaceError,
    Torus,
    make_surface,
    surface_from_hook,
)

SURFACES: dict[str, Surface] = {
    "torus": Torus(6.0, 2.0),
    "sphere": Sphere(3.0),
    "ellipsoid": Ellipsoid(3.0, 2.0, 1.5),
    "cylinder": Cylinder(2.5),
    "plane2": Plane([1.0, -2.0], [1.0, 0.5], [0.0, 2.0]),
    "plane5": Plane(np.arange(5.0), [1, 0, 0, 2, 0], [0, 1, 1, 0, -1]),
    "graph": GraphSurface("0.5*sin(x)*cos(y) + x**2/10"),
    "expression4d": ExpressionSurface(
        ["cos(w1)", "sin(w1)", "a*cos(w2)", "a*sin(w2)*exp(-w1**2/4)"], constants={"a": 1.5}
    ),
    "hook": surface_from_hook("cgvf.surfaces:Torus", major_radius=5.0, minor_radius=1.0),
}

OMEGA = np.random.default_rng(7).uniform(-2.5, 2.5, size=(6, 2))
H = 1e-5


def _shift(omega: np.ndarray, axis: int, step: float) -> np.ndarray:
    out = omega.copy()
    out[:, axis] += step
    return out


@pytest.mark.parametrize("name", list(SURFACES))
def test_jacobian_matches_finite_differences(name: str) -> None:
    surface = SURFACES[name]
    point = surface.evaluate(OMEGA)
    assert point.f.shape == point.f1.shape == point.f2.shape == (len(OMEGA), surface.n)
    for axis, exact in ((0, point.f1), (1, point.f2)):
        numeric = (
            surface.evaluate(_shift(OMEGA, axis, H)).f - surface.evaluate(_shift(OMEGA, axis, -H)).f
        ) / (2 * H)
        np.testing.assert_allclose(exact, numeric, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("name", list(SURFACES))
def test_second_derivatives_match_finite_differences(name: str) -> None:
    surface = SURFACES[name]
    curvature = surface.second_derivatives(OMEGA)

    def diff(axis: int, which: int) -> np.ndarray:
        plus = surface.evaluate(_shift(OMEGA, axis, H))[which]
        minus = surface.evaluate(_shift(OMEGA, axis, -H))[which]
        return (plus - minus) / (2 * H)

    np.testing.assert_allclose(curvature.f11, diff(0, 1), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(curvature.f12, diff(1, 1), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(curvature.f12, diff(0, 2), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(curvature.f22, diff(1, 2), rtol=1e-6, atol=1e-7)


def test_expression_surface_equals_builtin_torus() -> None:
    expr = make_surface("expression", f=["(6+2*cos(w1))*cos(w2)", "(6+2*cos(w1))*sin(w2)", "2*sin(w1)"])
    torus = Torus()
    for got, want in zip(
        (*expr.evaluate(OMEGA), *expr.second_derivatives(OMEGA)),
        (*torus.evaluate(OMEGA), *torus.second_derivatives(OMEGA)),
        strict=True,
    ):
        np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-13)


def test_hand_values() -> None:
    # sphere of radius 2 at latitude 0, longitude pi/2: f = (0, 2, 0), F1 = (0, 0, 2), F2 = (-2, 0, 0)
    point = Sphere(2.0).evaluate([0.0, np.pi / 2])
    np.testing.assert_allclose(point.f, [[0, 2, 0]], atol=1e-15)
    np.testing.assert_allclose(point.f1, [[0, 0, 2]], atol=1e-15)
    np.testing.assert_allclose(point.f2, [[-2, 0, 0]], atol=1e-15)
    # cylinder: w1 is the height
    np.testing.assert_allclose(Cylinder(3.0).evaluate([1.5, 0.0]).f, [[3.0, 0.0, 1.5]])
    # graph: (x, y, g) with g = x*y at (2, 3)
    graph = make_surface("graph", g="x*y")
    point = graph.evaluate([2.0, 3.0])
    np.testing.assert_allclose(point.f, [[2, 3, 6]])
    np.testing.assert_allclose(point.f1, [[1, 0, 3]])
    np.testing.assert_allclose(point.f2, [[0, 1, 2]])
    np.testing.assert_allclose(graph.second_derivatives([2.0, 3.0]).f12, [[0, 0, 1]])


def test_constant_components_broadcast_over_robots() -> None:
    surface = ExpressionSurface(["w1", "w2", "3"])
    point = surface.evaluate(OMEGA)
    np.testing.assert_allclose(point.f[:, 2], 3.0)
    np.testing.assert_allclose(point.f1, np.tile([1.0, 0.0, 0.0], (len(OMEGA), 1)))


@pytest.mark.parametrize(
    ("f", "needle"),
    [
        (["w1", "w3"], "surface.f[1]: unknown symbol 'w3'"),
        (
            ["w1", "__import__('os').system('true')"],
            "surface.f[1]: function '__import__('os').system' is not allowed",
        ),
        (["w1", "w1.real"], "surface.f[1]:"),
        (["w1", "w2^2"], "surface.f[1]: '^' is not a power"),
        (["w1", "sin(w2"], "surface.f[1]: syntax error"),
        (["sin()", "w2"], "surface.f[0]: wrong number of arguments to 'sin'"),
        (["w1", "1/0"], "surface.f[1]:"),
        (["w1", ""], "surface.f[1]: must be a non-empty expression string"),
        (["w1"], "surface.f: needs n >= 2"),
        ("w1", "surface.f: must be a list"),
    ],
)
def test_bad_expression_names_field_and_component(f: object, needle: str) -> None:
    with pytest.raises(SurfaceError) as info:
        make_surface("expression", f=f)
    assert needle in str(info.value)


@pytest.mark.parametrize(
    ("kind", "params", "needle"),
    [
        ("cone", {}, "surface.kind: unknown kind 'cone'"),
        ("sphere", {"raduis": 1.0}, "surface.raduis: unknown parameter for kind 'sphere'"),
        ("sphere", {"radius": -1.0}, "surface.radius: must be a finite number > 0"),
        ("torus", {"minor_radius": "two"}, "surface.minor_radius"),
        ("ellipsoid", {"a": 1.0, "b": float("nan")}, "surface.b"),
        (
            "plane",
            {"span1": [1, 0, 0], "span2": [2, 0, 0]},
            "surface.span2: span1 and span2 must be linearly",
        ),
        ("plane", {"origin": [0, 0, 0], "span1": [1, 0]}, "surface.span1"),
        ("graph", {"g": "z*x"}, "surface.g: unknown symbol 'z'"),
        ("graph", {}, "surface.g: required"),
        ("torus", {"n": 4}, "surface.n"),
        ("hook", {}, "surface.hook: required"),
        ("hook", {"hook": "no_such_module_xyz:make"}, "surface.hook: cannot import"),
        ("hook", {"hook": "cgvf.surfaces:nothing"}, "surface.hook: 'cgvf.surfaces' has no callable"),
        ("hook", {"hook": "builtins:dict"}, "surface.hook: 'builtins' is a standard-library module"),
        ("hook", {"hook": "os:system"}, "surface.hook: 'os' is a standard-library module"),
        ("hook", {"hook": "subprocess:getoutput"}, "surface.hook: 'subprocess' is a standard-library"),
        ("hook", {"hook": "json:_private"}, "surface.hook: must look like"),
        ("hook", {"hook": "cgvf.surfaces:Sphere", "radius": 0}, "surface.radius"),
        ("expression", {"f": ["w1", "w2"], "constants": {"w1": 1.0}}, "shadows a variable"),
    ],
)
def test_make_surface_errors_name_the_field(kind: str, params: dict[str, object], needle: str) -> None:
    with pytest.raises(SurfaceError) as info:
        make_surface(kind, **params)
    assert needle in str(info.value)


def test_make_surface_builds_every_kind() -> None:
    built = {
        "torus": make_surface("torus", major_radius=6.0, minor_radius=2.0),
        "sphere": make_surface("sphere", radius=2.0),
        "ellipsoid": make_surface("ellipsoid", a=1.0, b=2.0, c=3.0),
        "cylinder": make_surface("cylinder", radius=1.0, n=3),
        "plane": make_surface("plane", origin=[0, 0, 0, 0], span1=[1, 0, 0, 0], span2=[0, 0, 1, 0]),
        "graph": make_surface("graph", g="sin(x)+c*y", constants={"c": 2.0}),
        "expression": make_surface("expression", f=["w1", "w2", "w1*w2"]),
        "hook": make_surface("hook", hook="cgvf.surfaces:Ellipsoid", a=1.0, b=1.0, c=2.0),
    }
    assert built["plane"].n == 4
    assert all(isinstance(s, Surface) for s in built.values())
    np.testing.assert_allclose(built["graph"].evaluate([0.0, 1.0]).f, [[0.0, 1.0, 2.0]])


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("(9**9)**(9**9)", "exponent 387420489"),
        ("w1**(10**3)", "exponent 1000"),
        ("(10**60)**6", "too large a number"),
        (" * ".join(["2**64"] * 16), "too large a number"),
        ("+".join(["w1"] * 600), "too large"),
        ("w1" + "+w2" * 2100, "too long"),
        ("(" * 400 + "w1" + ")" * 400, "syntax error"),
    ],
)
def test_expressions_are_bounded_in_size_and_magnitude(text: str, needle: str) -> None:
    """A scenario cannot make the loader compute a huge number or a huge expression."""
    with pytest.raises(SurfaceError) as info:
        make_surface("expression", f=[text, "w2", "0"])
    assert "surface.f[0]" in str(info.value) and needle in str(info.value)
