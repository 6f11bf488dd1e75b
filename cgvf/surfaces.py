"""Parametrized surfaces f: R^2 -> R^n, the paper's S^phy (Definition 1).

Every surface evaluates, vectorized over robots, f(Omega), the Jacobian columns
F1 = df/dw1 and F2 = df/dw2 (eq. gradient_f_omega12) and the second derivatives
(needed by Assumption 4 and by the diagnostics). Shapes: ``omega`` is (N, 2);
values are (N, n).

Built in: the paper's ``Torus``, ``Sphere``, ``Ellipsoid``, ``Cylinder``, ``Plane`` (any n >= 2),
``GraphSurface`` (z = g(x, y)) and ``ExpressionSurface`` (sympy strings, exact derivatives);
``surface_from_hook`` for anything else; ``make_surface`` is the scenario loader's factory.

``evaluate_point`` is the one-point form an agent calls for its own robot hundreds of times a
second: plain floats, through a surface's ``evaluate_one`` where it has one (the built-in closed
forms), else through ``evaluate`` on a (1, 2) array. ``curvature_point`` is the same for the
second derivatives (``second_derivatives_one``), which a MAVLink agent's command needs every tick.
"""

from __future__ import annotations

import ast
import importlib
import math
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple, Protocol, runtime_checkable

from .lazy import numpy_on_first_use
from .types import FloatArray

if TYPE_CHECKING:
    import numpy as np
else:
    np = numpy_on_first_use(globals())


class SurfacePoint(NamedTuple):
    """f and its first derivatives at N parameter points, each (N, n)."""

    f: FloatArray
    f1: FloatArray
    f2: FloatArray


class SurfaceCurvature(NamedTuple):
    """Second derivatives d2f/dw1dw1, d2f/dw1dw2, d2f/dw2dw2, each (N, n)."""

    f11: FloatArray
    f12: FloatArray
    f22: FloatArray


@runtime_checkable
class Surface(Protocol):
    """A C^2 parametrization of a 2-D surface in R^n."""

    @property
    def n(self) -> int:
        """Dimension of the ambient Euclidean space."""
        ...

    def evaluate(self, omega: FloatArray) -> SurfacePoint:
        """f(omega), df/dw1, df/dw2 for omega of shape (N, 2)."""
        ...

    def second_derivatives(self, omega: FloatArray) -> SurfaceCurvature:
        """Second derivatives of f for omega of shape (N, 2)."""
        ...


PointFloats = tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]
"""f, df/dw1, df/dw2 at one point, each a tuple of n floats."""

CurvatureFloats = tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]
"""d2f/dw1dw1, d2f/dw1dw2, d2f/dw2dw2 at one point, each a tuple of n floats."""


def evaluate_point(surface: Surface, w1: float, w2: float) -> PointFloats:
    """f, F1, F2 at the one point (w1, w2) [rad], as float tuples (``Surface.evaluate`` of one row).

    A surface with an ``evaluate_one(w1, w2)`` method (the built-in closed forms) is evaluated
    in floats: for one point numpy's per-call overhead costs more than the trigonometry.
    """
    one = getattr(surface, "evaluate_one", None)
    if one is not None:
        result: PointFloats = one(w1, w2)
        return result
    point = surface.evaluate(np.array([[w1, w2]]))
    return tuple(point.f[0].tolist()), tuple(point.f1[0].tolist()), tuple(point.f2[0].tolist())


def curvature_point(surface: Surface, w1: float, w2: float) -> CurvatureFloats:
    """f11, f12, f22 at the one point (w1, w2) [rad], as float tuples (``second_derivatives`` of
    one row): through ``second_derivatives_one`` where the surface has one, as ``evaluate_point``."""
    one = getattr(surface, "second_derivatives_one", None)
    if one is not None:
        result: CurvatureFloats = one(w1, w2)
        return result
    bend = surface.second_derivatives(np.array([[w1, w2]]))
    return tuple(bend.f11[0].tolist()), tuple(bend.f12[0].tolist()), tuple(bend.f22[0].tolist())


def as_omega(omega: FloatArray) -> FloatArray:
    """Return omega as a float (N, 2) array, accepting a single (2,) point."""
    arr = np.asarray(omega, dtype=float)
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"omega must have shape (N, 2), got {arr.shape}")
    return arr


