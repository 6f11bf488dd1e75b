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


def physical_min_distance_over_run(x: FloatArray) -> tuple[float, int | None]:
    """(smallest pairwise Euclidean distance [m] over every sample, the sample's index) for x (T, N, n).

    Robots with a non-finite position at a sample (not heard yet in a recording) are left out of
    that sample. (inf, None) when no sample has two robots. The report's "physical minimum
    distance over the run" and the degeneracy warning both come from this function.
    """
    arr = np.asarray(x, dtype=float)
    best, index = float("inf"), None
    for k, frame in enumerate(arr):
        distance = physical_min_distance(frame[np.all(np.isfinite(frame), axis=1)])
        if isinstance(distance, float) and distance < best:
            best, index = distance, k
    return best, index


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
    physical gap [m], which is what actually matters for collisions. For a whole run
    (``degeneracy_over_run``) robots are those degenerate at any sample, the distances are the
    minima over the run and t_s the time [s] of the physical minimum.
    """

    robots: IntArray
    sigma_min: FloatArray
    omega_min_distance: float
    physical_min_distance: float
    message: str
    t_s: float | None = None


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


def _condition_ratio(surface: Surface, omega: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(sigma_min / sigma_max, sigma_min) per row of omega (M, 2); ratio 0 where f is flat."""
    singular = jacobian_singular_values(surface, omega)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(singular[:, 0] > 0, singular[:, 1] / singular[:, 0], 0.0)
    return ratio, singular[:, 1]


def degeneracy_over_run(
    surface: Surface,
    t: FloatArray,
    omega: FloatArray,
    x: FloatArray,
    *,
    condition_threshold: float = 0.1,
) -> DegeneracyWarning | None:
    """``degeneracy`` over every sample of a run: t (T,) [s], omega (T, N, 2) [rad], x (T, N, n) [m].

    Warns when any robot at any sample has sigma_min < threshold * sigma_max, since a pole crossed
    between the final samples leaves no trace at the end. Non-finite rows (robots not heard yet)
    are skipped. The physical minimum is ``physical_min_distance_over_run``; the message also gives
    the Omega distance of that closest physical pair at that instant.
    """
    times = np.asarray(t, dtype=float)
    w = np.asarray(omega, dtype=float)
    positions = np.asarray(x, dtype=float)
    count = w.shape[1]
    flat = w.reshape(-1, 2)
    finite = np.all(np.isfinite(flat), axis=1)
    ratio = np.full(len(flat), np.inf)
    sigma = np.full(len(flat), np.inf)
    ratio[finite], sigma[finite] = _condition_ratio(surface, flat[finite])
    bad_rows = np.flatnonzero(ratio < condition_threshold)
    if bad_rows.size == 0:
        return None
    robots = np.unique(bad_rows % count)
    sigma_by_robot = np.array([np.min(sigma[bad_rows[bad_rows % count == i]]) for i in robots])
    worst_t = float(times[bad_rows[np.argmin(sigma[bad_rows])] // count])
    physical, index = physical_min_distance_over_run(positions)
    omega_gap = min(
        (omega_min_distance(frame[np.all(np.isfinite(frame), axis=1)]) for frame in w), default=float("inf")
    )
    pair_text = ""
    if index is not None:
        frame = positions[index]
        ok = np.flatnonzero(np.all(np.isfinite(frame), axis=1) & np.all(np.isfinite(w[index]), axis=1))
        if len(ok) >= 2:
            from scipy.spatial import cKDTree

            distance, nearest = cKDTree(frame[ok]).query(frame[ok], k=2)
            i = int(np.argmin(distance[:, 1]))
            a, b = ok[i], ok[int(nearest[i, 1])]
            apart = float(np.linalg.norm(w[index, a] - w[index, b]))
            pair_text = f" (robots {min(a, b)} and {max(a, b)}, {apart:.3g} rad apart in Omega then)"
    when = "" if index is None else f" at t = {float(times[index]):.3g} s"
    message = (
        f"degenerate parametrization during the run at {robots.size} robot(s) {robots[:10].tolist()}: "
        f"|F1 x F2| nearly 0 (smallest singular value {float(np.min(sigma_by_robot)):.3g} m/rad at "
        f"t = {worst_t:.3g} s); Omega gaps do not imply physical gaps there: min Omega distance "
        f"{omega_gap:.3g} rad, physical minimum distance over the run {physical:.3g} m{when}{pair_text}"
    )
    return DegeneracyWarning(
        robots, sigma_by_robot, omega_gap, physical, message, None if index is None else float(times[index])
    )


def path_degeneracy(
    surface: Surface,
    omega0: FloatArray,
    target_omega0: FloatArray,
    target_rate_rad_s: FloatArray,
    duration_s: float,
    sensing_radius: float,
    *,
    condition_threshold: float = 0.1,
    samples: int = 400,
) -> str | None:
    """A warning, before a run, when the initial states or the formation's path come near a degenerate
    point of the parametrization (sigma_min < threshold * sigma_max); None otherwise.

    The formation's centroid follows Omega*(t) = Omega*(0) + t dOmega*/dt (Definition 1 (a)); its
    robots settle within a disc around it, of the radius N robots packed hexagonally at spacing R
    fill, R sqrt(N sqrt(3) / (2 pi)), or of the initial spread if that is larger. The path is
    sampled at ``samples`` instants and the disc at its centre, 12 points on its rim and half-way.
    """
    w0 = as_omega(omega0)
    problems = []
    ratio, _ = _condition_ratio(surface, w0)
    bad = np.flatnonzero(ratio < condition_threshold)
    if bad.size:
        problems.append(f"initial state of robot(s) {bad[:10].tolist()}")
    start = np.asarray(target_omega0, dtype=float).reshape(2)
    rate = np.asarray(target_rate_rad_s, dtype=float).reshape(2)
    radius = float(sensing_radius) * np.sqrt(len(w0) * np.sqrt(3.0) / (2.0 * np.pi))
    radius = max(radius, float(np.max(np.linalg.norm(w0 - w0.mean(axis=0), axis=1))))
    angles = np.linspace(0.0, 2.0 * np.pi, 12, endpoint=False)
    rim = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    offsets = np.concatenate([np.zeros((1, 2)), 0.5 * radius * rim, radius * rim])
    times = np.linspace(0.0, float(duration_s), samples)
    centres = start + times[:, None] * rate
    points = (centres[:, None, :] + offsets[None, :, :]).reshape(-1, 2)
    ratio, _ = _condition_ratio(surface, points)
    hit = np.flatnonzero(ratio < condition_threshold)
    if hit.size:
        first = hit[0] // len(offsets)
        problems.append(
            f"the formation's path (a disc of radius {radius:.3g} rad around Omega*(t)) from "
            f"t = {times[first]:.3g} s, near Omega = {np.round(points[hit[0]], 3).tolist()}"
        )
    if not problems:
        return None
    return (
        f"degenerate parametrization ahead: {' and '.join(problems)} near a point where |F1 x F2| is "
        f"nearly 0 (sigma_min < {condition_threshold:g} sigma_max); "
        "Omega gaps do not imply physical gaps there"
    )
