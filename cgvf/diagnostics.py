"""Diagnostics of a formation: the Lyapunov function V of eq. (V_1), the coordination terms the
report plots, physical inter-robot distances, and a degeneracy check of the parametrization.

Beyond the paper: Omega-gaps larger than r imply physical gaps only where the Jacobian
[F1 F2] is well conditioned. Near a sphere's pole F2 -> 0, so two robots with very different
longitudes sit on top of each other; ``degeneracy`` reports this with the physical minimum distance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .law import LawParams, Pairs, _per_robot, all_pairs, alpha_integral, surface_error
from .surfaces import Surface, as_omega
from .types import FloatArray, IntArray


def lyapunov(
    x: FloatArray,
    omega: FloatArray,
    omega_target: FloatArray,
    surface: Surface,
    params: LawParams,
    pairs: Pairs | None = None,
) -> float:
    """The Lyapunov function of eq. (V_1):

    V = sum_i [Phi_i^T K_i Phi_i / 2 + c_i |Omega_i - Omega*|^2 / 2]
        + sum_i sum_{k in N_i} int_{|Omega_ik|}^R alpha(s) ds.

    As in the paper, the barrier sum runs over *directed* pairs (i, k) and (k, i) both.

    Parameters
    ----------
    x : (N, n) positions [m]; omega : (N, 2) [rad]; omega_target : (2,) Omega* [rad].
    pairs : directed neighbour pairs; ``None`` uses the exact ``all_pairs``.

    Returns
    -------
    float
        V, +inf if any pair is at distance <= r.
    """
    w = as_omega(omega)
    count = len(w)
    phi = surface_error(np.asarray(x, dtype=float).reshape(count, -1), surface.evaluate(w).f)
    k = _per_robot(params.k, count, surface.n)
    c = _per_robot(params.c, count, None)
    tilde = w - np.asarray(omega_target, dtype=float)
    quadratic = 0.5 * np.sum(k * phi * phi) + 0.5 * np.sum(c * np.einsum("ij,ij->i", tilde, tilde))
    if pairs is None:
        pairs = all_pairs(w, params.sensing_radius)
    distance = np.linalg.norm(w[pairs.rows] - pairs.others, axis=1)
    barrier = alpha_integral(distance, params.sensing_radius, params.safe_radius)
    return float(quadratic + np.sum(barrier))


def coordination_terms(
    omega: FloatArray, omega_hat: FloatArray, eta: FloatArray, c: FloatArray | float
) -> FloatArray:
    """c_i (w_ij - hat_ij) - eta_ij, shape like ``omega`` ((N, 2) or (T, N, 2)).

    This is -epsilon_i of eq. (replace_coordination) when hat = Omega*, and tends to 0. The
    paper's Fig. caption plots c_i w_ij - eta_ij, which cannot vanish while Omega* moves
    (it tends to c_i w*_j); this is what does vanish.

    Parameters
    ----------
    c : float or (N,) per-robot gain.
    """
    w = np.asarray(omega, dtype=float)
    gain = np.asarray(c, dtype=float)
    gain = gain[..., None] if gain.ndim >= 1 else gain
    return gain * (w - np.asarray(omega_hat, dtype=float)) - np.asarray(eta, dtype=float)


def physical_min_distance(x: FloatArray) -> float | FloatArray:
    """Smallest pairwise Euclidean distance [m] between robots: x (N, n) -> float, (T, N, n) -> (T,).

    inf when N < 2. A k-d tree nearest-neighbour query, O(N log N).
    """
    arr = np.asarray(x, dtype=float)
    if arr.ndim == 3:
        return np.array([physical_min_distance(frame) for frame in arr])
    if len(arr) < 2:
        return float("inf")
    from scipy.spatial import cKDTree

    distance, _ = cKDTree(arr).query(arr, k=2)
    return float(np.min(distance[:, 1]))


_DENSE_MAX = 512
"""Up to this many robots omega_min_distance compares all pairs (an (N, N) array, 2 MiB at 512)."""


def omega_min_distance(omega: FloatArray) -> float:
    """Smallest pairwise Omega-distance [rad] (inf when N < 2): all pairs for a few hundred robots,
    a k-d tree beyond. Every agent checks its initial states with it, and the dense path spares
    it importing scipy (tens of MB per process)."""
    w = as_omega(omega)
    if len(w) < 2:
        return float("inf")
    if len(w) <= _DENSE_MAX:
        d = w[:, None, :] - w[None, :, :]
        squared = np.einsum("ijk,ijk->ij", d, d)
        np.fill_diagonal(squared, np.inf)
        return float(np.sqrt(squared.min()))
    from scipy.spatial import cKDTree

    distance, _ = cKDTree(w).query(w, k=2)
    return float(np.min(distance[:, 1]))


def jacobian_singular_values(surface: Surface, omega: FloatArray) -> FloatArray:
    """Singular values (sigma_max, sigma_min) of [F1 F2] per robot, shape (N, 2) [m/rad].

    Closed form from the 2x2 Gram matrix, so it stays vectorized for large N.
    """
    point = surface.evaluate(as_omega(omega))
    g11 = np.einsum("ij,ij->i", point.f1, point.f1)
    g22 = np.einsum("ij,ij->i", point.f2, point.f2)
    g12 = np.einsum("ij,ij->i", point.f1, point.f2)
    mean = 0.5 * (g11 + g22)
    spread = np.sqrt(0.25 * (g11 - g22) ** 2 + g12**2)
    # clip: rounding can push the smaller eigenvalue of a singular Gram matrix slightly below 0
    return np.sqrt(np.clip(np.stack([mean + spread, mean - spread], axis=1), 0.0, None))


@dataclass(frozen=True)
class DegeneracyWarning:
    """The parametrization is nearly singular where some robots are.

    robots : indices whose Jacobian condition sigma_min / sigma_max is below the threshold.
    sigma_min : their smallest singular values [m/rad].
    omega_min_distance : smallest pairwise Omega gap [rad]; physical_min_distance : smallest
    physical gap [m], which is what actually matters for collisions.
    """

    robots: IntArray
    sigma_min: FloatArray
    omega_min_distance: float
    physical_min_distance: float
    message: str


def degeneracy(
    surface: Surface,
    omega: FloatArray,
    x: FloatArray | None = None,
    *,
    condition_threshold: float = 0.1,
) -> DegeneracyWarning | None:
    """A ``DegeneracyWarning`` when some robot's Jacobian has sigma_min < threshold * sigma_max, else None.

    A condition ratio of 0.1 is, on a sphere, within about 5.7 degrees of a pole. Physical
    distances use ``x`` when given, else f(Omega) (the robots' places once on the surface).
    """
    w = as_omega(omega)
    singular = jacobian_singular_values(surface, w)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(singular[:, 0] > 0, singular[:, 1] / singular[:, 0], 0.0)
    bad = np.flatnonzero(ratio < condition_threshold)
    if bad.size == 0:
        return None
    positions = surface.evaluate(w).f if x is None else np.asarray(x, dtype=float)
    physical = physical_min_distance(positions)
    omega_gap = omega_min_distance(w)
    message = (
        f"degenerate parametrization at {bad.size} robot(s) {bad[:10].tolist()}: |F1 x F2| nearly 0 "
        f"(smallest singular value {float(np.min(singular[bad, 1])):.3g} m/rad); Omega gaps do not imply "
        f"physical gaps there: min Omega distance {omega_gap:.3g} rad, "
        f"physical minimum distance {physical:.3g} m"
    )
    return DegeneracyWarning(bad, singular[bad, 1], omega_gap, float(physical), message)