@dataclass(frozen=True)
class Torus:
    """The paper's torus, eq. in Section IV:
    f = ((a + b cos w1) cos w2, (a + b cos w1) sin w2, b sin w1), a = 6, b = 2.
    """

    major_radius: float = 6.0
    minor_radius: float = 2.0

    @property
    def n(self) -> int:
        return 3

    def evaluate(self, omega: FloatArray) -> SurfacePoint:
        w = as_omega(omega)
        a, b = self.major_radius, self.minor_radius
        trig = np.empty((4, len(w)))
        np.cos(w.T, out=trig[:2])
        np.sin(w.T, out=trig[2:])
        c1, c2, s1, s2 = trig
        rho = a + b * c1
        # one (3, 3, N) block transposed into f, f1, f2: a few numpy calls instead of a dozen,
        # which is what an agent evaluating one robot hundreds of times a second pays for
        out = np.empty((3, 3, len(w)))
        out[0, 0], out[0, 1], out[0, 2] = rho * c2, rho * s2, b * s1
        out[1, 0], out[1, 1], out[1, 2] = -b * s1 * c2, -b * s1 * s2, b * c1
        out[2, 0], out[2, 1], out[2, 2] = -rho * s2, rho * c2, 0.0
        f, f1, f2 = out.transpose(0, 2, 1)
        return SurfacePoint(f, f1, f2)

    def evaluate_one(self, w1: float, w2: float) -> PointFloats:
        """``evaluate`` at one point, in floats (``evaluate_point``)."""
        a, b = self.major_radius, self.minor_radius
        c1, c2, s1, s2 = math.cos(w1), math.cos(w2), math.sin(w1), math.sin(w2)
        rho = a + b * c1
        return (rho * c2, rho * s2, b * s1), (-b * s1 * c2, -b * s1 * s2, b * c1), (-rho * s2, rho * c2, 0.0)

    def second_derivatives(self, omega: FloatArray) -> SurfaceCurvature:
        w = as_omega(omega)
        a, b = self.major_radius, self.minor_radius
        c1, s1 = np.cos(w[:, 0]), np.sin(w[:, 0])
        c2, s2 = np.cos(w[:, 1]), np.sin(w[:, 1])
        rho = a + b * c1
        zero = np.zeros_like(c1)
        f11 = np.stack([-b * c1 * c2, -b * c1 * s2, -b * s1], axis=1)
        f12 = np.stack([b * s1 * s2, -b * s1 * c2, zero], axis=1)
        f22 = np.stack([-rho * c2, -rho * s2, zero], axis=1)
        return SurfaceCurvature(f11, f12, f22)

    def second_derivatives_one(self, w1: float, w2: float) -> CurvatureFloats:
        """``second_derivatives`` at one point, in floats (``curvature_point``)."""
        a, b = self.major_radius, self.minor_radius
        c1, c2, s1, s2 = math.cos(w1), math.cos(w2), math.sin(w1), math.sin(w2)
        rho = a + b * c1
        return (
            (-b * c1 * c2, -b * c1 * s2, -b * s1),
            (b * s1 * s2, -b * s1 * c2, 0.0),
            (-rho * c2, -rho * s2, 0.0),
        )


class SurfaceError(ValueError):
    """A surface could not be built; the message names the offending field (``surface.f[1]: ...``)."""


def _positive(value: object, field: str) -> float:
    try:
        number = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise SurfaceError(f"{field}: must be a finite number > 0, got {value!r}") from None
    if not (math.isfinite(number) and number > 0):
        raise SurfaceError(f"{field}: must be a finite number > 0, got {value!r}")
    return number


def _stack_columns(columns: list[FloatArray], count: int) -> FloatArray:
    """Stack per-coordinate columns (each scalar or (N,)) into (N, n); constants broadcast."""
    return np.stack([np.broadcast_to(np.asarray(col, dtype=float), (count,)) for col in columns], axis=1)


