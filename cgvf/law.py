"""The CGVF law of the paper, Section III, as pure array functions.

Equations held here (labels as in ``cgvf-surface-navigation.tex``):

- (err_phi)             surface errors   phi_ij = x_ij - f_ij(Omega_i)
- (high_eq_GVF2)        the higher-dimensional field for a general auxiliary vector
                        m = (0, ..., 0, m_{n+1}, m_{n+2})
- (desired_law)         u_i and the virtual-coordinate rates dOmega_i/dt
- (de_eta)              the repulsion eta_i over the neighbour set N_i(t)
- (sening_neighbor)     N_i(t) = {k != i : ||Omega_i - Omega_k|| < R}
- (alpha), (exam_poten_func), (derivative_poten_func)  the barrier alpha(s)
- (dynamic_virtual_target)  dOmega*/dt = ((-1)^n m_{n+2}, -(-1)^n m_{n+1})

One code path serves a single agent and all N robots. Neighbours are given as
*directed pairs*: for pair p, ``rows[p]`` is the robot that feels the repulsion and
``others[p]`` the Omega it believes its neighbour has. For the exact all-robot case
``all_pairs()`` builds them from a k-d tree (O(N log N)); an agent builds its own
from the messages it heard (``pairs_from_others()``), possibly extrapolated, and the
networked simulator gives each receiver its own, possibly stale, view.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, NamedTuple

from .lazy import numpy_on_first_use
from .surfaces import Surface, SurfacePoint, as_omega, curvature_point, evaluate_point
from .types import FloatArray, IntArray

if TYPE_CHECKING:
    import numpy as np
else:
    np = numpy_on_first_use(globals())

PAPER_M = (-1.0, 1.0)
"""The paper's auxiliary vector entries (m_{n+1}, m_{n+2}) = (-1, 1), Section III."""


class BarrierViolation(ValueError):
    """Raised when a pair reaches ||Omega_i - Omega_k|| <= r, where alpha is undefined."""

    def __init__(self, rows: IntArray, distances: FloatArray, r: float) -> None:
        self.rows = rows
        self.distances = distances
        super().__init__(
            f"{len(rows)} neighbour pair(s) at Omega-distance <= r = {r:g} "
            f"(closest {float(np.min(distances)):.6g}); the barrier alpha is undefined there"
        )


@dataclass(frozen=True)
class LawParams:
    """Gains and radii of the CGVF (desired_law), (sening_neighbor), (exam_poten_func).

    Parameters
    ----------
    k : array, shape (n,) or (N, n)
        Surface-convergence gains k_{i,j} > 0, one per coordinate (and optionally per robot).
    c : float or array of shape (N,)
        Virtual-coordinate gain c_i > 0.
    sensing_radius : float
        R, the neighbour range in Omega-space [rad].
    safe_radius : float
        r < R, the barrier radius in Omega-space [rad].
    m : (float, float)
        (m_{n+1}, m_{n+2}), both non-zero; the paper uses (-1, 1).
    """

    k: FloatArray
    c: FloatArray | float
    sensing_radius: float
    safe_radius: float
    m: tuple[float, float] = field(default=PAPER_M)

    def __post_init__(self) -> None:
        k = np.asarray(self.k, dtype=float)
        object.__setattr__(self, "k", k)
        check_law_values(k.reshape(-1).tolist(), np.asarray(self.c, dtype=float).reshape(-1).tolist(),
                         self.sensing_radius, self.safe_radius, self.m)  # fmt: skip

    @property
    def R(self) -> float:  # noqa: N802 - the paper's symbol
        return self.sensing_radius

    @property
    def r(self) -> float:
        return self.safe_radius


