"""The reference simulator: the whole closed loop of Section III for all robots at once, with exact
neighbour knowledge (``law.all_pairs``), integrated by scipy or by a barrier-safe fixed-step RK4.

State: positions x (N, n) with dx/dt = u (kinetic_F), virtual coordinates Omega (N, 2) with
dOmega/dt from (desired_law), and, when an estimator is configured, the estimates hat (N, 2) of
``cgvf.estimator``. Without an estimator every robot hears the target: hat = Omega*(t).
Every method integrates Omega and hat in the frame moving with Omega* (``_ClosedLoop``), so the
tolerances are relative to the formation's size; the samples written out are absolute.

Barrier safety. alpha blows up at r, so a step that jumps a pair across r would leave the
solution's domain unnoticed (alpha is finite again below r only because of rounding). Two drivers:

- scipy (``method`` = any ``solve_ivp`` method): the OdeSolver is stepped by hand. After every
  accepted step the minimum pair distance is checked (the terminal event "min distance - r - tiny");
  if it fired, or the law raised ``BarrierViolation`` in a trial stage, the step is thrown away and
  the solver restarted from the last good state with a max_step a quarter of the failed one, relaxed
  again after clean steps. The run never continues below r: it raises ``SimulationError`` if the
  step would have to shrink below ``min_step_s``.
- ``"fixed"``: classic RK4 with a step limiter, explained in ``_fixed_driver``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from .diagnostics import omega_min_distance
from .estimator import check_estimator_graph, estimator_rate, target_state
from .law import BarrierViolation, LawOutput, LawParams, cgvf
from .surfaces import Surface
from .types import BoolArray, FloatArray, IntArray

if TYPE_CHECKING:  # scipy is imported where it runs: an agent uses only generate_initial_state
    from scipy.integrate import OdeSolver

ProgressCallback = Callable[[float, dict[str, Any]], None]

_SCIPY_METHODS = ("RK23", "RK45", "DOP853", "Radau", "BDF", "LSODA")


class SimulationError(RuntimeError):
    """The simulation cannot proceed without violating the barrier, or the integrator failed."""


@dataclass(frozen=True)
class EstimatorSetup:
    """The distributed estimator of ``cgvf.estimator`` for robots that do not hear the target.

    pinned : (N,) bool, robots that hear Omega*; adjacency : (N, N) communication graph
    (a_ij > 0: i hears j's estimate); gain : gamma > 0; hat0 : (N, 2) initial estimates [rad],
    ``None`` meaning each robot starts from its own Omega_i(0).
    """

    pinned: BoolArray
    adjacency: FloatArray
    gain: float
    hat0: FloatArray | None = None

    def __post_init__(self) -> None:
        pinned = np.asarray(self.pinned, dtype=bool).reshape(-1)
        object.__setattr__(self, "pinned", pinned)
        if not (np.isfinite(self.gain) and self.gain > 0):
            raise ValueError(f"estimator.gain: must be a finite number > 0, got {self.gain!r}")
        check_estimator_graph(self.adjacency, pinned)
        if self.hat0 is not None:
            hat0 = np.asarray(self.hat0, dtype=float)
            if hat0.shape != (len(pinned), 2) or not np.all(np.isfinite(hat0)):
                raise ValueError(f"estimator.hat0: must be ({len(pinned)}, 2) finite, got shape {hat0.shape}")
            object.__setattr__(self, "hat0", hat0)


@dataclass(frozen=True)
class SimResult:
    """Samples of a run; keys and shapes as in docs/ARCHITECTURE.md "Run directory".

    t (T,) [s]; x (T, N, n) [m]; omega, omega_hat, omega_rate, eta (T, N, 2); omega_target (T, 2);
    u (T, N, n) [m/s]; min_pair_distance (T,) [rad], the minimum Omega-distance over the integrator's
    accepted steps in (t_{k-1}, t_k] and at t_k itself; min_pair_distance_all_time its minimum;
    stats: solver counters (method, rhs_evaluations, steps, barrier_retries, limited_steps).
    """

    t: FloatArray
    robot_ids: IntArray
    x: FloatArray
    omega: FloatArray
    omega_hat: FloatArray
    omega_target: FloatArray
    omega_rate: FloatArray
    eta: FloatArray
    u: FloatArray
    min_pair_distance: FloatArray
    min_pair_distance_all_time: float
    stats: dict[str, Any] = field(default_factory=dict)

    def trajectory_arrays(self) -> dict[str, np.ndarray]:
        """The arrays of ``trajectory.npz``, by key."""
        keys = ("t", "robot_ids", "x", "omega", "omega_hat", "omega_target", "omega_rate", "eta", "u",
                "min_pair_distance")  # fmt: skip
        return {key: getattr(self, key) for key in keys}


class InitialState(NamedTuple):
    """x0 (N, n) [m], omega0 (N, 2) [rad], and the Assumption 2 report line."""

    x0: FloatArray
    omega0: FloatArray
    report: str


class _ClosedLoop:
    """The right-hand side of the closed loop in the frame moving with Omega*.

    State y = [x.ravel(), (Omega - Omega*(t)).ravel(), (hat - Omega*(t)).ravel()?]. The paper's
    closed loop is written in these coordinates (Omega_tilde = Omega - Omega*); integrating them
    makes the solvers' rtol relative to the formation's own size, whereas absolute Omega grows
    without bound with the drift t dOmega*/dt, so rtol of |Omega| becomes noise that the barrier's
    stiffness amplifies in the rate. ``absolute`` turns a state back into absolute coordinates; pair
    distances are the same in both frames.
    """

    def __init__(
        self,
        surface: Surface,
        params: LawParams,
        count: int,
        target_omega0: FloatArray,
        estimator: EstimatorSetup | None,
    ) -> None:
        self.surface, self.params, self.count, self.n = surface, params, count, surface.n
        self.target_omega0 = np.asarray(target_omega0, dtype=float).reshape(2)
        self.rate = target_state(0.0, self.target_omega0, self.n, params.m).omega_rate_rad_s
        self.estimator = estimator
        self.evaluations = 0

    def pack(self, x: FloatArray, omega: FloatArray, hat: FloatArray | None, t: float = 0.0) -> FloatArray:
        """The moving-frame state at time t from absolute x, Omega, hat."""
        target = self.target(t)
        parts = [x.ravel(), (omega - target).ravel()] + (
            [(hat - target).ravel()] if self.estimator is not None and hat is not None else []
        )
        return np.concatenate(parts)

    def unpack(self, y: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray | None]:
        """x, Omega - Omega*, hat - Omega* (moving frame)."""
        split = self.count * self.n
        x = y[:split].reshape(self.count, self.n)
        omega = y[split : split + 2 * self.count].reshape(self.count, 2)
        hat = y[split + 2 * self.count :].reshape(self.count, 2) if self.estimator is not None else None
        return x, omega, hat

    def absolute(self, t: float, y: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray | None]:
        """x, Omega, hat in absolute coordinates at time t."""
        x, omega_rel, hat_rel = self.unpack(y)
        target = self.target(t)
        return x, omega_rel + target, None if hat_rel is None else hat_rel + target

    def target(self, t: float) -> FloatArray:
        return self.target_omega0 + t * self.rate

    def law(self, t: float, y: FloatArray) -> tuple[LawOutput, FloatArray]:
        """The law at state y; returns it and the (absolute) omega_hat it used, (N, 2)."""
        x, omega, hat = self.absolute(t, y)
        used = np.broadcast_to(self.target(t), omega.shape) if hat is None else hat
        return cgvf(x, omega, used, self.surface, self.params), used

    def __call__(self, t: float, y: FloatArray) -> FloatArray:
        self.evaluations += 1
        out, hat = self.law(t, y)
        parts = [out.u.ravel(), (out.omega_rate - self.rate).ravel()]
        if self.estimator is not None:
            est = self.estimator
            rate = estimator_rate(hat, est.pinned, est.adjacency, self.target(t), self.rate, est.gain)
            parts.append((rate - self.rate).ravel())
        return np.concatenate(parts)

    def min_distance(self, y: FloatArray) -> float:
        return omega_min_distance(self.unpack(y)[1])


def _sample_times(duration_s: float, sample_dt_s: float) -> FloatArray:
    count = int(np.floor(duration_s / sample_dt_s + 1e-9))
    times = sample_dt_s * np.arange(count + 1)
    if times[-1] < duration_s - 1e-9 * max(1.0, duration_s):
        times = np.append(times, duration_s)
    times[-1] = min(times[-1], duration_s)
    return times


class _Recorder:
    """Collects the state at each sample and the running minimum pair distance between samples."""

    def __init__(self, samples: FloatArray) -> None:
        self.samples = samples
        self.states: list[FloatArray] = []
        self.min_distance = np.full(len(samples), np.inf)
        self.running = np.inf

    @property
    def next_index(self) -> int:
        return len(self.states)

    def record(self, y: FloatArray, distance: float) -> None:
        self.min_distance[len(self.states)] = min(self.running, distance)
        self.running = np.inf
        self.states.append(np.array(y, copy=True))

    def step_end(self, distance: float) -> None:
        self.running = min(self.running, distance)


def _scipy_driver(
    loop: _ClosedLoop,
    y0: FloatArray,
    recorder: _Recorder,
    solver_class: type[OdeSolver],
    rtol: float,
    atol: float,
    max_step_s: float,
    min_step_s: float,
    progress: Callable[[float, FloatArray], None],
) -> dict[str, Any]:
    samples = recorder.samples
    r = loop.params.safe_radius
    tiny = 1e-9 * r
    duration = float(samples[-1])

    def make(t: float, y: FloatArray, max_step: float, first_step: float | None) -> OdeSolver:
        # scipy's initial-step heuristic probes a trial state, which can lie beyond the barrier;
        # then start with an explicit, smaller first step (which needs only f(t, y))
        while True:
            extra = {} if first_step is None else {"first_step": min(first_step, duration - t)}
            try:
                return solver_class(loop, t, y, duration, max_step=max_step, rtol=rtol, atol=atol, **extra)
            except BarrierViolation:
                first_step = 0.25 * (first_step or min(max_step, float(samples[1] - samples[0])))
                if first_step < min_step_s:
                    raise SimulationError(f"barrier: cannot start the integrator at t = {t:.6g} s") from None

    cap = max_step_s
    solver = make(0.0, y0, cap, None)
    steps, retries, clean = 0, 0, 0
    while recorder.next_index < len(samples):
        t_prev, y_prev = solver.t, solver.y.copy()
        # the step the solver is about to try; LSODA does not expose it, use the last accepted one
        h_try = getattr(solver, "h_abs", None) or solver.step_size or (samples[1] - samples[0])
        violated = False
        try:
            message = solver.step()
        except BarrierViolation:
            violated = True
        else:
            if solver.status == "failed":
                raise SimulationError(
                    f"integrator {solver_class.__name__} failed at t = {t_prev:.6g} s: {message}"
                )
            end_distance = loop.min_distance(solver.y)
            violated = end_distance <= r + tiny
            pending = [ts for ts in samples[recorder.next_index :] if ts <= solver.t]
            interpolated: list[tuple[FloatArray, float]] = []
            if not violated and pending:
                try:
                    # DOP853's interpolant evaluates extra stages, which may lie beyond the barrier
                    dense = solver.dense_output()
                except BarrierViolation:
                    violated = True
                for ts in pending if not violated else []:
                    y_s = solver.y if ts == solver.t else dense(ts)
                    d_s = loop.min_distance(y_s)
                    violated = violated or d_s <= r + tiny
                    interpolated.append((y_s, d_s))
        if violated:
            # reject: restart from the last good state with a much smaller step
            retries += 1
            clean = 0
            failed_h = solver.t - t_prev if solver.t > t_prev else float(h_try)
            cap = 0.25 * min(failed_h, cap)
            if cap < min_step_s:
                raise SimulationError(
                    f"barrier: a pair would reach ||Omega_i - Omega_k|| <= r = {r:g} at t ~ {t_prev:.6g} s "
                    "even with "
                    f"steps of {cap:.3g} s; refusing to continue below r"
                )
            solver = make(t_prev, y_prev, cap, cap)
            continue
        steps += 1
        clean += 1
        for y_s, d_s in interpolated:
            if recorder.samples[recorder.next_index] == solver.t:
                recorder.step_end(end_distance)
            recorder.record(y_s, d_s)
            progress(float(recorder.samples[recorder.next_index - 1]), y_s)
        recorder.step_end(end_distance)
        if clean >= 20 and cap < max_step_s:
            # relax the cap again once the close encounter is over (LSODA ignores this attribute)
            cap = min(max_step_s, 2.0 * cap)
            solver.max_step = cap
            clean = 0
        if solver.status == "finished" and recorder.next_index < len(samples):
            raise SimulationError("integrator finished before the last sample")
    return {"steps": steps, "barrier_retries": retries}


def _rk4(loop: _ClosedLoop, t: float, y: FloatArray, h: float) -> FloatArray:
    k1 = loop(t, y)
    k2 = loop(t + 0.5 * h, y + 0.5 * h * k1)
    k3 = loop(t + 0.5 * h, y + 0.5 * h * k2)
    k4 = loop(t + h, y + h * k3)
    return y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def _gaps_keep_half(loop: _ClosedLoop, y_old: FloatArray, y_new: FloatArray) -> bool:
    """True when no pair's gap s - r shrinks by more than half of itself over the step."""
    r, R = loop.params.safe_radius, loop.params.sensing_radius
    w_old, w_new = loop.unpack(y_old)[1], loop.unpack(y_new)[1]
    if len(w_old) < 2:
        return True
    moved = float(np.max(np.linalg.norm(w_new - w_old, axis=1)))
    # a pair farther apart than R + 2*moved at the start is still beyond R, where alpha = 0,
    # at the end, so only closer pairs can approach the barrier (moved is measured in the moving
    # frame; a pair's separation changes by the same amount in every frame)
    from scipy.spatial import cKDTree

    pairs = cKDTree(w_old).query_pairs(R + 2.0 * moved, output_type="ndarray")
    if len(pairs) == 0:
        return True
    gap_old = np.linalg.norm(w_old[pairs[:, 0]] - w_old[pairs[:, 1]], axis=1) - r
    gap_new = np.linalg.norm(w_new[pairs[:, 0]] - w_new[pairs[:, 1]], axis=1) - r
    return bool(np.all(gap_new >= 0.5 * gap_old))


def _stiffness_rad_s(loop: _ClosedLoop, y: FloatArray, t: float = 0.0) -> float:
    """An upper estimate [1/s] of the closed loop's fastest decay rate at state y.

    Surface part: the eigenvalues of K (I + F1 F1^T + F2 F2^T) of (dynamic_path_4) are at most
    k_max (1 + |F1|^2 + |F2|^2). Coordination part: c_i, plus for the relative coordinate of a pair
    2 (|alpha'(s)| + alpha(s)/s) (radial and tangential stiffness of the repulsion, both robots move).
    """
    x, omega, _ = loop.absolute(t, y)
    params = loop.params
    point = loop.surface.evaluate(omega)
    surface_part = float(np.max(params.k)) * (
        1.0 + np.max(np.einsum("ij,ij->i", point.f1, point.f1) + np.einsum("ij,ij->i", point.f2, point.f2))
    )
    repulsion_part = np.zeros(loop.count)
    if loop.count > 1:
        from scipy.spatial import cKDTree

        pairs = cKDTree(omega).query_pairs(params.sensing_radius, output_type="ndarray")
        if len(pairs):
            s = np.linalg.norm(omega[pairs[:, 0]] - omega[pairs[:, 1]], axis=1)
            R, r = params.sensing_radius, params.safe_radius
            gap = np.maximum(s - r, 1e-300)
            per_pair = 2.0 * (2.0 * (R - s) * (R - r) / gap**3 + (s - R) ** 2 / (gap**2 * s))
            np.add.at(repulsion_part, pairs[:, 0], per_pair)
            np.add.at(repulsion_part, pairs[:, 1], per_pair)
    return surface_part + float(np.max(params.c)) + float(np.max(repulsion_part))


# RK4's stability interval on the negative real axis is about [-2.785, 0]; stay inside with margin
_RK4_STABLE_H_LAMBDA = 2.0


def _fixed_driver(
    loop: _ClosedLoop,
    y0: FloatArray,
    recorder: _Recorder,
    step_s: float,
    min_step_s: float,
    progress: Callable[[float, FloatArray], None],
) -> dict[str, Any]:
    """Classic RK4 at ``step_s`` with a barrier-safe step limiter.

    Two rules shrink a step below ``step_s`` (sub-stepping to the next sample, growing back after):

    1. Stability: h <= 2 / lambda, lambda from ``_stiffness_rad_s``. The barrier's stiffness grows
       like (s - r)^-3, so near r a fixed step would make RK4 oscillate and blow up while
       every gap stayed positive.
    2. Barrier: a step is accepted only if every pair's gap s - r keeps at least half of itself
       (s_new - r >= (s_old - r) / 2) and no RK stage left the domain (``BarrierViolation``);
       otherwise it is halved and retried. Since each accepted step keeps every gap at least half
       of the previous one, a gap that started positive stays positive after any finite number
       of steps: a step can approach the barrier but never jump over it. Where the exact solution
       stays away from r (Lemma 1) the halving terminates; if it would go below ``min_step_s``,
       ``SimulationError`` is raised instead of continuing.
    """
    samples = recorder.samples
    t, y = 0.0, y0
    h_try = step_s
    steps, limited = 0, 0
    while recorder.next_index < len(samples):
        goal = float(samples[recorder.next_index])
        while t < goal:
            h_stable = _RK4_STABLE_H_LAMBDA / _stiffness_rad_s(loop, y, t)
            h = min(h_try, h_stable, goal - t)
            try:
                y_new = _rk4(loop, t, y, h)
                accepted = _gaps_keep_half(loop, y, y_new)
            except BarrierViolation:
                accepted = False
            if not accepted:
                limited += 1
                h_try = 0.5 * h
                if h_try < min_step_s:
                    raise SimulationError(
                        f"barrier: step limiter needs steps below {min_step_s:g} s at t = {t:.6g} s; "
                        "refusing to continue below r"
                    )
                continue
            if h < step_s and h < goal - t:
                limited += 1
            t = goal if h == goal - t else t + h
            y = y_new
            steps += 1
            recorder.step_end(loop.min_distance(y))
            h_try = min(step_s, 2.0 * h_try)
        recorder.record(y, loop.min_distance(y))
        progress(goal, y)
    return {"steps": steps, "limited_steps": limited}


def _solver_class(method: str | type[OdeSolver]) -> type[OdeSolver]:
    import scipy.integrate
    from scipy.integrate import OdeSolver

    if isinstance(method, type) and issubclass(method, OdeSolver):
        return method
    if method in _SCIPY_METHODS:
        cls: type[OdeSolver] = getattr(scipy.integrate, str(method))
        return cls
    raise ValueError(
        f"method: unknown integrator {method!r} (one of {', '.join(_SCIPY_METHODS)}, or 'fixed')"
    )


def simulate(
    surface: Surface,
    params: LawParams,
    x0: FloatArray,
    omega0: FloatArray,
    duration_s: float,
    *,
    target_omega0: FloatArray = (0.0, 0.0),  # type: ignore[assignment]
    sample_dt_s: float = 0.05,
    estimator: EstimatorSetup | None = None,
    method: str | type[OdeSolver] = "RK45",
    fixed_step_s: float = 1e-3,
    rtol: float = 1e-8,
    atol: float = 1e-10,
    max_step_s: float = np.inf,
    min_step_s: float = 1e-10,
    progress: ProgressCallback | None = None,
) -> SimResult:
    """Integrate the closed loop (kinetic_F) + (desired_law) [+ estimator] from t = 0 to ``duration_s``.

    Parameters
    ----------
    surface, params : the surface f and the law's gains and radii.
    x0 : (N, n) initial positions [m]; omega0 : (N, 2) initial virtual coordinates [rad], all
        pairwise distances > r (Assumption 2).
    duration_s : simulated time [s]; sample_dt_s : output sample spacing [s].
    target_omega0 : (2,) Omega*(0) [rad].
    estimator : ``EstimatorSetup`` or None (every robot hears the target exactly).
    method : a ``solve_ivp`` method name or OdeSolver class, or ``"fixed"`` (RK4, ``fixed_step_s``).
    rtol, atol, max_step_s : scipy tolerances and step cap; min_step_s : smallest step the barrier
        logic may use before giving up.
    progress : called as ``progress(t, info)`` at each sample, info holding ``sample``, ``samples``,
        ``min_pair_distance`` (so far), ``rhs_evaluations``.

    Raises
    ------
    ValueError
        For bad shapes or values (the message names the argument), or initial states violating
        Assumption 2.
    SimulationError
        If no step small enough keeps every pair above r.
    """
    count = int(np.shape(x0)[0]) if np.ndim(x0) == 2 else -1
    x0 = np.asarray(x0, dtype=float)
    omega0 = np.asarray(omega0, dtype=float)
    if x0.ndim != 2 or x0.shape[1] != surface.n or not np.all(np.isfinite(x0)):
        raise ValueError(f"x0: must be (N, {surface.n}) finite [m], got shape {x0.shape}")
    if omega0.shape != (count, 2) or not np.all(np.isfinite(omega0)):
        raise ValueError(f"omega0: must be ({count}, 2) finite [rad], got shape {omega0.shape}")
    for name, value in (
        ("duration_s", duration_s),
        ("sample_dt_s", sample_dt_s),
        ("fixed_step_s", fixed_step_s),
    ):
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"{name}: must be a finite number > 0, got {value!r}")
    if estimator is not None and len(estimator.pinned) != count:
        raise ValueError(f"estimator.pinned: has {len(estimator.pinned)} entries for {count} robots")
    start_gap = omega_min_distance(omega0)
    if start_gap <= params.safe_radius:
        raise ValueError(
            f"omega0: Assumption 2 violated, min pairwise Omega distance {start_gap:.6g} "
            f"<= r = {params.safe_radius:g}"
        )
    loop = _ClosedLoop(surface, params, count, np.asarray(target_omega0, dtype=float), estimator)
    hat0 = None
    if estimator is not None:
        hat0 = omega0.copy() if estimator.hat0 is None else estimator.hat0
    y0 = loop.pack(x0, omega0, hat0)
    samples = _sample_times(float(duration_s), float(sample_dt_s))
    recorder = _Recorder(samples)
    recorder.record(y0, start_gap)

    def report(t: float, y: FloatArray) -> None:
        if progress is not None:
            filled = recorder.min_distance[: recorder.next_index]
            x_now, omega_now, _ = loop.absolute(t, y)
            info = {
                "sample": recorder.next_index - 1,
                "samples": len(samples),
                "min_pair_distance": float(np.min(filled)),
                "max_abs_phi": float(np.max(np.abs(x_now - surface.evaluate(omega_now).f))),
                "rhs_evaluations": loop.evaluations,
            }
            progress(t, info)

    if method == "fixed":
        stats = _fixed_driver(loop, y0, recorder, float(fixed_step_s), min_step_s, report)
    else:
        stats = _scipy_driver(
            loop, y0, recorder, _solver_class(method), rtol, atol, max_step_s, min_step_s, report
        )
    method_name = method if isinstance(method, str) else method.__name__
    stats = {"method": method_name, "rhs_evaluations": loop.evaluations, **stats}
    return _assemble(loop, recorder, stats)