@dataclass(frozen=True)
class Ellipsoid:
    """Ellipsoid with semi-axes (a, b, c), latitude w1 and longitude w2 [rad]:
    f = (a cos w1 cos w2, b cos w1 sin w2, c sin w1).

    The parametrization is degenerate at the poles w1 = +-pi/2 (F2 = 0), see
    ``cgvf.diagnostics.degeneracy``.
    """

    a: float = 1.0
    b: float = 1.0
    c: float = 1.0

    def __post_init__(self) -> None:
        for name in ("a", "b", "c"):
            object.__setattr__(self, name, _positive(getattr(self, name), f"surface.{name}"))

    @property
    def n(self) -> int:
        return 3

    @property
    def _scale(self) -> FloatArray:
        return np.array([self.a, self.b, self.c])

    def evaluate(self, omega: FloatArray) -> SurfacePoint:
        w = as_omega(omega)
        c1, s1 = np.cos(w[:, 0]), np.sin(w[:, 0])
        c2, s2 = np.cos(w[:, 1]), np.sin(w[:, 1])
        zero = np.zeros_like(c1)
        f = np.stack([c1 * c2, c1 * s2, s1], axis=1)
        f1 = np.stack([-s1 * c2, -s1 * s2, c1], axis=1)
        f2 = np.stack([-c1 * s2, c1 * c2, zero], axis=1)
        scale = self._scale
        return SurfacePoint(f * scale, f1 * scale, f2 * scale)

    def evaluate_one(self, w1: float, w2: float) -> PointFloats:
        """``evaluate`` at one point, in floats (``evaluate_point``)."""
        a, b, c = self.a, self.b, self.c
        c1, c2, s1, s2 = math.cos(w1), math.cos(w2), math.sin(w1), math.sin(w2)
        return (
            (c1 * c2 * a, c1 * s2 * b, s1 * c),
            (-s1 * c2 * a, -s1 * s2 * b, c1 * c),
            (-c1 * s2 * a, c1 * c2 * b, 0.0 * c),
        )

    def second_derivatives(self, omega: FloatArray) -> SurfaceCurvature:
        w = as_omega(omega)
        c1, s1 = np.cos(w[:, 0]), np.sin(w[:, 0])
        c2, s2 = np.cos(w[:, 1]), np.sin(w[:, 1])
        zero = np.zeros_like(c1)
        f11 = np.stack([-c1 * c2, -c1 * s2, -s1], axis=1)
        f12 = np.stack([s1 * s2, -s1 * c2, zero], axis=1)
        f22 = np.stack([-c1 * c2, -c1 * s2, zero], axis=1)
        scale = self._scale
        return SurfaceCurvature(f11 * scale, f12 * scale, f22 * scale)

    def second_derivatives_one(self, w1: float, w2: float) -> CurvatureFloats:
        """``second_derivatives`` at one point, in floats (``curvature_point``)."""
        a, b, c = self.a, self.b, self.c
        c1, c2, s1, s2 = math.cos(w1), math.cos(w2), math.sin(w1), math.sin(w2)
        return (
            (-c1 * c2 * a, -c1 * s2 * b, -s1 * c),
            (s1 * s2 * a, -s1 * c2 * b, 0.0 * c),
            (-c1 * c2 * a, -c1 * s2 * b, 0.0 * c),
        )


class Sphere(Ellipsoid):
    """Sphere of the given radius [m], latitude w1 and longitude w2 [rad] (poles degenerate)."""

    def __init__(self, radius: float = 1.0) -> None:
        radius = _positive(radius, "surface.radius")
        super().__init__(radius, radius, radius)

    @property
    def radius(self) -> float:
        return self.a

    def __repr__(self) -> str:
        return f"Sphere(radius={self.a!r})"


