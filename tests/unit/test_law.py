"""The law of cgvf.law against hand computations, the closed-loop identity (dynamic_path_4), and
chi^hgh's singularity-freeness (property-based)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad

from cgvf.law import (
    BarrierViolation,
    LawParams,
    all_pairs,
    alpha,
    alpha_derivative,
    alpha_integral,
    cgvf,
    pairs_from_others,
    repulsion,
    target_rate,
)
from cgvf.surfaces import Ellipsoid, Sphere, Torus

R, r = 0.6, 0.4


def test_alpha_hand_values() -> None:
    # (s - R)^2 / (s - r)^2: s = 0.5 -> 0.01/0.01; s = 0.45 -> 0.0225/0.0025
    np.testing.assert_allclose(alpha(np.array([0.5, 0.45, 0.6, 0.7]), R, r), [1.0, 9.0, 0.0, 0.0], rtol=1e-12)
    assert np.isinf(alpha(0.4, R, r)) and np.isinf(alpha(0.3, R, r))
    # 2 (s - R)(R - r) / (s - r)^3 at s = 0.5: 2 (-0.1)(0.2) / 0.001 = -40
    np.testing.assert_allclose(alpha_derivative(np.array([0.5, 0.7]), R, r), [-40.0, 0.0], rtol=1e-12)


@pytest.mark.parametrize("s", [0.401, 0.41, 0.45, 0.5, 0.55, 0.599])
def test_alpha_derivative_and_integral_consistent(s: float) -> None:
    h = 1e-7
    numeric = (alpha(s + h, R, r) - alpha(s - h, R, r)) / (2 * h)
    np.testing.assert_allclose(alpha_derivative(s, R, r), numeric, rtol=1e-5)
    value, _ = quad(lambda q: float(alpha(q, R, r)), s, R, epsabs=1e-13, epsrel=1e-12)
    np.testing.assert_allclose(alpha_integral(s, R, r), value, rtol=1e-9)
    assert alpha_integral(0.7, R, r) == 0.0


def test_repulsion_two_and_three_robots_by_hand() -> None:
    omega = np.array([[0.0, 0.0], [0.5, 0.0]])
    eta = repulsion(omega, all_pairs(omega, R), R, r)
    np.testing.assert_allclose(eta, [[-1.0, 0.0], [1.0, 0.0]], atol=1e-12)
    # third robot at distance 0.45 from the first (alpha = 9) and 0.673 > R from the second
    omega = np.array([[0.0, 0.0], [0.5, 0.0], [0.0, 0.45]])
    eta = repulsion(omega, all_pairs(omega, R), R, r)
    np.testing.assert_allclose(eta, [[-1.0, -9.0], [1.0, 0.0], [0.0, 9.0]], atol=1e-12)
    assert np.allclose(eta.sum(axis=0), 0.0)  # used in the proof of Lemma 3


def test_barrier_violation_raised_at_or_inside_r() -> None:
    omega = np.array([[0.0, 0.0], [0.4, 0.0]])
    with pytest.raises(BarrierViolation):
        repulsion(omega, all_pairs(omega, R), R, r)


def test_target_rate_for_n_and_general_m() -> None:
    np.testing.assert_allclose(target_rate(3, (-1.0, 1.0)), [-1.0, -1.0])  # the paper: ((-1)^n, (-1)^n)
    np.testing.assert_allclose(target_rate(2, (-1.0, 1.0)), [1.0, 1.0])
    np.testing.assert_allclose(target_rate(3, (2.0, -0.5)), [0.5, 2.0])  # ((-1)^n m_{n+2}, -(-1)^n m_{n+1})
    np.testing.assert_allclose(target_rate(4, (2.0, -0.5)), [-0.5, -2.0])


def test_one_robot_on_torus_by_hand() -> None:
    # Omega = (0, 0): f = (8, 0, 0), F1 = (0, 0, 2), F2 = (0, 8, 0); x = (9, 1, 0.5) -> phi = (1, 1, 0.5)
    params = LawParams(k=[0.6, 0.6, 0.6], c=3.0, sensing_radius=R, safe_radius=r)
    out = cgvf(np.array([[9.0, 1.0, 0.5]]), np.zeros((1, 2)), np.array([0.5, -0.25]), Torus(), params)
    np.testing.assert_allclose(out.phi, [[1.0, 1.0, 0.5]])
    # u = (-1)^3 (F1 + F2) - k phi = -(0, 8, 2) - (0.6, 0.6, 0.3)
    np.testing.assert_allclose(out.u, [[-0.6, -8.6, -2.3]])
    # w1' = -1 + k phi . F1 - c (0 - 0.5) = -1 + 0.6 + 1.5; w2' = -1 + 4.8 - c (0 + 0.25)
    np.testing.assert_allclose(out.omega_rate, [[1.1, 3.05]])
    np.testing.assert_allclose(out.eta, [[0.0, 0.0]])


def test_single_agent_path_equals_all_robot_path() -> None:
    rng = np.random.default_rng(3)
    omega = np.array([[0.0, 0.0], [0.5, 0.1], [0.2, 0.45], [1.5, 1.5]])
    x = Torus().evaluate(omega).f + rng.normal(size=(4, 3))
    params = LawParams(k=[0.6, 0.5, 0.7], c=3.0, sensing_radius=R, safe_radius=r)
    everyone = cgvf(x, omega, np.zeros(2), Torus(), params)
    for i in range(4):
        others = np.delete(omega, i, axis=0)
        alone = cgvf(
            x[i : i + 1], omega[i], np.zeros(2), Torus(), params, pairs_from_others(omega[i], others, R)
        )
        np.testing.assert_allclose(alone.u[0], everyone.u[i], rtol=1e-13)
        np.testing.assert_allclose(alone.omega_rate[0], everyone.omega_rate[i], rtol=1e-13, atol=1e-14)


def _closed_loop_case(k: np.ndarray, m: tuple[float, float]) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(11)
    omega = np.array([[0.0, 0.0], [0.5, 0.1], [0.1, 0.47], [2.0, -1.0]])
    target = np.array([0.1, 0.05])
    hat = target + rng.normal(scale=0.1, size=(4, 2))  # imperfect estimates: e_i != 0
    surface = Torus()
    x = surface.evaluate(omega).f + rng.normal(size=(4, 3))
    params = LawParams(k=k, c=np.array([3.0, 2.0, 1.0, 4.0]), sensing_radius=R, safe_radius=r, m=m)
    out = cgvf(x, omega, hat, surface, params)
    F1, F2, phi = out.point.f1, out.point.f2, out.phi
    c = np.asarray(params.c)[:, None]
    eps = -c * (omega - target) + out.eta  # (replace_coordination)
    e = c * (hat - target)
    phi_dot = out.u - F1 * out.omega_rate[:, :1] - F2 * out.omega_rate[:, 1:]
    return x, omega, phi, F1, F2, eps, e, phi_dot, out.omega_rate, surface, out.u


@pytest.mark.parametrize("m", [(-1.0, 1.0), (0.5, 2.0)])
def test_closed_loop_identity_dynamic_path_4_general_K(m: tuple[float, float]) -> None:
    k = np.array([0.6, 0.2, 1.3])
    x, omega, phi, F1, F2, eps, e, phi_dot, rate, surface, u = _closed_loop_case(k, m)
    K = np.diag(k)
    paper_differs = []
    for i in range(len(x)):
        f1, f2, p = F1[i], F2[i], phi[i]
        # the correct form for general K: -(K + F1 F1^T K + F2 F2^T K) Phi - F1 (eps1 + e1) - F2 (eps2 + e2)
        want = (
            -(K + np.outer(f1, f1) @ K + np.outer(f2, f2) @ K) @ p
            - f1 * (eps[i, 0] + e[i, 0])
            - f2 * (eps[i, 1] + e[i, 1])
        )
        np.testing.assert_allclose(phi_dot[i], want, rtol=1e-12, atol=1e-12)
        # the tilde-Omega rows of (dynamic_path_4), relative to the target's own motion
        tilde_dot = rate[i] - target_rate(3, m)
        np.testing.assert_allclose(
            tilde_dot, [p @ K @ f1 + eps[i, 0] + e[i, 0], p @ K @ f2 + eps[i, 1] + e[i, 1]]
        )
        # the paper writes -K (I + F1 F1^T + F2 F2^T) Phi: with non-uniform K that differs wherever
        # K does not commute with F F^T (not at Omega = 0, where F1, F2 are axis-aligned)
        paper = (
            -K @ (np.eye(3) + np.outer(f1, f1) + np.outer(f2, f2)) @ p
            - f1 * (eps[i, 0] + e[i, 0])
            - f2 * (eps[i, 1] + e[i, 1])
        )
        paper_differs.append(not np.allclose(paper, want))
    assert sum(paper_differs) >= 2
    # and dPhi/dt really is what the chain rule along (x' = u, Omega' = rate) gives
    h = 1e-6
    plus = (x + h * u) - surface.evaluate(omega + h * rate).f
    minus = (x - h * u) - surface.evaluate(omega - h * rate).f
    np.testing.assert_allclose((plus - minus) / (2 * h), phi_dot, rtol=1e-6, atol=1e-6)


def test_closed_loop_paper_form_holds_for_uniform_k() -> None:
    x, omega, phi, F1, F2, eps, e, phi_dot, *_ = _closed_loop_case(np.array([0.6, 0.6, 0.6]), (-1.0, 1.0))
    K = 0.6 * np.eye(3)
    for i in range(len(x)):
        f1, f2 = F1[i], F2[i]
        paper = (
            -K @ (np.eye(3) + np.outer(f1, f1) + np.outer(f2, f2)) @ phi[i]
            - f1 * (eps[i, 0] + e[i, 0])
            - f2 * (eps[i, 1] + e[i, 1])
        )
        np.testing.assert_allclose(phi_dot[i], paper, rtol=1e-12, atol=1e-12)


angles = st.floats(-np.pi, np.pi, allow_nan=False)
nonzero = st.floats(0.1, 3.0) | st.floats(-3.0, -0.1)


@settings(max_examples=200, deadline=None)
@given(
    w1=angles,
    w2=angles,
    m1=nonzero,
    m2=nonzero,
    k=st.lists(st.floats(0.05, 5.0), min_size=3, max_size=3),
    which=st.sampled_from(["torus", "sphere", "ellipsoid"]),
    pole=st.booleans(),
)
def test_chi_hgh_never_zero(
    w1: float, w2: float, m1: float, m2: float, k: list[float], which: str, pole: bool
) -> None:
    # Worst case for (high_eq_GVF2): x chosen so the first n components (u) vanish exactly; then
    # the last two equal (I + G)(s m2, -s m1) with G the Gram matrix of F1, F2, so their norm is
    # at least |m| > 0. pole puts a sphere/ellipsoid at its singular latitude (F2 = 0).
    surface = {"torus": Torus(), "sphere": Sphere(2.0), "ellipsoid": Ellipsoid(2.0, 1.0, 3.0)}[which]
    omega = np.array([[np.pi / 2 if pole else w1, w2]])
    point = surface.evaluate(omega)
    s = -1.0  # (-1)^3
    kk = np.array(k)
    x = point.f + s * (m2 * point.f1 - m1 * point.f2) / kk
    params = LawParams(k=kk, c=1.0, sensing_radius=R, safe_radius=r, m=(m1, m2))
    out = cgvf(x, omega, omega, surface, params)  # hat = Omega: no coordination term, no neighbours
    np.testing.assert_allclose(out.u, 0.0, atol=1e-9)
    f1, f2 = point.f1[0], point.f2[0]
    gram = np.array([[f1 @ f1, f1 @ f2], [f1 @ f2, f2 @ f2]])
    np.testing.assert_allclose(
        out.omega_rate[0], (np.eye(2) + gram) @ [s * m2, -s * m1], rtol=1e-9, atol=1e-9
    )
    assert np.linalg.norm(out.omega_rate[0]) >= np.hypot(m1, m2) * (1 - 1e-9)


# --- diagnostics: V of eq. (V_1), coordination terms, degeneracy ---------------------------------


def test_lyapunov_by_hand() -> None:
    from cgvf.diagnostics import lyapunov

    params = LawParams(k=[0.6, 0.6, 0.6], c=3.0, sensing_radius=R, safe_radius=r)
    omega = np.array([[0.0, 0.0], [0.5, 0.0]])
    x = Torus().evaluate(omega).f + np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    # 0.6 * 1 / 2 + 3 (0.1^2 + 0.4^2) / 2 + 2 int_0.5^0.6 alpha (each directed pair counted)
    barrier = float(alpha_integral(0.5, R, r))
    want = 0.3 + 1.5 * (0.1**2 + 0.4**2) + 2 * barrier
    assert lyapunov(x, omega, np.array([0.1, 0.0]), Torus(), params) == pytest.approx(want, rel=1e-12)


def test_lyapunov_never_increases_along_the_closed_loop() -> None:
    # with exact target knowledge (e = 0) eq. (dot_V2) gives dV/dt <= 0
    from cgvf.diagnostics import lyapunov
    from cgvf.simulate import generate_initial_state, simulate

    params = LawParams(k=[0.6, 0.6, 0.6], c=3.0, sensing_radius=R, safe_radius=r)
    init = generate_initial_state(8, 3, 5, Torus(), 2.0, 1.0, r)
    result = simulate(Torus(), params, init.x0, init.omega0, 3.0, sample_dt_s=0.05)
    values = np.array(
        [
            lyapunov(x, w, tgt, Torus(), params)
            for x, w, tgt in zip(result.x, result.omega, result.omega_target, strict=True)
        ]
    )
    assert values[-1] < 0.5 * values[0]
    assert np.all(np.diff(values) <= 1e-7 * values[0])


def test_coordination_terms_vanish_only_relative_to_the_estimate() -> None:
    from cgvf.diagnostics import coordination_terms

    omega = np.array([[[1.0, 2.0], [3.0, 4.0]]])  # (T=1, N=2, 2)
    hat = np.array([[[0.5, 2.0], [3.0, 3.0]]])
    eta = np.array([[[1.5, 0.0], [0.0, 2.0]]])
    np.testing.assert_allclose(coordination_terms(omega, hat, eta, 3.0), [[[0.0, 0.0], [0.0, 1.0]]])
    np.testing.assert_allclose(
        coordination_terms(omega[0], hat[0], eta[0], np.array([3.0, 1.0])), [[0, 0], [0, -1]]
    )


def test_degeneracy_warns_near_the_sphere_pole_only() -> None:
    from cgvf.diagnostics import degeneracy, jacobian_singular_values

    sphere = Sphere(2.0)
    # at latitude phi the singular values are 2 and 2 cos(phi)
    np.testing.assert_allclose(jacobian_singular_values(sphere, [[np.pi / 3, 0.4]]), [[2.0, 1.0]], rtol=1e-12)
    # Omega gaps of 1 rad in longitude, but at latitude 89.9 degrees the robots nearly coincide
    omega = np.array([[np.radians(89.9), 0.0], [np.radians(89.9), 1.0], [0.0, 0.0]])
    warning = degeneracy(sphere, omega)
    assert warning is not None
    assert warning.robots.tolist() == [0, 1]
    assert warning.omega_min_distance == pytest.approx(1.0)
    assert warning.physical_min_distance < 0.01
    assert "physical minimum distance" in warning.message
    assert degeneracy(sphere, omega[2:]) is None
    assert degeneracy(Torus(), np.array([[0.0, 0.0], [1.0, 2.0]])) is None