def check_law_values(
    k: Sequence[float], c: Sequence[float], sensing_radius: float, safe_radius: float, m: Sequence[float]
) -> None:
    """What ``LawParams`` and ``OneRobotLaw`` require of their values; ValueError naming the field."""
    if not all(math.isfinite(v) and v > 0 for v in k):
        raise ValueError("k: every gain must be finite and > 0")
    if not all(math.isfinite(v) and v > 0 for v in c):
        raise ValueError("c: every gain must be finite and > 0")
    if not (0 < safe_radius < sensing_radius < math.inf):
        raise ValueError(f"radii: need 0 < r < R, got r = {safe_radius}, R = {sensing_radius}")
    m1, m2 = m
    if m1 == 0 or m2 == 0 or not (math.isfinite(m1) and math.isfinite(m2)):
        raise ValueError(f"m: m_(n+1) and m_(n+2) must be finite and non-zero, got {m}")


class OneRobotLaw(NamedTuple):
    """One robot's row of ``LawParams`` in floats: its gains k_1..k_n and c, the radii and m.

    What one robot's tick reads (``cgvf.networked.advance_one_floats`` takes it where it takes
    ``LawParams``), built and checked without numpy: an agent of the paper's case imports none
    (``cgvf.lazy``). ``law_params()`` is the same row as ``LawParams`` for the array paths.
    """

    k: tuple[float, ...]
    c: float
    sensing_radius: float
    safe_radius: float
    m: tuple[float, float]

    @classmethod
    def checked(
        cls, k: Sequence[float], c: float, sensing_radius: float, safe_radius: float, m: Sequence[float]
    ) -> OneRobotLaw:
        """The row, held to what ``LawParams`` requires (``check_law_values``)."""
        row = cls(tuple(float(v) for v in k), float(c), float(sensing_radius), float(safe_radius),
                  (float(m[0]), float(m[1])))  # fmt: skip
        check_law_values(row.k, (row.c,), row.sensing_radius, row.safe_radius, row.m)
        return row

    @property
    def gains(self) -> tuple[list[float], float]:
        """``(k_1..k_n, c)``: ``cgvf.networked.one_robot_gains`` of this row."""
        return list(self.k), self.c

    def law_params(self) -> LawParams:
        """This row as ``LawParams``, k shaped (1, n) and c (1,) (``cgvf.networked.one_robot_params``)."""
        return LawParams(k=np.array([self.k]), c=np.array([self.c]), sensing_radius=self.sensing_radius,
                         safe_radius=self.safe_radius, m=self.m)  # fmt: skip


class Pairs(NamedTuple):
    """Directed neighbour pairs: robot ``rows[p]`` believes a neighbour is at ``others[p]``.

    ``ids[p]`` names that neighbour (an index or a robot id); -1 when unknown.
    """

    rows: IntArray
    others: FloatArray
    ids: IntArray


class LawOutput(NamedTuple):
    """Everything (desired_law) computes for N robots.

    u : (N, n) velocity command [m/s]; omega_rate : (N, 2) dOmega_i/dt [rad/s];
    phi : (N, n) surface errors (err_phi) [m]; eta : (N, 2) repulsion (de_eta);
    coordination : (N, 2) the term -c_i (Omega_i - Omega_hat_i) + eta_i, whose limit is 0
    (the paper's epsilon_i of (replace_coordination) when Omega_hat = Omega*);
    point : the surface and its Jacobian at Omega.
    """

    u: FloatArray
    omega_rate: FloatArray
    phi: FloatArray
    eta: FloatArray
    coordination: FloatArray
    point: SurfacePoint


def target_rate(n: int, m: tuple[float, float] = PAPER_M) -> FloatArray:
    """dOmega*/dt of the virtual target, eq. (dynamic_virtual_target), shape (2,) [rad/s]."""
    return np.array(target_rate_floats(n, m))


def target_rate_floats(n: int, m: Sequence[float] = PAPER_M) -> tuple[float, float]:
    """``target_rate`` as two floats."""
    sign = (-1.0) ** n
    m_n1, m_n2 = m
    return (sign * m_n2, -sign * m_n1)