@dataclass(frozen=True)
class Cylinder:
    """Circular cylinder about the z axis: f = (R cos w2, R sin w2, w1); w1 is height [m],
    w2 the azimuth [rad]. Flat in w1, so Omega gaps along the axis are metres.
    """

    radius: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "radius", _positive(self.radius, "surface.radius"))

    @property
    def n(self) -> int:
        return 3

    def evaluate(self, omega: FloatArray) -> SurfacePoint:
        w = as_omega(omega)
        c2, s2 = np.cos(w[:, 1]), np.sin(w[:, 1])
        zero, one = np.zeros_like(c2), np.ones_like(c2)
        rad = self.radius
        f = np.stack([rad * c2, rad * s2, w[:, 0]], axis=1)
        f1 = np.stack([zero, zero, one], axis=1)
        f2 = np.stack([-rad * s2, rad * c2, zero], axis=1)
        return SurfacePoint(f, f1, f2)

    def evaluate_one(self, w1: float, w2: float) -> PointFloats:
        """``evaluate`` at one point, in floats (``evaluate_point``)."""
        rad, c2, s2 = self.radius, math.cos(w2), math.sin(w2)
        return (rad * c2, rad * s2, float(w1)), (0.0, 0.0, 1.0), (-rad * s2, rad * c2, 0.0)

    def second_derivatives(self, omega: FloatArray) -> SurfaceCurvature:
        w = as_omega(omega)
        c2, s2 = np.cos(w[:, 1]), np.sin(w[:, 1])
        zero = np.zeros((len(w), 3))
        f22 = np.stack([-self.radius * c2, -self.radius * s2, np.zeros_like(c2)], axis=1)
        return SurfaceCurvature(zero, zero.copy(), f22)

    def second_derivatives_one(self, w1: float, w2: float) -> CurvatureFloats:
        """``second_derivatives`` at one point, in floats (``curvature_point``)."""
        rad, c2, s2 = self.radius, math.cos(w2), math.sin(w2)
        return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (-rad * c2, -rad * s2, 0.0)


class Plane:
    """Affine plane in R^n, n >= 2: f = origin + w1 span1 + w2 span2 (spans linearly independent).

    With origin 0 and the first two unit vectors this is the paper's remark example
    phi_i1 = sigma_i1 - w_i1, phi_i2 = sigma_i2 - w_i2.
    """

    def __init__(
        self,
        origin: FloatArray | None = None,
        span1: FloatArray | None = None,
        span2: FloatArray | None = None,
    ) -> None:
        given = next((v for v in (origin, span1, span2) if v is not None), None)
        n = 3 if given is None else int(np.size(given))
        if n < 2:
            raise SurfaceError(f"surface: a plane needs n >= 2 coordinates, got {n}")
        eye = np.eye(n)
        vectors = {}
        for name, value, default in (
            ("origin", origin, np.zeros(n)),
            ("span1", span1, eye[0]),
            ("span2", span2, eye[1]),
        ):
            try:
                arr = np.asarray(default if value is None else value, dtype=float)
            except (TypeError, ValueError):
                raise SurfaceError(f"surface.{name}: must be a list of {n} numbers, got {value!r}") from None
            if arr.shape != (n,) or not np.all(np.isfinite(arr)):
                raise SurfaceError(f"surface.{name}: must be {n} finite numbers, got {value!r}")
            vectors[name] = arr
        spans = np.stack([vectors["span1"], vectors["span2"]], axis=1)
        singular = np.linalg.svd(spans, compute_uv=False)
        if singular[-1] <= 1e-12 * max(singular[0], 1.0):
            raise SurfaceError("surface.span2: span1 and span2 must be linearly independent")
        self.origin: FloatArray = vectors["origin"]
        self.span1: FloatArray = vectors["span1"]
        self.span2: FloatArray = vectors["span2"]

    @property
    def n(self) -> int:
        return len(self.origin)

    def evaluate(self, omega: FloatArray) -> SurfacePoint:
        w = as_omega(omega)
        f = self.origin + w[:, :1] * self.span1 + w[:, 1:] * self.span2
        count = len(w)
        return SurfacePoint(f, np.tile(self.span1, (count, 1)), np.tile(self.span2, (count, 1)))

    def second_derivatives(self, omega: FloatArray) -> SurfaceCurvature:
        zero = np.zeros((len(as_omega(omega)), self.n))
        return SurfaceCurvature(zero, zero.copy(), zero.copy())

    def second_derivatives_one(self, w1: float, w2: float) -> CurvatureFloats:
        """``second_derivatives`` at one point, in floats (``curvature_point``): a plane is flat."""
        zero = (0.0,) * self.n
        return zero, zero, zero

    def __repr__(self) -> str:
        return (
            f"Plane(origin={self.origin.tolist()}, span1={self.span1.tolist()}, span2={self.span2.tolist()})"
        )


# --- user-defined surfaces -------------------------------------------------------------------------
#
# Expressions are parsed with Python's ``ast`` and translated node by node into sympy, so nothing in
# a scenario file is ever evaluated as Python (sympy's own parse_expr calls eval). Only arithmetic,
# numbers, the variables, named constants and the whitelisted smooth functions below are accepted.