def _assemble(loop: _ClosedLoop, recorder: _Recorder, stats: dict[str, Any]) -> SimResult:
    t = recorder.samples
    xs, omegas, hats, rates, etas, us = [], [], [], [], [], []
    for time, y in zip(t, recorder.states, strict=True):
        out, hat = loop.law(float(time), y)
        x, omega, _ = loop.absolute(float(time), y)
        xs.append(x)
        omegas.append(omega)
        hats.append(np.array(hat))
        rates.append(out.omega_rate)
        etas.append(out.eta)
        us.append(out.u)
    target = loop.target_omega0 + t[:, None] * loop.rate
    return SimResult(
        t=t,
        robot_ids=np.arange(loop.count, dtype=np.intp),
        x=np.array(xs),
        omega=np.array(omegas),
        omega_hat=np.array(hats),
        omega_target=target,
        omega_rate=np.array(rates),
        eta=np.array(etas),
        u=np.array(us),
        min_pair_distance=recorder.min_distance,
        min_pair_distance_all_time=float(np.min(recorder.min_distance)),
        stats=stats,
    )


def generate_initial_state(
    count: int,
    n: int,
    seed: int,
    surface: Surface,
    position_spread_m: float,
    omega_spread_rad: float,
    safe_radius: float,
    *,
    omega_center: FloatArray = (0.0, 0.0),  # type: ignore[assignment]
    clearance: float = 0.05,
) -> InitialState:
    """Random initial states satisfying Assumption 2, by rejection sampling (dart throwing).

    Omega_i(0) is uniform in the square omega_center +- omega_spread_rad, accepted only if farther
    than r (1 + clearance) from every Omega accepted before (a grid of cells of that size makes
    each check O(1)); x_i(0) = f(Omega_i(0)) + uniform noise in +- position_spread_m per coordinate.
    The clearance keeps the first steps away from the barrier's stiff edge.

    Raises
    ------
    ValueError
        Naming the argument, for bad values or when the square cannot hold ``count`` robots
        (random packing saturates near 55 % of the area).
    """
    if not isinstance(count, int | np.integer) or count < 1:
        raise ValueError(f"robots.count: must be an integer >= 1, got {count!r}")
    if n != surface.n:
        raise ValueError(f"n: {n} does not match the surface, which lives in R^{surface.n}")
    for name, value in (
        ("robots.position_spread_m", position_spread_m),
        ("robots.omega_spread_rad", omega_spread_rad),
    ):
        if not (np.isfinite(value) and value >= 0):
            raise ValueError(f"{name}: must be a finite number >= 0, got {value!r}")
    if not (np.isfinite(safe_radius) and safe_radius > 0):
        raise ValueError(f"law.safe_radius: must be a finite number > 0, got {safe_radius!r}")
    spacing = safe_radius * (1.0 + clearance)
    side = 2.0 * omega_spread_rad
    # random sequential adsorption jams at ~0.547 of the area (disks of diameter `spacing`,
    # the square grown by one radius on each side)
    if count > 1 and count * np.pi * spacing**2 / 4.0 > 0.5 * (side + spacing) ** 2:
        raise ValueError(
            f"robots.omega_spread_rad: {count} robots with pairwise Omega distance > r = {safe_radius:g} "
            "do not fit "
            f"in +-{omega_spread_rad:g} rad; increase the spread or reduce robots.count"
        )
    rng = np.random.default_rng(seed)
    center = np.asarray(omega_center, dtype=float).reshape(2)
    cells: dict[tuple[int, int], list[int]] = {}
    accepted: list[FloatArray] = []
    attempts, max_attempts = 0, 1000 * count + 10_000
    while len(accepted) < count:
        if attempts >= max_attempts:
            raise ValueError(
                f"robots.omega_spread_rad: placed only {len(accepted)} of {count} robots "
                "with Omega distance > r "
                f"after {attempts} tries; increase the spread"
            )
        batch = center + rng.uniform(-omega_spread_rad, omega_spread_rad, size=(256, 2))
        for candidate in batch:
            attempts += 1
            cx, cy = int(np.floor(candidate[0] / spacing)), int(np.floor(candidate[1] / spacing))
            near = [
                accepted[j]
                for dx in (-1, 0, 1)
                for dy in (-1, 0, 1)
                for j in cells.get((cx + dx, cy + dy), ())
            ]
            if all(np.hypot(*(candidate - other)) > spacing for other in near):
                cells.setdefault((cx, cy), []).append(len(accepted))
                accepted.append(candidate)
                if len(accepted) == count:
                    break
    omega0 = np.array(accepted)
    x0 = surface.evaluate(omega0).f + rng.uniform(-position_spread_m, position_spread_m, size=(count, n))
    if count == 1:
        report = "Assumption 2 holds trivially: a single robot"
    else:
        gap = omega_min_distance(omega0)
        report = f"Assumption 2 holds: min pairwise Omega distance {gap:.3g} > r = {safe_radius:g}"
    return InitialState(x0, omega0, report)
