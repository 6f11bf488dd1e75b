"""The virtual target, eq. (dynamic_virtual_target), and a distributed estimator of Omega* (Remark 2).

Robots that do not hear the target estimate Omega* by consensus tracking with pinned robots
(Hong, Hu, Gao 2006, "Tracking control for multi-agent consensus with an active leader", for a
leader whose velocity is constant and known, which is the case here):

    d(hat_i)/dt = dOmega*/dt - gamma [ sum_j a_ij (hat_i - hat_j) + b_i (hat_i - Omega*) ]

with b_i = 1 for a pinned robot (one that hears the target) and 0 otherwise. The estimation error
e = hat - Omega* obeys de/dt = -gamma (L + B) e, with L the graph Laplacian and B = diag(b).

Graph condition. The error vanishes exponentially, at rate gamma * lambda_min(L + B) for an
undirected graph, iff every robot can be reached from at least one pinned robot along the
communication edges (for an undirected graph: every connected component contains a pinned robot;
a connected graph with one pinned robot suffices). Then L + B is positive definite (undirected) or
has all eigenvalues in the open right half-plane (directed, a_ij > 0 meaning i listens to j);
otherwise some component's error stays constant. ``check_estimator_graph`` enforces this.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import TYPE_CHECKING, NamedTuple

from .law import PAPER_M, target_rate
from .lazy import numpy_on_first_use
from .types import BoolArray, FloatArray

if TYPE_CHECKING:
    import numpy as np
else:
    np = numpy_on_first_use(globals())


class EstimatorError(ValueError):
    """The estimator's graph or pinning cannot make the error vanish; the message says why."""


class TargetState(NamedTuple):
    """Omega*(t) [rad], shape (2,) or (T, 2), and its constant rate dOmega*/dt [rad/s], shape (2,)."""

    omega_rad: FloatArray
    omega_rate_rad_s: FloatArray


def target_state(
    t: float | FloatArray, omega0: FloatArray, n: int, m: tuple[float, float] = PAPER_M
) -> TargetState:
    """The target at time(s) t [s]: Omega*(t) = Omega*(0) + t dOmega*/dt, eq. (dynamic_virtual_target).

    Parameters
    ----------
    t : float or (T,) swarm time [s].
    omega0 : (2,) Omega*(0) [rad].
    n : dimension of the ambient space (the sign (-1)^n).
    m : (m_{n+1}, m_{n+2}).
    """
    rate = target_rate(n, m)
    start = np.asarray(omega0, dtype=float).reshape(2)
    times = np.asarray(t, dtype=float)
    omega = start + times[..., None] * rate
    return TargetState(omega, rate)


def build_graph(spec: str | Sequence[Sequence[int]], count: int) -> FloatArray:
    """Adjacency (count, count) of an undirected communication graph, 0/1 entries.

    Parameters
    ----------
    spec : ``"ring"``, ``"complete"``, ``"path"`` or a list of [i, j] edges (robot indices).
    count : number of robots N >= 1.

    Raises
    ------
    EstimatorError
        Naming ``estimator.graph`` for an unknown name or a bad edge.
    """
    if not isinstance(count, int | np.integer) or count < 1:
        raise EstimatorError(f"robots.count: must be an integer >= 1, got {count!r}")
    adjacency = np.zeros((count, count))
    if isinstance(spec, str):
        idx = np.arange(count)
        if spec == "complete":
            adjacency[:] = 1.0
            np.fill_diagonal(adjacency, 0.0)
        elif spec in ("ring", "path"):
            last = count if spec == "ring" else count - 1
            edges = np.stack([idx[:last], (idx[:last] + 1) % count], axis=1)
            edges = edges[edges[:, 0] != edges[:, 1]]
            adjacency[edges[:, 0], edges[:, 1]] = 1.0
            adjacency[edges[:, 1], edges[:, 0]] = 1.0
        else:
            raise EstimatorError(
                f"estimator.graph: unknown graph {spec!r} (ring, complete, path, or a list of [i, j] edges)"
            )
        return adjacency
    for p, edge in enumerate(spec):
        if isinstance(edge, str) or len(edge) != 2:
            raise EstimatorError(f"estimator.graph[{p}]: an edge is [i, j], got {edge!r}")
        i, j = edge
        if not all(isinstance(v, int | np.integer) and 0 <= v < count for v in (i, j)):
            raise EstimatorError(
                f"estimator.graph[{p}]: robot indices must be integers in [0, {count}), got {edge!r}"
            )
        if i == j:
            raise EstimatorError(f"estimator.graph[{p}]: self-loop [{i}, {j}]")
        adjacency[i, j] = adjacency[j, i] = 1.0
    return adjacency


def _issparse(adjacency: object) -> bool:
    # a scipy sparse matrix exists only once scipy.sparse is imported: an agent, which never
    # checks a graph, then never pays for importing scipy
    sparse = sys.modules.get("scipy.sparse")
    return sparse is not None and bool(sparse.issparse(adjacency))


def _as_adjacency(adjacency: FloatArray, count: int | None = None) -> FloatArray:
    arr = adjacency.toarray() if _issparse(adjacency) else np.asarray(adjacency, dtype=float)
    if arr.ndim != 2 or arr.shape[0] != arr.shape[1] or (count is not None and arr.shape[0] != count):
        raise EstimatorError(f"estimator.graph: adjacency must be ({count}, {count}), got {arr.shape}")
    if np.any(~np.isfinite(arr)) or np.any(arr < 0) or np.any(np.diag(arr) != 0):
        raise EstimatorError("estimator.graph: adjacency entries must be finite, >= 0, with zero diagonal")
    return arr