_FUNCTION_NAMES = (
    "sin", "cos", "tan", "asin", "acos", "atan", "atan2", "sinh", "cosh", "tanh",
    "asinh", "acosh", "atanh", "exp", "log", "sqrt",
)  # fmt: skip
_CONSTANT_NAMES = ("pi", "E")


class _LazySympy:
    """sympy, imported on first use: it takes about a second to import (20 s on a loaded 2-core
    machine starting 22 agents), and only user-defined surfaces need it."""

    def __getattr__(self, name: str) -> Any:
        import sympy

        return getattr(sympy, name)


sp: Any = _LazySympy()


class _Table(Mapping[str, Any]):
    """A read-only name -> sympy object table that resolves through the lazy import."""

    def __init__(self, names: Sequence[str]) -> None:
        self._names = tuple(names)

    def __getitem__(self, name: str) -> Any:
        if name not in self._names:
            raise KeyError(name)
        return getattr(sp, name)

    def __iter__(self):  # type: ignore[no-untyped-def]
        return iter(self._names)

    def __len__(self) -> int:
        return len(self._names)


_FUNCTIONS: Mapping[str, Any] = _Table(_FUNCTION_NAMES)
_NAMED_CONSTANTS: Mapping[str, Any] = _Table(_CONSTANT_NAMES)
MAX_EXPRESSION_CHARS = 4096
MAX_EXPRESSION_NODES = 1000
MAX_EXPONENT = 64
MAX_CONSTANT = 1e300
"""An expression is bounded in size (characters, syntax nodes), in the exponent a number may be
raised to, and in the magnitude of any number it computes on the way, so that no scenario can
make the loader compute a huge exact integer such as (9**9)**(9**9), or differentiate an
expression too large to finish."""

_BINARY: dict[type, Any] = {
    ast.Add: lambda a, b: a + b,
    ast.Sub: lambda a, b: a - b,
    ast.Mult: lambda a, b: a * b,
    ast.Div: lambda a, b: a / b,
    ast.Pow: lambda a, b: a**b,
}


def _to_sympy(node: ast.AST, symbols: dict[str, Any], field: str) -> Any:
    if isinstance(node, ast.Expression):
        return _to_sympy(node.body, symbols, field)
    if (
        isinstance(node, ast.Constant)
        and isinstance(node.value, int | float)
        and not isinstance(node.value, bool)
    ):
        return sp.Integer(node.value) if isinstance(node.value, int) else sp.Float(node.value)
    if isinstance(node, ast.Name):
        if node.id in symbols:
            return symbols[node.id]
        if node.id in _NAMED_CONSTANTS:
            return _NAMED_CONSTANTS[node.id]
        if node.id in _FUNCTIONS:
            raise SurfaceError(f"{field}: function '{node.id}' used without arguments")
        raise SurfaceError(
            f"{field}: unknown symbol '{node.id}' (variables: {', '.join(sorted(symbols))}; constants: pi, E)"
        )
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub | ast.UAdd):
        operand = _to_sympy(node.operand, symbols, field)
        return -operand if isinstance(node.op, ast.USub) else operand
    if isinstance(node, ast.BinOp):
        if isinstance(node.op, ast.BitXor):
            raise SurfaceError(f"{field}: '^' is not a power here, write '**'")
        if type(node.op) not in _BINARY:
            raise SurfaceError(f"{field}: operator {type(node.op).__name__} is not allowed")
        left = _to_sympy(node.left, symbols, field)
        right = _to_sympy(node.right, symbols, field)
        if isinstance(node.op, ast.Pow) and right.is_Number and abs(float(right)) > MAX_EXPONENT:
            raise SurfaceError(
                f"{field}: exponent {right} in '{ast.unparse(node)}' is too large (at most {MAX_EXPONENT})"
            )
        if isinstance(node.op, ast.Pow) and left.is_Number and right.is_Number and left != 0:
            # the magnitude before sympy computes it exactly: |a|**b = 10**(b log10 |a|)
            if float(right) * math.log10(abs(float(left))) > math.log10(MAX_CONSTANT):
                raise SurfaceError(f"{field}: '{ast.unparse(node)}' is too large a number")
        result = _BINARY[type(node.op)](left, right)
        if result.is_Number and result.is_finite and abs(float(result)) > MAX_CONSTANT:
            raise SurfaceError(f"{field}: '{ast.unparse(node)}' is too large a number")
        return result
    if isinstance(node, ast.Call):
        name = node.func.id if isinstance(node.func, ast.Name) else None
        if name not in _FUNCTIONS:
            shown = name if name is not None else ast.unparse(node.func)
            raise SurfaceError(
                f"{field}: function '{shown}' is not allowed (allowed: {', '.join(sorted(_FUNCTIONS))})"
            )
        if node.keywords:
            raise SurfaceError(f"{field}: function '{name}' takes no keyword arguments")
        args = [_to_sympy(arg, symbols, field) for arg in node.args]
        try:
            return _FUNCTIONS[name](*args)
        except TypeError:
            raise SurfaceError(f"{field}: wrong number of arguments to '{name}'") from None
    raise SurfaceError(f"{field}: '{ast.unparse(node)}' is not an arithmetic expression")


