"""The sampled-data CGVF integrator that every agent runs, pure (no clock, no I/O).

The paper's law (desired_law) assumes every robot knows its neighbours' Omega exactly and
continuously. An agent only knows them through messages that arrive at 20-50 Hz, late,
or not at all (``../shared/NETWORKED-LAW.md`` measures what that does to the law as
written). This module is the design that keeps the barrier's promise -- no pair ever at
Omega-distance <= r -- under those conditions, and still reproduces the paper's objectives.

Design, and why
---------------
1. **The own Omega is integrated continuously**, in sub-steps of ``substep_s`` (20 ms by
   default) between control ticks, not held for a control period (holding it makes the
   period map unstable at 20 Hz, NETWORKED-LAW.md). Each sub-step is *linearly implicit*
   in the robot's own Omega: ``dOmega = h (I - h J)^-1 g`` with ``J`` the 2x2 Jacobian of
   ``-c_i (Omega_i - hat_i) + eta_i`` with respect to Omega_i. The barrier makes the loop
   stiff (about 655 1/s at the paper's converged formation); the implicit treatment of the
   robot's own share of it keeps a 20 ms step stable where explicit Euler would need < 3 ms.

2. **Neighbours are predicted with the common drift, not held and not extrapolated with
   their own rate**: ``P_k(t) = Omega_k(t_sent) + (t - t_sent) dOmega*/dt``. Holding is wrong
   by |dOmega*/dt| * age (0.07 rad at 20 Hz, a third of the band (r, R)). Extrapolating with
   the neighbour's own reported rate feeds back the derivative of a delayed state: near the
   formation the pair's gap obeys d' = -a d(t) - a [d(t-tau) + tau d'(t-tau)] with a of the
   order of the barrier stiffness, a neutral delay equation that is unstable once a*tau > 1
   (a few milliseconds here). The drift is known to everyone and exact at the formation.

3. **Each robot's speed relative to the drift is bounded by its gap** (the safety rule):
   ``|dOmega_i/dt - dOmega*/dt| <= min(max_relative_speed, gap_rate * (dhat_i - r))`` where
   ``dhat_i`` is the smallest *predicted* distance to any robot it hears (within R or not).
   Why this is safe whatever the delay: if every robot obeys it, two robots close their gap
   g = d - r at most at 2 * gap_rate * g' where g' is a believed gap; while the information
   used is at most tau_max old, the believed gap exceeds the true one by at most the distance
   the neighbour travelled, ``gap_rate * tau_max * g``-ish, so g' <= g (1 + gap_rate*tau_max)
   / (1 - gap_rate*tau_max) and ``g(t) >= g(0) exp(-L t)`` with a finite L while
   ``gap_rate * tau_max < 1``. A gap that can only decay exponentially never reaches 0: no pair
   reaches r. Discretely, one sub-step moves a robot by at most ``h * gap_rate * g``, so two
   robots shrink a gap by at most a factor (1 - 2 h gap_rate) per step, positive for
   h * gap_rate < 1/2 (checked in ``SafetyConfig``). The bound is what the tests prove on the
   real processes, with delay and loss.

   A neighbour is kept, with that growing uncertainty, however long it is silent: one never
   heard is known from the scenario (``unheard_view``: its initial Omega moving with the drift,
   the floor promise, since t = 0), one silent for long is known from its last message. Only
   the caller forgets a neighbour, when its liveliness token is lost. A robot that starts
   acting late or comes back after being forgotten enters at a point the others already avoid
   (``join_point``). ``docs/NETWORKED.md`` has the proof of each case.

   What it does not cover, stated: a neighbour that does not run this rule (a different
   implementation) is not bounded; a robot forgotten (token lost) while its process still runs
   (a partition of the liveliness, not of the data) is not avoided until it is heard again.

4. The bound is inactive in free space (the gap is large) and near the formation (relative
   speeds there are small), so the paper's law is what runs almost all the time; it acts in
   the first second, where the law moves Omega at up to ~50 rad/s. ``cgvf.metrics`` on a run
   tells whether the objectives are met with it, and ``cgvf sim`` runs the exact law to
   compare against.

The integrator is vectorized over robots: an agent process calls it with one row; the
networked simulator (``lab.netsim``) with all N rows, each row with its own stale view
of the others (``Pairs`` whose ``others`` differ per receiver).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial
from types import ModuleType
from typing import TYPE_CHECKING, NamedTuple

from . import compiled
from .law import LawOutput, LawParams, OneRobotLaw, Pairs, cgvf, target_rate, target_rate_floats
from .lazy import numpy_on_first_use
from .surfaces import PointFloats, Surface, SurfacePoint, evaluate_point
from .types import BoolArray, FloatArray, IntArray

if TYPE_CHECKING:
    import numpy as np
else:
    np = numpy_on_first_use(globals())

BARRIER_FLOOR = 0.01
"""Fraction of (R - r) above r at which the law is evaluated for a neighbour predicted closer."""


def _load_core() -> ModuleType | None:
    """The compiled float path of ``advance_one`` (``cgvf/_core.c``), or None for the Python one
    (``CGVF_CORE``, cgvf.compiled)."""
    return compiled.load("cgvf._core")


_CORE = _load_core()


def core_name() -> str:
    """Which float path ``advance_one`` runs: "c" (``cgvf/_core.c``) or "python"."""
    return "python" if _CORE is None else "c"


@dataclass(frozen=True)
class SafetyConfig:
    """Tuning of the sampled-data integrator (see the module docstring).

    Parameters
    ----------
    substep_s : inner integration step [s].
    gap_rate : the safety rule's gain [1/s]: speed relative to the drift <= gap_rate * gap.
    max_relative_speed : ceiling of the speed relative to the drift [rad/s], for every robot.
    promise_window_s : how long a speed promise binds its sender (the neighbour timeout) [s].
        Information older than that bounds the sender's deviation by its promise for the
        window and by ``max_relative_speed`` beyond it; the law ignores it (N_i(t) drops it),
        the safety rule keeps it until the caller forgets the neighbour.
    promise_floor : the smallest speed promise [rad/s]. Small is good: a neighbour's uncertainty
        grows at least at this rate with its message's age, and a dense formation whose gaps are
        smaller than the uncertainty can only move rigidly with the drift (jammed).
    """

    substep_s: float = 0.02
    gap_rate: float = 10.0
    max_relative_speed: float = 20.0
    promise_window_s: float = 0.5
    promise_floor: float = 0.05

    def __post_init__(self) -> None:
        if not (0 < self.substep_s <= 0.05):
            raise ValueError(f"substep_s: must be in (0, 0.05] s, got {self.substep_s}")
        if self.gap_rate <= 0 or self.max_relative_speed <= 0:
            raise ValueError("gap_rate and max_relative_speed must be > 0")
        if self.substep_s * self.gap_rate >= 0.5:
            raise ValueError(
                f"substep_s * gap_rate must be < 0.5 for a discrete step to keep gaps positive, "
                f"got {self.substep_s * self.gap_rate:g}"
            )
        if not self.promise_window_s > 0:
            raise ValueError(f"promise_window_s: must be > 0, got {self.promise_window_s}")


@dataclass(frozen=True)
class NeighbourView:
    """What each robot last heard of the others: directed pairs with send times.

    rows : (P,) index of the receiving robot; omega_sent : (P, 2) the neighbour's Omega at
    its send time; t_sent : (P,) that send time [s, swarm time]; ids : (P,) neighbour ids;
    speed_bound : (P,) the speed relative to the drift the neighbour promised not to exceed
    while this message is younger than the neighbour timeout [rad/s] (``SpeedPromises``);
    speed_bound_before : (P,) the promise of its previous message, which bounds its motion in
    the moments before this one was sent (default: ``speed_bound``);
    clock_error_s : (P,) how far ``t_sent``, on the receiver's clock, may be from the true send
    time (the clocks' offset bound, ``swarm.clock_sync``) [s] (default: 0, one clock).
    """

    rows: IntArray
    omega_sent: FloatArray
    t_sent: FloatArray
    ids: IntArray
    speed_bound: FloatArray
    speed_bound_before: FloatArray | None = None
    clock_error_s: FloatArray | None = None

    def __post_init__(self) -> None:
        if self.speed_bound_before is None:
            object.__setattr__(self, "speed_bound_before", self.speed_bound)
        if self.clock_error_s is None:
            object.__setattr__(self, "clock_error_s", np.zeros(len(self.t_sent)))

    @staticmethod
    def empty() -> NeighbourView:
        z = np.zeros(0, dtype=np.intp)
        return NeighbourView(z, np.zeros((0, 2)), np.zeros(0), z, np.zeros(0))

    def subset(self, keep: BoolArray) -> NeighbourView:
        assert self.speed_bound_before is not None and self.clock_error_s is not None
        return NeighbourView(
            self.rows[keep],
            self.omega_sent[keep],
            self.t_sent[keep],
            self.ids[keep],
            self.speed_bound[keep],
            self.speed_bound_before[keep],
            self.clock_error_s[keep],
        )

    def predicted(self, t: float, drift: FloatArray) -> FloatArray:
        """P_k(t) = Omega_k(t_sent) + (t - t_sent) * drift, shape (P, 2).

        Also for t < t_sent: an agent integrating from its previous tick to now uses messages
        sent in between, and must move them *back* along the drift to the sub-step's time.
        (Clipping the age at 0 instead puts every fresh neighbour 20 ms ahead of where it was,
        a bias along the drift that pushed a whole formation 0.6 rad ahead of its target.)
        """
        return self.omega_sent + (t - self.t_sent)[:, None] * drift

    def uncertainty(
        self, t: float, window_s: float, max_speed: float, drift_speed_rad_s: float = 0.0
    ) -> FloatArray:
        """How far each neighbour can be from its prediction at t [rad], (P,).

        After t_sent: its promise for the window, ``max_speed`` beyond. Before t_sent (a message
        newer than the sub-step): what it had promised before, ``speed_bound_before``. With a
        clock error e the true age lies within e of ``t - t_sent``: the ball is the larger of the
        two ends' (the function is V-shaped in the age) plus ``drift_speed_rad_s * e``, the error
        of predicting along the drift over the wrong age (``drift_speed_rad_s`` = |dOmega*/dt|)."""
        assert self.speed_bound_before is not None and self.clock_error_s is not None

        def ball(age: FloatArray) -> FloatArray:
            ahead = self.speed_bound * np.minimum(age, window_s) + max_speed * np.maximum(age - window_s, 0.0)
            return np.where(age >= 0.0, ahead, self.speed_bound_before * -age)

        age = t - self.t_sent
        error = self.clock_error_s
        if not np.any(error):
            return ball(age)
        return np.maximum(ball(age - error), ball(age + error)) + drift_speed_rad_s * error


@dataclass(frozen=True)
class StepResult:
    """State after ``advance``: x (M, n), omega (M, 2), the law at the end (LawOutput); the
    smallest lower bound on the true distance to any heard robot over the sub-steps (M,)
    (predicted distance minus max_relative_speed * age); the number of sub-steps and how many
    of them the safety rule limited (M,)."""

    x: FloatArray
    omega: FloatArray
    law: LawOutput
    min_distance_bound: FloatArray
    substeps: int
    limited: IntArray


def _own_jacobian(
    omega: FloatArray, pairs: Pairs, c: FloatArray, sensing_radius: float, safe_radius: float
) -> FloatArray:
    """d/dOmega_i of (-c_i (Omega_i - hat_i) + eta_i), shape (M, 2, 2).

    With d = Omega_i - P_k, s = |d|, beta(s) = alpha(s)/s: d(beta d)/dd = beta I +
    beta'(s) d d^T / s, beta' = alpha'/s - alpha/s^2 (eqs. exam_poten_func, derivative_poten_func).
    """
    m = len(omega)
    jac = np.zeros((m, 2, 2))
    jac[:, 0, 0] = -c
    jac[:, 1, 1] = -c
    if len(pairs.rows) == 0:
        return jac
    diff = omega[pairs.rows] - pairs.others
    s = np.sqrt(np.einsum("ij,ij->i", diff, diff))
    R, r = sensing_radius, safe_radius
    active = s < R
    s, diff, rows = s[active], diff[active], pairs.rows[active]
    a = (s - R) ** 2 / (s - r) ** 2
    da = 2.0 * (s - R) * (R - r) / (s - r) ** 3
    beta = a / s
    dbeta = da / s - a / s**2
    block = beta[:, None, None] * np.eye(2) + (dbeta / s)[:, None, None] * np.einsum("pi,pj->pij", diff, diff)
    np.add.at(jac, rows, block)
    return jac


@dataclass(frozen=True)
class _Constraints:
    """The safety rule as constraints on each robot's velocity v relative to the drift.

    For every heard neighbour p of robot ``rows[p]``: its believed direction e_p (unit, from the
    neighbour's prediction to the robot), the bound eps_p on the error of that direction, and
    the allowed closing speed B_p = gap_rate * max(gap lower bound, 0). A velocity v is safe when

        -v . e_p + |v| eps_p <= B_p      for every p,   and   |v| <= max_relative_speed.

    The left side bounds the robot's share of the pair's true closing speed (the direction may be
    off by eps_p because the neighbour is only known within ``uncertainty`` of its prediction).
    v = 0 always satisfies them, and scaling v down keeps a satisfied constraint satisfied.
    """

    rows: IntArray
    direction: FloatArray
    direction_error: FloatArray
    closing_allowed: FloatArray

    @staticmethod
    def none() -> _Constraints:
        z = np.zeros(0, dtype=np.intp)
        return _Constraints(z, np.zeros((0, 2)), np.zeros(0), np.zeros(0))

    @staticmethod
    def build(
        rows: IntArray,
        diff: FloatArray,
        distance: FloatArray,
        uncertainty: FloatArray,
        gap_bound: FloatArray,
        safety: SafetyConfig,
    ) -> _Constraints:
        safe_distance = np.maximum(distance, 1e-12)
        direction = diff / safe_distance[:, None]
        # sin of the largest angle between the believed and the true direction; when the
        # uncertainty ball contains the robot, the direction is unknown: error 2 (any direction)
        ratio = uncertainty / safe_distance
        direction_error = np.where(ratio < 1.0, 2.0 * ratio, 2.0)
        closing_allowed = safety.gap_rate * np.maximum(gap_bound, 0.0)
        return _Constraints(rows, direction, direction_error, closing_allowed)

    def filter(
        self, velocity: FloatArray, max_speed: FloatArray, passes: int = 3
    ) -> tuple[FloatArray, BoolArray]:
        """The safe velocity closest (approximately) to the desired one, per robot.

        A few passes project out the worst violated constraint's excess along its direction
        (sliding past a neighbour stays allowed); whatever still violates is then scaled down,
        which is always feasible because v = 0 is.
        """
        v = np.array(velocity, dtype=float)
        count = len(v)
        speed = np.linalg.norm(v, axis=1)
        limited = speed > max_speed
        v[limited] *= (max_speed[limited] / speed[limited])[:, None]
        if len(self.rows) == 0:
            return v, limited
        for _ in range(passes):
            excess = self._excess(v)
            worst = np.full(count, 0.0)
            np.maximum.at(worst, self.rows, excess)
            if not np.any(worst > 0):
                return v, limited
            pick = (excess > 0) & (excess >= worst[self.rows])
            rows = self.rows[pick]
            # remove the excess along the approach direction -e (moves v away from the neighbour)
            v[rows] += excess[pick, None] * self.direction[pick]
            limited[rows] = True
        approach = (
            -np.einsum("ij,ij->i", v[self.rows], self.direction)
            + np.linalg.norm(v[self.rows], axis=1) * self.direction_error
        )
        with np.errstate(divide="ignore", invalid="ignore"):
            factor = np.where(approach > self.closing_allowed, self.closing_allowed / approach, 1.0)
        scale = np.ones(count)
        np.minimum.at(scale, self.rows, factor)
        scale = np.clip(scale, 0.0, 1.0)
        limited |= scale < 1.0
        speed = np.linalg.norm(v, axis=1)
        over = speed > max_speed
        scale[over] = np.minimum(scale[over], max_speed[over] / speed[over])
        return v * scale[:, None], limited

    def _excess(self, v: FloatArray) -> FloatArray:
        vr = v[self.rows]
        approach = (
            -np.einsum("ij,ij->i", vr, self.direction) + np.linalg.norm(vr, axis=1) * self.direction_error
        )
        return approach - self.closing_allowed


def _believed_pairs(
    omega: FloatArray,
    view: NeighbourView,
    t: float,
    drift: FloatArray,
    safety: SafetyConfig,
    params: LawParams,
) -> tuple[Pairs, FloatArray, _Constraints]:
    """Pairs within R from the predicted neighbours, a lower bound on each robot's true
    distance to its nearest heard robot, and the safety rule's constraints.

    A stale prediction can put a neighbour at or inside r although the true pair is outside:
    the law is undefined there, so for the law (only) such a neighbour is pushed out radially
    to r + BARRIER_FLOOR * (R - r). The safety rule still sees the unclipped distance and
    freezes the robot's relative motion until fresher information arrives.
    """
    m = len(omega)
    if len(view.rows) == 0:
        empty = np.zeros(0, dtype=np.intp)
        return Pairs(empty, np.zeros((0, 2)), empty), np.full(m, np.inf), _Constraints.none()
    others = view.predicted(t, drift)
    diff = omega[view.rows] - others
    s = np.sqrt(np.einsum("ij,ij->i", diff, diff))
    # the neighbour is within max_relative_speed * age of its prediction: a lower bound on the
    # true distance, so the safety rule never acts on an optimistic gap
    age = np.abs(t - view.t_sent)
    window = safety.promise_window_s
    uncertainty = view.uncertainty(t, window, safety.max_relative_speed, float(np.hypot(*drift)))
    bound = s - uncertainty
    nearest = np.full(m, np.inf)
    np.minimum.at(nearest, view.rows, bound)
    R, r = params.sensing_radius, params.safe_radius
    constraints = _Constraints.build(view.rows, diff, s, uncertainty, bound - r, safety)
    within = (s < R) & (age <= window)  # N_i(t): neighbours heard within the timeout
    floor = r + BARRIER_FLOOR * (R - r)
    close = within & (s < floor)
    if np.any(close):
        others = others.copy()
        direction = np.where(s[close, None] > 0, diff[close] / np.maximum(s[close, None], 1e-300), [1.0, 0.0])
        others[close] = omega[view.rows[close]] - direction * floor
    return Pairs(view.rows[within], others[within], view.ids[within]), nearest, constraints


def _relevant(
    view: NeighbourView,
    omega: FloatArray,
    t0_s: float,
    t1_s: float,
    drift: FloatArray,
    cap: FloatArray,
    safety: SafetyConfig,
    params: LawParams,
) -> NeighbourView:
    """The part of the view that can matter over [t0, t1]: the neighbours that may come within R
    (the law) or whose safety constraint may bind. A constraint -v.e + |v| eps <= B cannot bind
    while B >= 3 |v| (eps <= 2), and |v| <= cap; over the interval the robot moves at most
    cap * span and the neighbour's uncertainty grows to its value at t1. Everything else is
    dropped for this interval only, which keeps a tick's cost independent of the swarm's size."""
    if len(view.rows) == 0:
        return view
    span = t1_s - t0_s
    diff = omega[view.rows] - view.predicted(t0_s, drift)
    s = np.sqrt(np.einsum("ij,ij->i", diff, diff))
    window = safety.promise_window_s
    drift_speed = float(np.hypot(*drift))
    unc1 = np.maximum(
        view.uncertainty(t0_s, window, safety.max_relative_speed, drift_speed),
        view.uncertainty(t1_s, window, safety.max_relative_speed, drift_speed),
    )
    reach = cap[view.rows] * span
    near = s < params.sensing_radius + reach + unc1
    binding = s - unc1 - reach - params.safe_radius < 3.0 * cap[view.rows] / safety.gap_rate + 2.0 * reach
    keep = near | binding
    if np.all(keep):
        return view
    return view.subset(keep)


Neighbour = tuple[float, float, float, float, float, float]
"""One neighbour as the float path takes it: (omega_sent w1, w2 [rad], t_sent [s], speed_bound,
speed_bound_before [rad/s], clock_error_s [s]), the fields of one ``NeighbourView`` row."""


def _ball_one(
    age: float, bound: float, bound_before: float, error: float, window: float, vmax: float,
    drift_speed: float,
) -> float:
    """``NeighbourView.uncertainty`` of one neighbour at ``age`` [s], in floats [rad]: age >= 0:
    bound * min(age, window) + vmax * max(age - window, 0); else bound_before * -age; with a clock
    error e the larger of the two ends' (age -/+ e) plus drift_speed * e. One function for the three
    places ``advance_one`` needs it (the relevance filter at both ends of the tick, each sub-step)."""
    if not error:
        if age >= 0.0:
            return bound * age if age <= window else bound * window + vmax * (age - window)
        return bound_before * -age
    early, late = age - error, age + error
    if early >= 0.0:
        worst = bound * early if early <= window else bound * window + vmax * (early - window)
    else:
        worst = bound_before * -early
    if late >= 0.0:
        other = bound * late if late <= window else bound * window + vmax * (late - window)
    else:
        other = bound_before * -late
    return (worst if worst > other else other) + drift_speed * error


def _relevant_one(
    everyone: list[Neighbour], wx: float, wy: float, t0_s: float, t1_s: float, dx: float, dy: float,
    cap: float, safety: SafetyConfig, R: float, r: float,
) -> list[Neighbour]:
    """``_relevant`` for one robot at (wx, wy) with drift (dx, dy), in floats: the neighbours that
    may come within R or whose constraint may bind over [t0, t1]. One is relevant iff
    s < max(near_limit, binding_limit) + unc1. With a = max(|age at t0|, |age at t1|) + clock_error,
    B the larger of its two promises and W the promise window, a ball is at most
    B a + max_relative_speed max(a - W, 0) + drift_speed clock_error (``_ball_one``: each end of
    the clock error is within a of the stamp, and the ceiling speed applies only beyond W), so a
    neighbour beyond that bound is passed over without its two balls: the same set, fewer calls
    (100 robots: 99 known, a few near)."""
    window = safety.promise_window_s
    vmax, kappa = safety.max_relative_speed, safety.gap_rate
    drift_speed = math.hypot(dx, dy)
    ball, sqrt = _ball_one, math.sqrt
    span = max(t1_s - t0_s, 0.0)
    reach = cap * span
    near_limit = R + reach
    binding_limit = 3.0 * cap / kappa + 2.0 * reach + reach + r
    limit = near_limit if near_limit > binding_limit else binding_limit
    relevant: list[Neighbour] = []
    keep = relevant.append
    for item in everyone:
        ox, oy, t_sent, bound, bound_before, clock_error = item
        age = t0_s - t_sent
        ex, ey = wx - (ox + age * dx), wy - (oy + age * dy)
        s2 = ex * ex + ey * ey
        late = t1_s - t_sent
        age_abs, late_abs = (age if age >= 0.0 else -age), (late if late >= 0.0 else -late)
        oldest = (age_abs if age_abs > late_abs else late_abs) + clock_error
        far = limit + (bound if bound > bound_before else bound_before) * oldest + drift_speed * clock_error
        if oldest > window:
            far += vmax * (oldest - window)
        if s2 >= far * far:
            continue
        s = sqrt(s2)
        unc0 = ball(age, bound, bound_before, clock_error, window, vmax, drift_speed)
        unc1 = ball(late, bound, bound_before, clock_error, window, vmax, drift_speed)
        if unc0 > unc1:
            unc1 = unc0
        if s < near_limit + unc1 or s - unc1 < binding_limit:
            keep(item)
    return relevant


def one_robot_gains(params: LawParams, n: int) -> tuple[list[float], float]:
    """(k_1..k_n, c) of one robot's row of ``params``, as floats (``advance_one``'s ``gains``)."""
    k = np.broadcast_to(np.asarray(params.k, dtype=float).reshape(-1), (n,)).tolist()
    return k, float(np.asarray(params.c, dtype=float).reshape(-1)[0])


def _advance_one(
    t0_s: float,
    t1_s: float,
    x: FloatArray,
    omega: FloatArray,
    omega_hat: FloatArray,
    omega_hat_rate: FloatArray,
    view: NeighbourView,
    surface: Surface,
    params: LawParams,
    safety: SafetyConfig,
    x_velocity: FloatArray | None,
    cap: float,
    final_law: bool = True,
) -> StepResult:
    """``advance_one`` on a ``NeighbourView`` (what ``advance`` does for M = 1)."""
    assert view.speed_bound_before is not None and view.clock_error_s is not None
    neighbours = list(
        zip(
            view.omega_sent[:, 0].tolist(),
            view.omega_sent[:, 1].tolist(),
            view.t_sent.tolist(),
            view.speed_bound.tolist(),
            view.speed_bound_before.tolist(),
            view.clock_error_s.tolist(),
            strict=True,
        )
    )
    return advance_one(
        t0_s, t1_s, x, omega, omega_hat, omega_hat_rate, neighbours, surface, params, safety, x_velocity,
        cap, final_law,
    )  # fmt: skip


class LawFloats(NamedTuple):
    """One robot's ``LawOutput`` in floats: u and phi (n values), omega_rate, eta and coordination
    (two), and the surface point the law was evaluated at (f, F1, F2)."""

    u: tuple[float, ...]
    omega_rate: tuple[float, float]
    phi: tuple[float, ...]
    eta: tuple[float, float]
    coordination: tuple[float, float]
    point: PointFloats


class StepFloats(NamedTuple):
    """One robot's ``StepResult`` in floats: x (n), omega (2), the law, the smallest lower bound on
    the distance to any robot heard, the sub-steps and whether the safety rule limited one (0/1)."""

    x: tuple[float, ...]
    omega: tuple[float, float]
    law: LawFloats
    min_distance_bound: float
    substeps: int
    limited: int


def _flat(a: FloatArray | Sequence[float]) -> tuple[float, ...]:
    return tuple(np.asarray(a, dtype=float).reshape(-1).tolist())


def advance_one(
    t0_s: float,
    t1_s: float,
    x: FloatArray,
    omega: FloatArray,
    omega_hat: FloatArray,
    omega_hat_rate: FloatArray,
    neighbours: list[Neighbour],
    surface: Surface,
    params: LawParams,
    safety: SafetyConfig,
    x_velocity: FloatArray | None,
    cap: float,
    final_law: bool = True,
    gains: tuple[list[float], float] | None = None,
) -> StepResult:
    """``advance`` for one robot: ``advance_one_floats`` on rows given as arrays (any shape of
    one row), its result as the arrays of a ``StepResult``."""
    step = advance_one_floats(
        t0_s, t1_s, _flat(x), _flat(omega), _flat(omega_hat), _flat(omega_hat_rate), neighbours, surface,
        params, safety, None if x_velocity is None else _flat(x_velocity), cap, final_law, gains,
    )  # fmt: skip
    return _step_result(step)


def advance_one_floats(
    t0_s: float,
    t1_s: float,
    x: Sequence[float],
    omega: Sequence[float],
    omega_hat: Sequence[float],
    omega_hat_rate: Sequence[float],
    neighbours: list[Neighbour],
    surface: Surface,
    params: LawParams,
    safety: SafetyConfig,
    x_velocity: Sequence[float] | None,
    cap: float,
    final_law: bool = True,
    gains: tuple[list[float], float] | None = None,
) -> StepFloats:
    """``advance`` for one robot in floats, what every agent process runs 50 times a second.

    The same steps as the vectorized path (the tests hold the two to the same result over
    random states), in plain floats throughout: which neighbours are relevant, their
    predictions and uncertainty, the safety constraints, the 2x2 own Jacobian and its solve,
    the law (desired_law) with its repulsion (de_eta), the surface at one point
    (``evaluate_point``) and the phi step. For one robot and a handful of neighbours numpy's
    per-call overhead costs more than the arithmetic, and most of all on a busy machine, where
    each tick starts on cold caches: no array is built. Run by ``cgvf/_core.c`` where it is built
    (``core_name``), by the Python below otherwise; the two agree to the last bit in the tests.

    ``x``, ``omega``, ``omega_hat``, ``omega_hat_rate`` and ``x_velocity`` are the robot's rows
    as float sequences; ``neighbours`` the rows of the view as ``Neighbour`` tuples; ``cap`` the
    speed cap (already at most ``safety.max_relative_speed``); ``gains``
    ``one_robot_gains(params, n)`` when the caller keeps them; the rest as in ``advance``.
    """
    n = surface.n
    sign = (-1.0) ** n
    m_n1, m_n2 = params.m
    dx, dy = sign * m_n2, -sign * m_n1  # target_rate, eq. (dynamic_virtual_target)
    k, c = one_robot_gains(params, n) if gains is None else gains
    R, r = params.sensing_radius, params.safe_radius
    floor = r + BARRIER_FLOOR * (R - r)
    window = safety.promise_window_s
    vmax, kappa = safety.max_relative_speed, safety.gap_rate
    span = max(t1_s - t0_s, 0.0)
    steps = max(1, math.ceil(span / safety.substep_s - 1e-9))
    h = span / steps
    wx, wy = omega
    x_row = list(x)
    hat0x, hat0y = omega_hat
    hat_rate_x, hat_rate_y = omega_hat_rate
    vel = None if x_velocity is None else list(x_velocity)
    core = _CORE
    if core is not None and n <= core.MAX_N:
        evaluate = getattr(surface, "evaluate_one", None) or partial(evaluate_point, surface)
        x_out, omega_out, law_out, min_seen, steps, limited = core.advance(
            t0_s, t1_s, x_row, wx, wy, hat0x, hat0y, hat_rate_x, hat_rate_y, vel,
            neighbours if type(neighbours) is list else list(neighbours), evaluate, sign, m_n1, m_n2, k, c,
            R, r, floor, window, vmax, kappa, safety.substep_s, cap, final_law,
        )  # fmt: skip
        return StepFloats(x_out, omega_out, LawFloats(*law_out), min_seen, steps, limited)
    everyone = neighbours
    drift_speed = math.hypot(dx, dy)
    neighbours = _relevant_one(everyone, wx, wy, t0_s, t1_s, dx, dy, cap, safety, R, r)
    ball, sqrt = _ball_one, math.sqrt  # locals: looked up per neighbour, several times a tick

    def believe(
        t: float, wx: float, wy: float, heard: list[Neighbour]
    ) -> tuple[list[tuple[float, float, float]], float, list[tuple[float, ...]], float, float, float]:
        """``_believed_pairs`` and ``_own_jacobian``: the law's pairs as (ex, ey, distance), the
        nearest lower bound, the constraints, and the own Jacobian (j11, j12, j22)."""
        law_pairs: list[tuple[float, float, float]] = []
        constraints: list[tuple[float, ...]] = []
        nearest = math.inf
        j11 = j22 = -c
        j12 = 0.0
        for ox, oy, t_sent, bound, bound_before, clock_error in heard:
            age = t - t_sent  # negative for a message newer than the sub-step: move it back
            px, py = ox + age * dx, oy + age * dy
            ex, ey = wx - px, wy - py
            dist = sqrt(ex * ex + ey * ey)
            uncertainty = ball(age, bound, bound_before, clock_error, window, vmax, drift_speed)
            lower = dist - uncertainty
            if lower < nearest:
                nearest = lower
            safe = dist if dist > 1e-12 else 1e-12
            ratio = uncertainty / safe
            constraints.append(
                (
                    ex / safe,
                    ey / safe,
                    2.0 * ratio if ratio < 1.0 else 2.0,
                    kappa * (lower - r if lower > r else 0.0),
                )
            )
            if dist < R and -window <= age <= window:
                if dist < floor:  # the law is undefined at <= r: evaluate it just outside
                    ux, uy = (ex / dist, ey / dist) if dist > 0 else (1.0, 0.0)
                    px, py = wx - ux * floor, wy - uy * floor
                    ex, ey = wx - px, wy - py
                    dist = sqrt(ex * ex + ey * ey)
                law_pairs.append((ex, ey, dist))
                a = (dist - R) ** 2 / (dist - r) ** 2
                da = 2.0 * (dist - R) * (R - r) / (dist - r) ** 3
                beta = a / dist
                dbeta_s = (da / dist - a / dist**2) / dist
                j11 += beta + dbeta_s * (ex * ex)
                j12 += dbeta_s * (ex * ey)
                j22 += beta + dbeta_s * (ey * ey)
        return law_pairs, nearest, constraints, j11, j12, j22

    def law_at(
        wx: float,
        wy: float,
        hx: float,
        hy: float,
        point: PointFloats,
        law_pairs: list[tuple[float, float, float]],
    ) -> tuple[list[float], float, float, list[float], float, float, float, float]:
        """(desired_law) for this robot: u, dOmega/dt, phi, eta and the coordination term."""
        f, f1, f2 = point
        phi = [x_row[j] - f[j] for j in range(n)]
        k_phi = [k[j] * phi[j] for j in range(n)]
        u = [sign * (m_n2 * f1[j] - m_n1 * f2[j]) - k_phi[j] for j in range(n)]
        eta_x = eta_y = 0.0
        for ex, ey, dist in law_pairs:  # (de_eta): alpha(s)/s written out, as in ``repulsion``
            weight = (dist - R) ** 2 / ((dist - r) ** 2 * dist)
            eta_x += ex * weight
            eta_y += ey * weight
        coordination_x = -c * (wx - hx) + eta_x
        coordination_y = -c * (wy - hy) + eta_y
        convergence_x = convergence_y = 0.0
        for j in range(n):
            convergence_x += k_phi[j] * f1[j]
            convergence_y += k_phi[j] * f2[j]
        rate_x = dx + convergence_x + coordination_x
        rate_y = dy + convergence_y + coordination_y
        return u, rate_x, rate_y, phi, eta_x, eta_y, coordination_x, coordination_y

    min_seen = math.inf
    limited = 0
    point: PointFloats | None = None
    law = None
    t = t0_s
    for _ in range(steps if h > 0 else 0):
        law_pairs, nearest, constraints, j11, j12, j22 = believe(t, wx, wy, neighbours)
        min_seen = min(min_seen, nearest)
        if point is None:
            point = evaluate_point(surface, wx, wy)
        law = law_at(
            wx, wy, hat0x + (t - t0_s) * hat_rate_x, hat0y + (t - t0_s) * hat_rate_y, point, law_pairs
        )
        law_point = point
        gx, gy = h * (law[1] - dx), h * (law[2] - dy)
        # linearly implicit Euler in the drift frame: (I - h J) dz = h g, solved by hand (2x2)
        a11, a12, a22 = 1.0 - h * j11, -h * j12, 1.0 - h * j22
        det = a11 * a22 - a12 * a12
        vx, vy = (a22 * gx - a12 * gy) / det / h, (a11 * gy - a12 * gx) / det / h
        vx, vy, was_limited = _filter_one(vx, vy, constraints, cap)
        limited += was_limited
        rel_x, rel_y = vx * h, vy * h
        nx, ny = wx + h * dx + rel_x, wy + h * dy + rel_y
        if vel is None:
            # the phi step of ``advance`` (exact decay, midpoint coupling), x = f(Omega) + phi
            f_next, f1_next, f2_next = point_next = evaluate_point(surface, nx, ny)
            f1, f2, phi = point[1], point[2], law[3]
            for j in range(n):
                decay = math.exp(-k[j] * h)
                coupling = 0.5 * (f1[j] + f1_next[j]) * rel_x + 0.5 * (f2[j] + f2_next[j]) * rel_y
                x_row[j] = f_next[j] + (decay * phi[j] - coupling * (1 - decay) / (k[j] * h))
            point = point_next
        else:
            x_row = [x_row[j] + h * vel[j] for j in range(n)]
            point = None
        wx, wy = nx, ny
        t += h
    if final_law or law is None:
        law_pairs, nearest, _, _, _, _ = believe(t1_s, wx, wy, everyone)
        min_seen = min(min_seen, nearest)
        if point is None:
            point = evaluate_point(surface, wx, wy)
        law = law_at(wx, wy, hat0x + span * hat_rate_x, hat0y + span * hat_rate_y, point, law_pairs)
        law_point = point
    u, rate_x, rate_y, phi, eta_x, eta_y, coordination_x, coordination_y = law
    return StepFloats(
        tuple(x_row), (wx, wy),
        LawFloats(tuple(u), (rate_x, rate_y), tuple(phi), (eta_x, eta_y), (coordination_x, coordination_y), law_point),
        min_seen, steps, limited,
    )  # fmt: skip


def _step_result(step: StepFloats) -> StepResult:
    """A ``StepFloats`` as the arrays of a ``StepResult``: one read-only array of every value, and
    the fields views of it (one array is built, not ten; a caller writing into a field gets an
    error, not a change in the others)."""
    law = step.law
    f, f1, f2 = law.point
    n = len(law.u)
    values = np.array([[
        *step.x, *step.omega, *law.u, *law.omega_rate, *law.phi, *law.eta, *law.coordination, *f, *f1, *f2,
        step.min_distance_bound,
    ]])  # fmt: skip
    values.flags.writeable = False
    a = 2 * n + 2
    b = a + 2 + n
    c = b + 4
    output = LawOutput(
        values[:, n + 2 : a], values[:, a : a + 2], values[:, a + 2 : b], values[:, b : b + 2],
        values[:, b + 2 : c], SurfacePoint(values[:, c : c + n], values[:, c + n : c + 2 * n],
        values[:, c + 2 * n : c + 3 * n]),
    )  # fmt: skip
    return StepResult(
        values[:, :n], values[:, n : n + 2], output, values[0, c + 3 * n :], step.substeps,
        np.array([step.limited], dtype=np.intp),
    )  # fmt: skip


def one_robot_params(params: LawParams, n: int) -> LawParams:
    """``params`` with k shaped (1, n) and c shaped (1,): what the law takes for one robot's row."""
    k = np.array(np.broadcast_to(np.asarray(params.k, dtype=float).reshape(-1), (n,)))
    c = float(np.asarray(params.c, dtype=float).reshape(-1)[0])
    return LawParams(
        k=k[None],
        c=np.array([c]),
        sensing_radius=params.sensing_radius,
        safe_radius=params.safe_radius,
        m=params.m,
    )


def _filter_one(
    vx: float, vy: float, constraints: list[tuple[float, ...]], cap: float, passes: int = 3
) -> tuple[float, float, int]:
    """``_Constraints.filter`` for one robot, in floats (same passes, same final scaling)."""
    limited = 0
    speed = math.hypot(vx, vy)
    if speed > cap:
        vx, vy, speed, limited = vx * cap / speed, vy * cap / speed, cap, 1
    for _ in range(passes):
        worst, pick = 0.0, None
        for ux, uy, eps, allowed in constraints:
            excess = -(vx * ux + vy * uy) + speed * eps - allowed
            if excess > worst:
                worst, pick = excess, (ux, uy)
        if pick is None:
            return vx, vy, limited
        vx, vy = vx + worst * pick[0], vy + worst * pick[1]
        speed = math.hypot(vx, vy)
        limited = 1
    scale = 1.0
    for ux, uy, eps, allowed in constraints:
        approach = -(vx * ux + vy * uy) + speed * eps
        if approach > allowed:
            scale = min(scale, allowed / approach)
    if speed * scale > cap:
        scale = min(scale, cap / speed)
    if scale < 1.0:
        limited = 1
    scale = max(scale, 0.0)
    return vx * scale, vy * scale, limited


def advance(
    t0_s: float,
    t1_s: float,
    x: FloatArray,
    omega: FloatArray,
    omega_hat: FloatArray,
    omega_hat_rate: FloatArray,
    view: NeighbourView,
    surface: Surface,
    params: LawParams,
    safety: SafetyConfig,
    x_velocity: FloatArray | None = None,
    speed_cap: FloatArray | None = None,
    vectorized: bool = False,
    final_law: bool = True,
) -> StepResult:
    """Advance M robots' Omega (and, in ``ideal`` mode, positions) from t0 to t1.

    Parameters
    ----------
    t0_s, t1_s : interval [s, swarm time].
    x : (M, n) positions at t0 [m, swarm frame].
    omega : (M, 2) own virtual coordinates at t0 [rad].
    omega_hat, omega_hat_rate : (M, 2) estimate of Omega* at t0 and its rate over the interval.
    view : what each robot heard of the others.
    surface, params : the law.
    safety : the sub-step and the safety rule.
    x_velocity : None for ``ideal`` vehicles (x integrates u, eq. kinetic_F); else (M, n) the
        measured vehicle velocity [m/s], with which x is predicted between measurements.
    speed_cap : (M,) each robot's speed limit relative to the drift over the interval, the
        smallest of the promises it made within the neighbour timeout (``SpeedPromises.cap``);
        None means ``safety.max_relative_speed``.
    vectorized : use the array path even for M = 1 (the tests compare the two paths).
    final_law : evaluate the law at t1 for ``StepResult.law``; False returns the evaluation at
        the start of the last sub-step instead (one law evaluation per tick less; an agent asks
        for the final one when it publishes diagnostics). Single-robot path only.

    Returns
    -------
    StepResult
    """
    if len(omega) == 1 and not vectorized:
        cap_one = (
            safety.max_relative_speed
            if speed_cap is None
            else min(float(np.asarray(speed_cap, dtype=float).reshape(-1)[0]), safety.max_relative_speed)
        )
        return _advance_one(
            t0_s, t1_s, x, omega, omega_hat, omega_hat_rate, view, surface, params, safety, x_velocity,
            cap_one, final_law,
        )  # fmt: skip
    x = np.array(x, dtype=float)
    omega = np.array(omega, dtype=float)
    m = len(omega)
    drift = target_rate(surface.n, params.m)
    c = np.broadcast_to(np.asarray(params.c, dtype=float), (m,))
    k_gain = np.broadcast_to(np.asarray(params.k, dtype=float), x.shape)
    cap = (
        np.full(m, safety.max_relative_speed)
        if speed_cap is None
        else np.minimum(np.broadcast_to(np.asarray(speed_cap, dtype=float), (m,)), safety.max_relative_speed)
    )
    span = max(t1_s - t0_s, 0.0)
    steps = max(1, int(np.ceil(span / safety.substep_s - 1e-9)))
    h = span / steps
    r, R = params.safe_radius, params.sensing_radius
    full_view = view
    view = _relevant(view, omega, t0_s, t1_s, drift, cap, safety, params)
    min_seen = np.full(m, np.inf)
    limited = np.zeros(m, dtype=np.intp)
    t = t0_s
    law: LawOutput | None = None
    point = None
    for _ in range(steps if h > 0 else 0):
        pairs, nearest, constraints = _believed_pairs(omega, view, t, drift, safety, params)
        min_seen = np.minimum(min_seen, nearest)
        hat = omega_hat + (t - t0_s) * omega_hat_rate
        law = cgvf(x, omega, hat, surface, params, pairs, point)
        jac = _own_jacobian(omega, pairs, c, R, r)
        # Linearly implicit Euler on the own Omega in the frame moving with the drift, where the
        # predicted neighbours and the target stand still: (I - h J) dz = h (g - drift).
        # (Applied to g itself, the implicit factor would also shrink the common drift.)
        lhs = np.eye(2)[None] - h * jac
        relative = np.linalg.solve(lhs, h * (law.omega_rate - drift)[:, :, None])[:, :, 0]
        velocity, was_limited = constraints.filter(relative / h, cap)
        relative = velocity * h
        limited += was_limited
        omega_next = omega + h * drift + relative
        if x_velocity is None:
            # x' = u = F . drift - K phi (desired_law), integrated through phi = x - f(Omega):
            # phi' = -K phi - F (Omega' - drift). Stepping phi (exactly in its decay, midpoint in the
            # coupling) and setting x = f(Omega) + phi moves x along the curved surface with the
            # drift exactly; explicit Euler on x instead leaves a steady bias of about
            # h |f''| |drift|^2 / (2 k) in phi (0.03 m on the paper's torus at h = 5 ms).
            point_next = surface.evaluate(omega_next)
            f1 = 0.5 * (law.point.f1 + point_next.f1)
            f2 = 0.5 * (law.point.f2 + point_next.f2)
            decay = np.exp(-k_gain * h)
            phi = decay * law.phi - (f1 * relative[:, :1] + f2 * relative[:, 1:]) * (1 - decay) / (k_gain * h)
            x = point_next.f + phi
            point = point_next
        else:
            x = x + h * np.asarray(x_velocity, dtype=float)
            point = None
        omega = omega_next
        t += h
    pairs, nearest, _ = _believed_pairs(omega, full_view, t1_s, drift, safety, params)
    min_seen = np.minimum(min_seen, nearest)
    hat = omega_hat + span * omega_hat_rate
    law = cgvf(x, omega, hat, surface, params, pairs, point)
    return StepResult(x, omega, law, min_seen, steps, limited)


class SpeedPromises:
    """The speed promises of one robot (safety rule, module docstring point 3).

    Every published state carries a promise p: "my speed relative to the drift stays <= p while
    this message is younger than the neighbour timeout". A receiver bounds the sender's
    deviation from its prediction by p * age, which is exact whatever was lost or delayed since.
    To keep every outstanding promise the robot's cap is the smallest promise it made within
    the timeout; a robot that needs to go faster promises more, and its cap rises once its lower
    promises have expired (one timeout later). At the formation, relative speeds are tiny and so
    are the promises, so stale neighbours are known precisely.

    Parameters
    ----------
    timeout_s : the neighbour timeout [s] (receivers drop older information).
    floor, ceiling : the smallest and largest promise [rad/s].
    headroom : a promise is headroom * the speed the law asks for.
    """

    def __init__(self, timeout_s: float, floor: float, ceiling: float, headroom: float = 2.0) -> None:
        if not (timeout_s > 0 and 0 < floor <= ceiling and headroom >= 1):
            raise ValueError("SpeedPromises: need timeout_s > 0, 0 < floor <= ceiling, headroom >= 1")
        self.timeout_s = timeout_s
        self.floor = floor
        self.ceiling = ceiling
        self.headroom = headroom
        self._made: deque[tuple[float, float]] = deque()

    def promise(self, t_s: float, wanted_speed: float, actual_speed: float) -> float:
        """Record and return the promise to publish with the state stamped ``t_s``.

        The promise follows what the robot wants but grows at most ``headroom`` times faster
        than what it actually did: a robot squeezed by its neighbours (it wants to move fast but
        the safety rule holds it) keeps promising little, so its neighbours still know where it
        is and can make room, instead of freezing around a large uncertainty.
        """
        value = min(self.headroom * wanted_speed, self.headroom * max(actual_speed, self.floor))
        value = float(min(max(value, self.floor), self.ceiling))
        self._made.append((t_s, value))
        return value

    def cap(self, t_s: float) -> float:
        """The speed limit now: the smallest promise made within the timeout before ``t_s``,
        and the last promise in any case (a robot that could not publish for a while, e.g. a
        stalled process, is still bound by what it said last)."""
        horizon = t_s - self.timeout_s
        made = self._made
        # promises are made in time order: the expired ones are at the front (were one made out
        # of order, an expired promise behind a live one is kept a little longer: a lower cap)
        while len(made) > 1 and made[0][0] < horizon:
            made.popleft()
        return min((p for _, p in made), default=self.floor)


def coast(
    x: FloatArray, omega: FloatArray, span_s: float, surface: Surface, params: LawParams, move_x: bool = True
) -> tuple[FloatArray, FloatArray]:
    """Move robots with the drift for ``span_s`` seconds, relative speed 0 (always within a promise).

    An agent that fell behind its schedule (a starved process) coasts over the time it missed
    instead of integrating all of it at once, which would make the next tick later still. In
    ``ideal`` mode x follows exactly what the vehicle does under (desired_law) while Omega moves
    with the drift: phi decays as exp(-k t) and x = f(Omega) + phi.
    """
    drift = target_rate(surface.n, params.m)
    omega_next = np.asarray(omega, dtype=float) + span_s * drift
    if not move_x:
        return np.asarray(x, dtype=float), omega_next
    phi = np.asarray(x, dtype=float) - surface.evaluate(omega).f
    k = np.broadcast_to(np.asarray(params.k, dtype=float), phi.shape)
    return surface.evaluate(omega_next).f + phi * np.exp(-k * span_s), omega_next


def coast_one_floats(
    x: Sequence[float],
    omega: Sequence[float],
    span_s: float,
    surface: Surface,
    params: LawParams | OneRobotLaw,
    move_x: bool = True,
) -> tuple[tuple[float, ...], tuple[float, float]]:
    """``coast`` for one robot in floats (``params`` its row, ``OneRobotLaw`` or ``LawParams``
    of one row): what a starved agent runs, so that falling behind imports no numpy."""
    dx, dy = target_rate_floats(surface.n, params.m)
    w1, w2 = omega
    omega_next = (w1 + span_s * dx, w2 + span_s * dy)
    if not move_x:
        return tuple(x), omega_next
    k, _ = params.gains if isinstance(params, OneRobotLaw) else one_robot_gains(params, surface.n)
    f0 = evaluate_point(surface, w1, w2)[0]
    f1 = evaluate_point(surface, *omega_next)[0]
    exp = math.exp  # x = f(Omega) + phi, phi decaying as exp(-k t), as in coast
    x_next = tuple(b + (xi - a) * exp(-kj * span_s) for xi, a, b, kj in zip(x, f0, f1, k, strict=True))
    return x_next, omega_next


def unheard_view(
    omega0: FloatArray, ids: IntArray, safety: SafetyConfig, t_sent: float = 0.0
) -> NeighbourView:
    """What a robot knows of neighbours it has not heard: the late-start convention, one row each.

    A robot that has not acted yet has, by convention, moved with the drift since t = 0 at
    relative speed 0, within the floor promise; so it is predicted at ``omega0 + t drift`` with
    the floor as its promise from ``t_sent`` (0: the epoch). Its uncertainty then grows as any
    message's does (``NeighbourView.uncertainty``): the floor for the promise window, the
    ceiling beyond, which covers a robot that did act and whose messages were all lost.

    omega0 : (P, 2) initial Omega [rad]; ids : (P,) their robot ids.
    """
    omega0 = np.asarray(omega0, dtype=float).reshape(-1, 2)
    count = len(omega0)
    floor = np.full(count, safety.promise_floor)
    return NeighbourView(
        np.zeros(count, dtype=np.intp), omega0.copy(), np.full(count, float(t_sent)),
        np.asarray(ids, dtype=np.intp), floor, floor.copy(),
    )  # fmt: skip


def join_point(
    center: FloatArray,
    view: NeighbourView,
    t: float,
    drift: FloatArray,
    safety: SafetyConfig,
    params: LawParams,
    reach_rad: float,
) -> tuple[FloatArray, float] | None:
    """Where a robot that starts acting late (or comes back after being forgotten) enters.

    The nearest point to ``center`` (its late-start position, Omega_k(0) + t drift), within
    ``reach_rad`` of it, whose lower bound on the distance to every robot of ``view`` (the
    prediction minus the uncertainty, as in the safety rule) is at least r + (R - r) / 2; the
    centre itself when it qualifies. ``reach_rad`` is how far from the centre the others'
    uncertainty about the joining robot extends (``unheard_view``'s at ``t``): the others do not
    approach any point of that ball while they have not heard the robot, so a point inside it
    that is free of every robot now stays free until they have heard it.

    Returns ``(omega (2,), lower bound on the distance to the nearest robot [rad])`` or None
    when no candidate is free (wait for fresher information and ask again). The candidates
    are the centre and rings around it (0.05 (R - r) apart in radius and along each ring).
    """
    center = np.asarray(center, dtype=float).reshape(2)
    r, R = params.safe_radius, params.sensing_radius
    needed = r + 0.5 * (R - r)
    spacing = 0.05 * (R - r)
    points = [center[None]]
    for ring in range(1, int(max(reach_rad, 0.0) / spacing) + 1):
        radius = ring * spacing
        angles = np.linspace(0.0, 2.0 * np.pi, max(6, int(2.0 * np.pi * radius / spacing)), endpoint=False)
        points.append(center + radius * np.column_stack([np.cos(angles), np.sin(angles)]))
    candidates = np.concatenate(points)
    if len(view.rows) == 0:
        return center, math.inf
    others = view.predicted(t, drift)
    drift_speed = float(np.hypot(*drift))
    uncertainty = view.uncertainty(t, safety.promise_window_s, safety.max_relative_speed, drift_speed)
    distance = np.linalg.norm(candidates[:, None, :] - others[None, :, :], axis=2)
    lower = (distance - uncertainty[None, :]).min(axis=1)
    free = np.nonzero(lower >= needed)[0]
    if len(free) == 0:
        return None
    best = int(free[0])  # candidates are ordered by their distance from the centre
    return candidates[best].copy(), float(lower[best])