def alpha(s: FloatArray, sensing_radius: float, safe_radius: float) -> FloatArray:
    """Barrier alpha(s) = (s - R)^2 / (s - r)^2 on (r, R], 0 beyond R; eq. (exam_poten_func).

    Returns +inf for s <= r, where the paper leaves alpha undefined (its limit is +inf).
    """
    s = np.asarray(s, dtype=float)
    R, r = sensing_radius, safe_radius
    with np.errstate(divide="ignore", invalid="ignore"):
        value = np.where(s < R, (s - R) ** 2 / (s - r) ** 2, 0.0)
    return np.where(s <= r, np.inf, value)


def alpha_derivative(s: FloatArray, sensing_radius: float, safe_radius: float) -> FloatArray:
    """d alpha / ds = 2 (s - R)(R - r) / (s - r)^3 on (r, R], 0 beyond; eq. (derivative_poten_func)."""
    s = np.asarray(s, dtype=float)
    R, r = sensing_radius, safe_radius
    with np.errstate(divide="ignore", invalid="ignore"):
        value = np.where(s < R, 2.0 * (s - R) * (R - r) / (s - r) ** 3, 0.0)
    return np.where(s <= r, -np.inf, value)


def alpha_integral(s: FloatArray, sensing_radius: float, safe_radius: float) -> FloatArray:
    """int_s^R alpha(q) dq, the barrier part of V, eq. (V_1); 0 for s >= R, +inf for s <= r.

    With u = s - r and d = R - r: d^2/u - u + 2 d ln(u/d).
    """
    s = np.asarray(s, dtype=float)
    R, r = sensing_radius, safe_radius
    d = R - r
    with np.errstate(divide="ignore", invalid="ignore"):
        u = s - r
        value = np.where(s < R, d * d / u - u + 2.0 * d * np.log(u / d), 0.0)
    return np.where(s <= r, np.inf, value)


def all_pairs(omega: FloatArray, sensing_radius: float) -> Pairs:
    """Directed pairs (i, k), k != i, with ||Omega_i - Omega_k|| < R, eq. (sening_neighbor).

    A k-d tree makes this O(N log N) in N for a bounded number of neighbours each.
    """
    from scipy.spatial import cKDTree  # here, not at import: an agent never builds the whole swarm's pairs

    w = as_omega(omega)
    tree = cKDTree(w)
    undirected = tree.query_pairs(sensing_radius, output_type="ndarray")
    if undirected.size == 0:
        empty = np.zeros(0, dtype=np.intp)
        return Pairs(empty, np.zeros((0, 2)), empty)
    i = np.concatenate([undirected[:, 0], undirected[:, 1]]).astype(np.intp)
    k = np.concatenate([undirected[:, 1], undirected[:, 0]]).astype(np.intp)
    distance = np.linalg.norm(w[i] - w[k], axis=1)
    keep = distance < sensing_radius  # query_pairs is <= R; the paper's set is strict
    return Pairs(i[keep], w[k[keep]], k[keep])


def pairs_from_others(
    omega_self: FloatArray, others: FloatArray, sensing_radius: float, ids: IntArray | None = None
) -> Pairs:
    """Pairs for one robot (row 0) from the Omega of the others it heard, shape (K, 2)."""
    own = as_omega(omega_self)[0]
    others = np.asarray(others, dtype=float).reshape(-1, 2)
    ids_arr = np.full(len(others), -1, dtype=np.intp) if ids is None else np.asarray(ids, dtype=np.intp)
    distance = np.linalg.norm(others - own, axis=1)
    keep = distance < sensing_radius
    return Pairs(np.zeros(int(keep.sum()), dtype=np.intp), others[keep], ids_arr[keep])


def repulsion(
    omega: FloatArray, pairs: Pairs, sensing_radius: float, safe_radius: float
) -> FloatArray:
    """eta_i = sum_k alpha(||Omega_ik||) Omega_ik / ||Omega_ik||, eq. (de_eta), shape (N, 2).

    Raises
    ------
    BarrierViolation
        If any pair is at distance <= r (or coincides), where the law is undefined.
    """
    w = as_omega(omega)
    eta = np.zeros_like(w)
    if len(pairs.rows) == 0:
        return eta
    diff = w[pairs.rows] - pairs.others
    distance = np.sqrt(np.einsum("ij,ij->i", diff, diff))
    inside = distance <= safe_radius
    if np.any(inside):
        raise BarrierViolation(pairs.rows[inside], distance[inside], safe_radius)
    R, r = sensing_radius, safe_radius
    active = distance < R
    d = distance[active]
    # alpha(s)/s written out, the hot path of every agent and of the simulator
    weight = (d - R) ** 2 / ((d - r) ** 2 * d)
    np.add.at(eta, pairs.rows[active], diff[active] * weight[:, None])
    return eta