def parse_expression(text: object, symbols: dict[str, Any], field: str) -> Any:
    """Parse one expression string into sympy, safely (no eval); errors name ``field``."""
    if not isinstance(text, str) or not text.strip():
        raise SurfaceError(f"{field}: must be a non-empty expression string, got {text!r}")
    if len(text) > MAX_EXPRESSION_CHARS:
        raise SurfaceError(
            f"{field}: expression too long ({len(text)} characters, at most {MAX_EXPRESSION_CHARS})"
        )
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except (SyntaxError, RecursionError, MemoryError) as exc:
        reason = exc.msg if isinstance(exc, SyntaxError) else "nested too deeply"
        raise SurfaceError(f"{field}: syntax error in {text!r}: {reason}") from None
    nodes = sum(1 for _ in ast.walk(tree))
    if nodes > MAX_EXPRESSION_NODES:
        raise SurfaceError(
            f"{field}: expression too large ({nodes} syntax nodes, at most {MAX_EXPRESSION_NODES})"
        )
    expr = _to_sympy(tree, symbols, field)
    if expr.has(sp.zoo, sp.nan, sp.oo, -sp.oo):
        raise SurfaceError(f"{field}: {text!r} is not finite (it simplifies to {expr})")
    return expr


def _constant_symbols(constants: Mapping[str, object] | None, field: str) -> dict[str, Any]:
    values: dict[str, Any] = {}
    for name, value in (constants or {}).items():
        if not isinstance(name, str) or not name.isidentifier():
            raise SurfaceError(f"{field}: constant name {name!r} is not an identifier")
        if name in _FUNCTIONS or name in _NAMED_CONSTANTS:
            raise SurfaceError(f"{field}.{name}: shadows a built-in name")
        try:
            number = float(value)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            raise SurfaceError(f"{field}.{name}: must be a finite number, got {value!r}") from None
        if not np.isfinite(number):
            raise SurfaceError(f"{field}.{name}: must be a finite number, got {value!r}")
        values[name] = sp.Float(number)
    return values


