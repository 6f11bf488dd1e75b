"""Reference simulator benchmark: the paper's case end to end, and the cost of one law evaluation
and one fixed RK4 step for N = 22 ... 20,000, vectorized vs a per-robot Python loop (same math),
measured side by side in one run.

Run: ``python -m bench`` (all benches) or ``python -m bench.bench_sim [--paper-duration S]``.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Sequence
from functools import partial

import numpy as np

from cgvf.law import LawParams, all_pairs, cgvf, target_rate
from cgvf.metrics import compute_metrics
from cgvf.simulate import (
    _ClosedLoop,
    _gaps_keep_half,
    _rk4,
    _stiffness_rad_s,
    generate_initial_state,
    simulate,
)
from cgvf.surfaces import Torus

PAPER = LawParams(k=[0.6, 0.6, 0.6], c=3.0, sensing_radius=0.6, safe_radius=0.4)
SIZES = (22, 200, 2000, 20000)


def loop_law(
    x: np.ndarray, omega: np.ndarray, omega_hat: np.ndarray, surface: Torus, params: LawParams
) -> tuple:
    """The law of eq. (desired_law) written robot by robot, the way a first implementation would:
    each robot evaluates its own f, F1, F2 and scans every other robot for neighbours."""
    count, n = x.shape
    sign = (-1.0) ** n
    m_n1, m_n2 = params.m
    R, r = params.sensing_radius, params.safe_radius
    k = np.broadcast_to(params.k, (n,))
    c = float(params.c)
    u = np.empty_like(x)
    rate = np.empty_like(omega)
    for i in range(count):
        point = surface.evaluate(omega[i])
        f, f1, f2 = point.f[0], point.f1[0], point.f2[0]
        k_phi = k * (x[i] - f)
        u[i] = sign * (m_n2 * f1 - m_n1 * f2) - k_phi
        diff = omega[i] - omega
        distance = np.sqrt(diff[:, 0] ** 2 + diff[:, 1] ** 2)
        eta = np.zeros(2)
        for j in np.flatnonzero(distance < R):
            if j == i:
                continue
            s = distance[j]
            eta += (s - R) ** 2 / (s - r) ** 2 * diff[j] / s
        rate[i, 0] = sign * m_n2 + k_phi @ f1 - c * (omega[i, 0] - omega_hat[i, 0]) + eta[0]
        rate[i, 1] = -sign * m_n1 + k_phi @ f2 - c * (omega[i, 1] - omega_hat[i, 1]) + eta[1]
    return u, rate


def spread_state(count: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A jittered grid of spacing 0.45 rad (> r = 0.4, < R = 0.6): about 4-8 neighbours each."""
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(count)))
    grid = np.stack(np.meshgrid(np.arange(side), np.arange(side)), axis=-1).reshape(-1, 2)[:count] * 0.45
    omega = grid + rng.uniform(-0.02, 0.02, size=grid.shape)
    x = Torus().evaluate(omega).f + rng.normal(scale=0.5, size=(count, 3))
    return x, omega


def best_time(func: Callable[[], object], budget_s: float = 0.3, repeats: int = 3) -> float:
    """Smallest mean time [s] of one call over a few repeats, each at least ``budget_s`` (or one call)."""
    best = np.inf
    for _ in range(repeats):
        calls, start = 0, time.perf_counter()
        while True:
            func()
            calls += 1
            elapsed = time.perf_counter() - start
            if elapsed >= budget_s:
                break
        best = min(best, elapsed / calls)
    return best


def growth_exponent(sizes: Sequence[int], costs: Sequence[float]) -> float:
    """Least-squares slope of log(cost) against log(N)."""
    return float(np.polyfit(np.log(sizes), np.log(costs), 1)[0])