def lag_compensated_velocity(
    u: FloatArray,
    omega: FloatArray,
    drift: FloatArray,
    point: SurfacePoint,
    surface: Surface,
    hold_s: float,
    lag_s: float,
    delay_s: float = 0.0,
) -> FloatArray:
    """The velocity command (N, n) [m/s] for vehicles that lag the law's ``u`` and hold each
    command for a control period.

    A vehicle whose velocity follows its command with a first-order lag ``lag_s`` and that
    holds the command for 2 ``hold_s`` flies, on a formation moving along the surface at the
    drift r = dOmega*/dt, about the surface velocity v = f1 r1 + f2 r2 taken ``hold_s`` late
    and ``lag_s`` behind its own acceleration. The command therefore leads u by the change of v
    over the hold and by ``lag_s`` times dv/dt = f11 r1^2 + 2 f12 r1 r2 + f22 r2^2, both at
    Omega + hold_s r. The lead is taken along the drift, not along the law's own rate: that
    rate jitters with the barrier's stiffness, and a lead built on it amplifies the jitter.

    A vehicle that also acts on each command ``delay_s`` late (an autopilot's transport and
    estimator dead time) flies at t what was asked for at t + delay: the lead then goes to
    Omega + (hold_s + delay_s) r, exactly along the drift rather than as the first-order
    ``(lag_s + delay_s) dv`` a pure lag of ``lag_s + delay_s`` would give.

    Parameters
    ----------
    u : (N, n) the law's command [m/s].
    omega : (N, 2) where the law was evaluated [rad].
    drift : (2,) dOmega*/dt [rad/s].
    point : the surface at ``omega`` (the law's ``LawOutput.point``).
    surface : the surface f.
    hold_s : half the control period [s].
    lag_s : the vehicle's velocity time constant [s].
    delay_s : the vehicle's dead time before it acts on a command [s].
    """
    r1, r2 = float(drift[0]), float(drift[1])
    ahead = np.asarray(omega, dtype=float) + (hold_s + delay_s) * np.asarray(drift, dtype=float)
    later = surface.evaluate(ahead)
    bend = surface.second_derivatives(ahead)
    v_now = point.f1 * r1 + point.f2 * r2
    v_later = later.f1 * r1 + later.f2 * r2
    dv = bend.f11 * (r1 * r1) + 2.0 * bend.f12 * (r1 * r2) + bend.f22 * (r2 * r2)
    return np.asarray(u, dtype=float) + (v_later - v_now) + lag_s * dv


def lag_compensated_velocity_one(
    u: tuple[float, ...],
    omega: tuple[float, float],
    drift: tuple[float, float],
    f1: tuple[float, ...],
    f2: tuple[float, ...],
    surface: Surface,
    hold_s: float,
    lag_s: float,
    delay_s: float = 0.0,
) -> tuple[float, ...]:
    """``lag_compensated_velocity`` for one robot, in floats: what a MAVLink agent computes at
    every tick (the vectorized form costs ~15 numpy calls on one row). ``u`` the law's command
    (n floats) [m/s], ``omega`` where the law was evaluated and ``f1``, ``f2`` the surface's
    Jacobian columns there (the law's point), ``drift`` dOmega*/dt; the rest as there. The tests
    hold the two forms to the same result on every built-in surface and on expression surfaces."""
    r1, r2 = float(drift[0]), float(drift[1])
    lead = hold_s + delay_s
    a1, a2 = omega[0] + lead * r1, omega[1] + lead * r2
    _, g1, g2 = evaluate_point(surface, a1, a2)
    f11, f12, f22 = curvature_point(surface, a1, a2)
    r11, r12, r22 = r1 * r1, r1 * r2, r2 * r2
    return tuple(
        u_k
        + ((g1_k * r1 + g2_k * r2) - (f1_k * r1 + f2_k * r2))
        + lag_s * (b11 * r11 + 2.0 * b12 * r12 + b22 * r22)
        for u_k, f1_k, f2_k, g1_k, g2_k, b11, b12, b22 in zip(u, f1, f2, g1, g2, f11, f12, f22, strict=True)
    )