class ExpressionSurface:
    """A surface given by n >= 2 expression strings in the variables w1, w2, with exact derivatives.

    sympy differentiates each component once and twice; the results are compiled with
    ``sympy.lambdify`` to numpy, so the law never uses finite differences.

    Parameters
    ----------
    f : list of n str
        Components f_1..f_n, e.g. ``["(6+2*cos(w1))*cos(w2)", "(6+2*cos(w1))*sin(w2)", "2*sin(w1)"]``.
    constants : mapping of name to float, optional
        Named numbers the expressions may use (``{"a": 6.0}``).
    field : str
        Prefix for error messages, the scenario path of ``f`` (``surface.f``).
    variables : (str, str)
        Names of the two parameters (``GraphSurface`` uses x, y).

    Raises
    ------
    SurfaceError
        Naming the component, e.g. ``surface.f[1]: unknown symbol 'w3' ...``.
    """

    def __init__(
        self,
        f: Sequence[str],
        constants: Mapping[str, float] | None = None,
        *,
        field: str = "surface.f",
        variables: tuple[str, str] = ("w1", "w2"),
    ) -> None:
        if isinstance(f, str) or not isinstance(f, Sequence):
            raise SurfaceError(f"{field}: must be a list of n >= 2 expression strings, got {f!r}")
        if len(f) < 2:
            raise SurfaceError(f"{field}: needs n >= 2 components, got {len(f)}")
        w1, w2 = sp.symbols(variables, real=True)
        symbols = {variables[0]: w1, variables[1]: w2}
        for name, value in _constant_symbols(constants, f"{field.rsplit('.', 1)[0]}.constants").items():
            if name in symbols:
                raise SurfaceError(f"{field}: constant '{name}' shadows a variable")
            symbols[name] = value
        exprs = [parse_expression(text, symbols, f"{field}[{j}]") for j, text in enumerate(f)]
        self.expressions: tuple[str, ...] = tuple(f)
        self.symbolic: tuple[Any, ...] = tuple(exprs)
        first = [[sp.diff(e, w1) for e in exprs], [sp.diff(e, w2) for e in exprs]]
        second = [
            [sp.diff(e, w1, 2) for e in exprs],
            [sp.diff(e, w1, w2) for e in exprs],
            [sp.diff(e, w2, 2) for e in exprs],
        ]
        self._first = sp.lambdify((w1, w2), [exprs, *first], modules="numpy", cse=True)
        self._second = sp.lambdify((w1, w2), second, modules="numpy", cse=True)
        self._n = len(exprs)

    @property
    def n(self) -> int:
        return self._n

    def _columns(self, func: Any, omega: FloatArray) -> list[FloatArray]:
        w = as_omega(omega)
        with np.errstate(all="ignore"):
            groups = func(w[:, 0], w[:, 1])
        return [_stack_columns(list(group), len(w)) for group in groups]

    def evaluate(self, omega: FloatArray) -> SurfacePoint:
        f, f1, f2 = self._columns(self._first, omega)
        return SurfacePoint(f, f1, f2)

    def second_derivatives(self, omega: FloatArray) -> SurfaceCurvature:
        f11, f12, f22 = self._columns(self._second, omega)
        return SurfaceCurvature(f11, f12, f22)

    def __repr__(self) -> str:
        return f"ExpressionSurface({list(self.expressions)!r})"


class GraphSurface(ExpressionSurface):
    """The graph z = g(x, y) in R^3 with (x, y) = (w1, w2): f = (w1, w2, g(w1, w2)).

    ``g`` is an expression string in x and y (same whitelist as ``ExpressionSurface``).
    Never degenerate: F1 x F2 = (-g_x, -g_y, 1).
    """

    def __init__(self, g: str, constants: Mapping[str, float] | None = None) -> None:
        if not isinstance(g, str):
            raise SurfaceError(f"surface.g: must be an expression string in x and y, got {g!r}")
        # the field name the user wrote is g, so errors say surface.g rather than surface.f[2]
        x, y = sp.symbols("x y", real=True)
        symbols = {"x": x, "y": y, **_constant_symbols(constants, "surface.constants")}
        parse_expression(g, symbols, "surface.g")
        super().__init__(["x", "y", g], constants, field="surface.f", variables=("x", "y"))
        self.g = g

    def __repr__(self) -> str:
        return f"GraphSurface(g={self.g!r})"


def _check_surface(obj: object, field: str) -> Surface:
    if not isinstance(obj, Surface):
        raise SurfaceError(
            f"{field}: returned {type(obj).__name__}, which lacks n / evaluate / second_derivatives"
        )
    n = obj.n
    if not isinstance(n, int | np.integer) or n < 2:
        raise SurfaceError(f"{field}: surface.n must be an integer >= 2, got {n!r}")
    probe = np.array([[0.1, 0.2], [0.3, -0.4]])
    try:
        point = obj.evaluate(probe)
        curvature = obj.second_derivatives(probe)
    except Exception as exc:  # a user hook may fail in any way; report it as a surface error
        raise SurfaceError(f"{field}: evaluating the surface failed: {exc}") from exc
    named = [*zip(("f", "f1", "f2"), point, strict=True), *zip(("f11", "f12", "f22"), curvature, strict=True)]
    for name, value in named:
        if np.shape(value) != (2, n):
            raise SurfaceError(f"{field}: {name} has shape {np.shape(value)}, expected (N, {n}) = (2, {n})")
    return obj