def paper_case(duration_s: float, method: str) -> dict[str, float]:
    surface = Torus()
    init = generate_initial_state(22, 3, 1, surface, 3.0, 2.0, PAPER.safe_radius)
    start = time.perf_counter()
    result = simulate(surface, PAPER, init.x0, init.omega0, duration_s, method=method)
    wall = time.perf_counter() - start
    metrics = compute_metrics(result.t, result.x, result.omega, result.omega_target, result.omega_rate,
                              result.min_pair_distance, surface=surface, sensing_radius=0.6, safe_radius=0.4,
                              rate_target=target_rate(3))  # fmt: skip
    return {"wall_s": wall, "rhs": result.stats["rhs_evaluations"], "steps": result.stats["steps"],
            "max_abs_phi": metrics["surface_convergence"]["max_abs_phi"],
        "max_rate_error": metrics["surface_maneuvering"]["max_rate_error"],
            "centroid_error": metrics["ordering_flexible"]["centroid_error"],
            "min_pair": result.min_pair_distance_all_time}  # fmt: skip


def _fixed_step(loop: _ClosedLoop, y: np.ndarray) -> None:
    """One step of the "fixed" driver: stability bound, RK4, barrier check."""
    h = min(1e-3, 2.0 / _stiffness_rad_s(loop, y))
    _gaps_keep_half(loop, y, _rk4(loop, 0.0, y, h))


def _mean_neighbours(omega: np.ndarray) -> float:
    return len(all_pairs(omega, PAPER.sensing_radius).rows) / len(omega)


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--paper-duration", type=float, default=60.0, help="simulated seconds of the paper's case"
    )
    args = parser.parse_args(argv)

    print(f"== Reference simulator: paper's case (22 robots, torus, rtol 1e-8, {args.paper_duration:g} s)")
    for method in ("RK45", "BDF"):
        paper = paper_case(args.paper_duration, method)
        print(
            f"{method:>5}: wall {paper['wall_s']:.1f} s, {paper['steps']} steps, "
            f"{paper['rhs']} law evaluations "
            f"({1e3 * paper['wall_s'] / paper['rhs']:.2f} ms per evaluation incl. solver), "
            f"max|phi| {paper['max_abs_phi']:.2e}, rate error {paper['max_rate_error']:.2e}, "
            f"centroid error {paper['centroid_error']:.2e}, "
            f"min pair distance {paper['min_pair']:.4f} > r = 0.4"
        )

    print("\n== Cost per law evaluation and per fixed RK4 step (spread Omega, bounded neighbour counts)")
    header = (
        f"{'N':>6} {'nbrs':>5} {'vector eval':>12} {'loop eval':>11} {'ratio':>7} "
        f"{'vector step':>12} {'per robot':>10}"
    )
    print(header)
    surface = Torus()
    vector_evals, loop_evals, steps = [], [], []
    for count in SIZES:
        x, omega = spread_state(count)
        hat = np.zeros_like(omega)
        out = cgvf(x, omega, hat, surface, PAPER)
        u_loop, rate_loop = loop_law(x, omega, hat, surface, PAPER)
        # same math: the two implementations agree before either is timed
        np.testing.assert_allclose(u_loop, out.u, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(rate_loop, out.omega_rate, rtol=1e-10, atol=1e-10)
        neighbours = _mean_neighbours(omega)
        vector = best_time(partial(cgvf, x, omega, hat, surface, PAPER))
        repeats = 1 if count > 2000 else 3
        looped = best_time(partial(loop_law, x, omega, hat, surface, PAPER), budget_s=0.0, repeats=repeats)
        loop = _ClosedLoop(surface, PAPER, count, np.zeros(2), None)
        step = best_time(partial(_fixed_step, loop, loop.pack(x, omega, None)))
        vector_evals.append(vector)
        loop_evals.append(looped)
        steps.append(step)
        print(f"{count:>6} {neighbours:>5.1f} {1e3 * vector:>9.3f} ms {1e3 * looped:>8.1f} ms "
              f"{looped / vector:>6.0f}x "
              f"{1e3 * step:>9.3f} ms {1e6 * step / count:>7.2f} us")  # fmt: skip
    print(
        f"growth exponent (cost ~ N^p): vector eval p = {growth_exponent(SIZES, vector_evals):.2f}, "
        f"vector step p = {growth_exponent(SIZES, steps):.2f}, "
        f"loop eval p = {growth_exponent(SIZES, loop_evals):.2f}"
    )
    print(f"from N = 2000 to 20000: vector eval p = {growth_exponent(SIZES[2:], vector_evals[2:]):.2f}")


if __name__ == "__main__":
    main()