def surface_error(x: FloatArray, f: FloatArray) -> FloatArray:
    """phi_ij = x_ij - f_ij(Omega_i), eq. (err_phi), shape (N, n) [m]."""
    return np.asarray(x, dtype=float) - f


def _per_robot(value: FloatArray | float, count: int, width: int | None) -> FloatArray:
    arr = np.asarray(value, dtype=float)
    if width is None:
        return arr if arr.shape == (count,) else np.broadcast_to(arr, (count,))
    return arr if arr.shape == (count, width) else np.broadcast_to(arr, (count, width))


def cgvf(
    x: FloatArray,
    omega: FloatArray,
    omega_hat: FloatArray,
    surface: Surface,
    params: LawParams,
    pairs: Pairs | None = None,
    point: SurfacePoint | None = None,
) -> LawOutput:
    """The CGVF of eq. (desired_law) for N robots at once (N = 1 for an agent).

    Parameters
    ----------
    x : (N, n) positions [m].
    omega : (N, 2) virtual coordinates Omega_i [rad].
    omega_hat : (N, 2) or (2,) each robot's estimate of the target Omega* [rad].
    surface : the parametrization f.
    params : gains and radii.
    pairs : directed neighbour pairs; ``None`` means all N robots see each other exactly
        (``all_pairs``).
    point : ``surface.evaluate(omega)`` when the caller has it already (an integrator that
        evaluated the surface at the end of its previous step).

    Returns
    -------
    LawOutput
        u_ij = (-1)^n (m_{n+2} F1_ij - m_{n+1} F2_ij) - k_ij phi_ij,
        dw_i1/dt = (-1)^n m_{n+2} + sum_j k_ij phi_ij F1_ij - c_i (w_i1 - what_i1) + eta_i1,
        dw_i2/dt = -(-1)^n m_{n+1} + sum_j k_ij phi_ij F2_ij - c_i (w_i2 - what_i2) + eta_i2.
        With m = (-1, 1) this is the paper's (desired_law) verbatim.
    """
    w = as_omega(omega)
    count = len(w)
    x = np.asarray(x, dtype=float).reshape(count, -1)
    n = surface.n
    if x.shape[1] != n:
        raise ValueError(f"x has {x.shape[1]} coordinates, the surface lives in R^{n}")
    if point is None:
        point = surface.evaluate(w)
    phi = surface_error(x, point.f)
    k = _per_robot(params.k, count, n)
    c = _per_robot(params.c, count, None)
    sign = (-1.0) ** n
    m_n1, m_n2 = params.m
    k_phi = k * phi
    u = sign * (m_n2 * point.f1 - m_n1 * point.f2) - k_phi
    if pairs is None:
        pairs = all_pairs(w, params.sensing_radius)
    eta = repulsion(w, pairs, params.sensing_radius, params.safe_radius)
    hat = np.asarray(omega_hat, dtype=float)
    if hat.shape != w.shape:
        hat = np.broadcast_to(hat, w.shape)
    coordination = -c[:, None] * (w - hat) + eta
    convergence = np.empty_like(w)
    convergence[:, 0] = np.einsum("ij,ij->i", k_phi, point.f1)
    convergence[:, 1] = np.einsum("ij,ij->i", k_phi, point.f2)
    omega_rate = target_rate(n, params.m) + convergence + coordination
    return LawOutput(u, omega_rate, phi, eta, coordination, point)