def check_hook_path(hook: object) -> tuple[str, str]:
    """``module:callable`` of a surface hook, checked before anything is imported.

    The module path must be dotted identifiers outside the standard library (a surface is
    never there, and ``os:system`` or ``subprocess:getoutput`` must not run), the callable a
    public identifier.

    Raises
    ------
    SurfaceError
        Naming ``surface.hook``.
    """
    if not isinstance(hook, str) or hook.count(":") != 1:
        raise SurfaceError(f"surface.hook: must look like 'module:callable', got {hook!r}")
    module_name, attr = hook.split(":")
    parts = module_name.split(".")
    if not all(part.isidentifier() for part in parts) or not attr.isidentifier() or attr.startswith("_"):
        raise SurfaceError(f"surface.hook: must look like 'package.module:callable', got {hook!r}")
    if parts[0] in sys.stdlib_module_names or parts[0] == "builtins":
        raise SurfaceError(f"surface.hook: '{module_name}' is a standard-library module, not a surface")
    return module_name, attr


def surface_from_hook(hook: str, **params: object) -> Surface:
    """Build a surface by calling ``module:callable`` with ``params``; the result must satisfy ``Surface``.

    Raises
    ------
    SurfaceError
        When the hook string is malformed, cannot be imported, fails, or returns a non-surface.
    """
    module_name, attr = check_hook_path(hook)
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise SurfaceError(f"surface.hook: cannot import module '{module_name}': {exc}") from None
    factory = getattr(module, attr, None)
    if not callable(factory):
        raise SurfaceError(f"surface.hook: '{module_name}' has no callable '{attr}'")
    try:
        obj = factory(**params)
    except SurfaceError:
        raise
    except Exception as exc:  # the hook is user code; name it in the error rather than crash
        raise SurfaceError(f"surface.hook: {hook}({', '.join(params)}) failed: {exc}") from exc
    return _check_surface(obj, "surface.hook")


_KINDS: dict[str, tuple[Callable[..., Surface], frozenset[str]]] = {
    "torus": (lambda **p: Torus(**{k: _positive(v, f"surface.{k}") for k, v in p.items()}),
              frozenset({"major_radius", "minor_radius"})),
    "sphere": (lambda **p: Sphere(**p), frozenset({"radius"})),
    "ellipsoid": (lambda **p: Ellipsoid(**p), frozenset({"a", "b", "c"})),
    "cylinder": (lambda **p: Cylinder(**p), frozenset({"radius"})),
    "plane": (lambda **p: Plane(**p), frozenset({"origin", "span1", "span2"})),
    "graph": (lambda **p: GraphSurface(**p), frozenset({"g", "constants"})),
    "expression": (lambda **p: ExpressionSurface(**p), frozenset({"f", "constants"})),
}  # fmt: skip
SURFACE_KINDS: tuple[str, ...] = (*_KINDS, "hook")
"""Every ``kind`` ``make_surface`` accepts."""


def make_surface(kind: str, **params: object) -> Surface:
    """The surface factory used by the scenario loader (``[surface]`` table minus ``kind``).

    Parameters
    ----------
    kind : one of ``SURFACE_KINDS``.
    **params : the kind's parameters (torus: major_radius, minor_radius; sphere, cylinder: radius;
        ellipsoid: a, b, c; plane: origin, span1, span2; graph: g, constants; expression: f,
        constants; hook: hook and whatever the hook takes). An optional ``n`` is checked against
        the surface's dimension.

    Raises
    ------
    SurfaceError
        Unknown kind, unknown or missing parameter, bad value; the message names the field.
    """
    expected_n = params.pop("n", None)
    if kind == "hook":
        if "hook" not in params:
            raise SurfaceError("surface.hook: required for kind 'hook' ('module:callable')")
        hook = params.pop("hook")
        surface = surface_from_hook(hook, **params)  # type: ignore[arg-type]
    elif kind in _KINDS:
        factory, allowed = _KINDS[kind]
        unknown = sorted(set(params) - allowed)
        if unknown:
            raise SurfaceError(
                f"surface.{unknown[0]}: unknown parameter for kind '{kind}' "
                f"(allowed: {', '.join(sorted(allowed))})"
            )
        required = {"graph": "g", "expression": "f"}.get(kind)
        if required is not None and required not in params:
            raise SurfaceError(f"surface.{required}: required for kind '{kind}'")
        surface = factory(**params)
    else:
        raise SurfaceError(f"surface.kind: unknown kind {kind!r} (known: {', '.join(SURFACE_KINDS)})")
    if expected_n is not None and expected_n != surface.n:
        raise SurfaceError(
            f"surface.n: {expected_n!r} does not match the {kind} surface, which lives in R^{surface.n}"
        )
    return surface
