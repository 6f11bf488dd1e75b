"""Parametrized surfaces f: R^2 -> R^n, the paper's S^phy (Definition 1).

Every surface evaluates, vectorized over robots, f(Omega), the Jacobian columns
F1 = df/dw1 and F2 = df/dw2 (eq. gradient_f_omega12) and the second derivatives
(needed by Assumption 4 and by the diagnostics). Shapes: ``omega`` is (N, 2);
values are (N, n).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np

from .types import FloatArray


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
        c1, s1 = np.cos(w[:, 0]), np.sin(w[:, 0])
        c2, s2 = np.cos(w[:, 1]), np.sin(w[:, 1])
        rho = a + b * c1
        f = np.stack([rho * c2, rho * s2, b * s1], axis=1)
        f1 = np.stack([-b * s1 * c2, -b * s1 * s2, b * c1], axis=1)
        f2 = np.stack([-rho * s2, rho * c2, np.zeros_like(c1)], axis=1)
        return SurfacePoint(f, f1, f2)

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