def check_estimator_graph(adjacency: FloatArray, pinned: BoolArray) -> None:
    """Raise ``EstimatorError`` unless every robot is reachable from a pinned robot.

    ``adjacency[i, j] > 0`` means robot i receives robot j's estimate (information j -> i); an
    undirected graph is a symmetric matrix. This is the condition under which
    de/dt = -gamma (L + B) e is exponentially stable (see the module docstring).
    """
    pinned_mask = np.asarray(pinned, dtype=bool).reshape(-1)
    arr = _as_adjacency(adjacency, len(pinned_mask))
    if not np.any(pinned_mask):
        raise EstimatorError(
            "target.heard_by: no robot hears the target, so no estimate can converge to Omega*; "
            "pin at least one"
        )
    from scipy.sparse import csgraph, csr_matrix

    # information flows along j -> i when a_ij > 0, i.e. along the transposed adjacency
    order = csgraph.breadth_first_order
    reached = np.zeros(len(pinned_mask), dtype=bool)
    flow = csr_matrix(arr.T)
    for root in np.flatnonzero(pinned_mask):
        reached[order(flow, int(root), directed=True, return_predecessors=False)] = True
    if not np.all(reached):
        lost = np.flatnonzero(~reached).tolist()
        raise EstimatorError(
            f"estimator.graph: robots {lost} cannot be reached from any robot that hears the target "
            f"(pinned {np.flatnonzero(pinned_mask).tolist()}); their estimation error would not vanish. "
            "Every robot needs a path from a pinned robot "
            "(undirected: each connected component needs a pinned robot)"
        )


def estimator_rate(
    omega_hat: FloatArray,
    pinned: BoolArray,
    adjacency: FloatArray,
    omega_target: FloatArray,
    rate: FloatArray,
    gain: float,
) -> FloatArray:
    """d(hat_i)/dt of the consensus-tracking estimator for all N robots, shape (N, 2) [rad/s].

    Parameters
    ----------
    omega_hat : (N, 2) current estimates [rad].
    pinned : (N,) bool, robots that hear Omega* (b_i = 1).
    adjacency : (N, N) dense or scipy sparse, a_ij >= 0 (i listens to j).
    omega_target : (2,) Omega*(t) [rad], used only by pinned rows.
    rate : (2,) dOmega*/dt [rad/s], known to every robot (it is fixed by m and n).
    gain : gamma > 0.
    """
    hat = np.asarray(omega_hat, dtype=float)
    b = np.asarray(pinned, dtype=float).reshape(-1, 1)
    degree = np.asarray(adjacency.sum(axis=1)).reshape(-1, 1)
    laplacian_hat = degree * hat - np.asarray(adjacency @ hat)
    return np.asarray(rate, dtype=float) - gain * (laplacian_hat + b * (hat - np.asarray(omega_target)))


def delayed_estimator_rate(
    omega_hat: FloatArray,
    heard_hat: FloatArray,
    heard_t: FloatArray,
    t: float,
    rate: FloatArray,
    gain: float,
    weights: FloatArray | None = None,
) -> FloatArray:
    """d(hat_i)/dt of the estimator for robots that do not hear Omega* and know their neighbours'
    estimates only through messages, shape (N, 2) [rad/s].

    :func:`estimator_rate` with b_i = 0 and each neighbour's hat_j, last heard at t_j, predicted
    to ``t`` along the drift: hat_j(t) ~ hat_j(t_j) + (t - t_j) dOmega*/dt, since every estimate
    moves with Omega* once the estimator has converged (holding hat_j instead would pull hat_i
    back by the drift times the message's age).

    Parameters
    ----------
    omega_hat : (N, 2) own estimates [rad].
    heard_hat : (N, M, 2) each robot's M neighbours' last heard estimates [rad].
    heard_t : (N, M) their send times [s].
    t : now [s].
    rate : (2,) dOmega*/dt [rad/s].
    gain : gamma > 0.
    weights : (N, M) a_ij >= 0; None: every heard neighbour counts once.
    """
    hat = np.asarray(omega_hat, dtype=float).reshape(-1, 2)
    drift = np.asarray(rate, dtype=float)
    predicted = np.asarray(heard_hat, dtype=float) + (t - np.asarray(heard_t, dtype=float))[..., None] * drift
    difference = hat[:, None, :] - predicted
    if weights is not None:
        difference = np.asarray(weights, dtype=float)[..., None] * difference
    return drift - gain * difference.sum(axis=1)


def convergence_rate(adjacency: FloatArray, pinned: BoolArray, gain: float) -> float:
    """Exponential rate [1/s] of the estimation error: gamma * min Re lambda(L + B).

    For an undirected graph this is gamma * lambda_min(L + B), the slowest mode of
    de/dt = -gamma (L + B) e. Zero or negative means the graph condition fails.
    """
    pinned_mask = np.asarray(pinned, dtype=float).reshape(-1)
    arr = _as_adjacency(adjacency, len(pinned_mask))
    matrix = np.diag(arr.sum(axis=1)) - arr + np.diag(pinned_mask)
    if np.allclose(matrix, matrix.T):
        return float(gain * np.linalg.eigvalsh(matrix)[0])
    return float(gain * np.min(np.linalg.eigvals(matrix).real))
