"""``cgvf report``: metrics and paper-style figures from a run directory.

The metrics are always recomputed from the arrays (``cgvf.metrics.compute_metrics``), so a run
of the reference simulator and a run recorded from the multi-process swarm are judged by the
same code. Keys already in ``metrics.json`` that the report does not compute (``source``,
``links``, ``recorder``, ``simulator``) are kept.

Figures (``DIR/figures/NAME.png`` and ``.pdf``), after Section IV of the paper:

1. ``trajectories_3d``: trajectories on the surface (translucent mesh of f over the visited
   Omega range, one period where f is 2 pi-periodic), initial (black) and final (red) positions.
2. ``top_view``: the same from above, initial and final positions as arrows along the velocity.
3. ``phi``: surface errors phi_ij (err_phi) against time, one panel per coordinate.
4. ``coordination``: c_i (w_ij - hat_ij) - eta_ij against time, j = 1, 2. The paper's caption
   writes c_i w_ij - eta_ij, which tends to c_i w*_j and so cannot vanish while Omega* moves;
   this is the term that does (minus epsilon_i of eq. (replace_coordination)).
5. ``formation``: the final formation in Omega-space relative to Omega*, discs of radius r/2
   (disjoint iff every pair is > r apart) and R/2, neighbour edges coloured by distance.
6. ``min_distance``: smallest pairwise Omega-distance against time with r and R, and the
   smallest physical distance.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only; never open a display (CI, ssh, child processes)

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

from cgvf.diagnostics import (  # noqa: E402
    coordination_terms,
    degeneracy_over_run,
    physical_min_distance,
)
from cgvf.law import all_pairs, repulsion, target_rate  # noqa: E402
from cgvf.metrics import OBJECTIVE_NAMES, OBJECTIVES  # noqa: E402
from cgvf.surfaces import Surface  # noqa: E402
from cgvf.types import FloatArray  # noqa: E402
from swarm.rundir import Run, is_partial, read_metrics, read_run, write_metrics  # noqa: E402
from swarm.scenario import Scenario, build_law_params, build_surface  # noqa: E402

FIGURES = ("trajectories_3d", "top_view", "phi", "coordination", "formation", "min_distance")
KEPT_KEYS = ("source", "links", "recorder", "simulator", "launcher")
"""metrics.json keys written by others (the simulator, the recorder, the launcher) that a report keeps."""

_STYLE = {
    "font.size": 9,
    "axes.titlesize": 10,
    "axes.labelsize": 9,
    "legend.fontsize": 8,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "savefig.bbox": "tight",
}


# ---------------------------------------------------------------------------------------
# Metrics


def _surface_errors(surface: Surface, x: FloatArray, omega: FloatArray) -> FloatArray:
    """phi = x - f(Omega) for every sample, (T, N, n); NaN where a robot was not recorded."""
    samples, count, n = x.shape
    flat = omega.reshape(-1, 2)
    good = np.all(np.isfinite(flat), axis=1)
    f = np.full((len(flat), n), np.nan)
    if np.any(good):
        f[good] = surface.evaluate(flat[good]).f
    return x - f.reshape(samples, count, n)


def _omega_hat(run: Run) -> FloatArray:
    arrays = run.arrays
    if "omega_hat" in arrays:
        return np.asarray(arrays["omega_hat"], dtype=float)
    omega = np.asarray(arrays["omega"], dtype=float)
    return np.broadcast_to(np.asarray(arrays["omega_target"], dtype=float)[:, None, :], omega.shape)


def _eta(run: Run) -> FloatArray:
    """Recorded eta, or eta recomputed from the recorded Omegas with exact neighbour sets."""
    if "eta" in run.arrays:
        return np.asarray(run.arrays["eta"], dtype=float)
    law = run.scenario.law
    omega = np.asarray(run.arrays["omega"], dtype=float)
    eta = np.full_like(omega, np.nan)
    for k, frame in enumerate(omega):
        good = np.all(np.isfinite(frame), axis=1)
        w = frame[good]
        eta[k, good] = repulsion(w, all_pairs(w, law.sensing_radius), law.sensing_radius, law.safe_radius)
    return eta


def _min_pair_distance(run: Run) -> FloatArray:
    if "min_pair_distance" in run.arrays:
        return np.asarray(run.arrays["min_pair_distance"], dtype=float)
    omega = np.asarray(run.arrays["omega"], dtype=float)
    out = np.full(len(omega), np.inf)
    for k, frame in enumerate(omega):
        w = frame[np.all(np.isfinite(frame), axis=1)]
        if len(w) > 1:
            d = np.linalg.norm(w[:, None] - w[None, :], axis=2) + np.diag(np.full(len(w), np.inf))
            out[k] = d.min()
    return out


def _omega_rate(run: Run) -> FloatArray:
    if "omega_rate" in run.arrays:
        return np.asarray(run.arrays["omega_rate"], dtype=float)
    return np.gradient(np.asarray(run.arrays["omega"], dtype=float), np.asarray(run.arrays["t"]), axis=0)


SIM_THRESHOLDS = {"max_abs_phi": 1e-3, "max_rate_error": 1e-3, "centroid_error": 1e-3}
"""The reference simulator (exact neighbour knowledge, BDF by default) is judged at 1e-3."""
NETWORKED_THRESHOLDS = {"max_abs_phi": 1e-2, "max_rate_error": 1e-2, "centroid_error": 1e-2}
"""Runs whose robots know each other through messages (the multi-process swarm, the networked
simulator) are judged at 1e-2, the tolerance issue 3 sets for the swarm: sampled, delayed data
leaves a residual that exact integration does not."""


MAVLINK_THRESHOLDS = {"max_abs_phi": 0.2, "max_rate_error": 0.1, "centroid_error": 0.1}
"""The swarm flying MAVLink vehicles (``cgvf up`` with ``vehicles = "mavlink"``) is judged on the
vehicles' positions as the agents know them (the latest pose, dated by the vehicle's clock and
extrapolated to the tick), which lag: a 0.1 s first-order velocity lag, 20 Hz setpoints and
telemetry, command transport, and, on one machine, processes that other processes delay. At
~8 m/s on the paper's torus every 0.1 s that a vehicle flies a stale command is up to ~0.8 m of
position error before the law's k = 0.6 pulls it back; the bridge dates each pose by the
vehicle's own clock (bridge/vehicle_time.py), so a bridge that reads a pose late no longer adds
that error to the agents' belief. max_abs_phi keeps a margin above the largest final-window value
of the paper's MAVLink case with CPU-bound processes beside it (the system test starts one), since
the agents' niceness took effect (swarm.procs, autogroups), on the slower of the machines it was
measured on (bench/README.md, "MAVLink headroom"). The Omega-space barrier is judged exactly as
for ideal vehicles."""


AUTOPILOT_THRESHOLDS = {"max_abs_phi": 1.0, "max_rate_error": 0.1, "centroid_error": 0.3}
"""MAVLink vehicles flown by an autopilot's own velocity loop (``[mavlink] dynamics = "autopilot"``,
the simhost's default, and real vehicles): ArduCopter's stock loop acts 0.2 s late through a
0.5 s time constant, accelerates at most 2.5 m/s^2 and slews at 5 m/s^3, so even at a feasible
pace (``[target] time_scale``, ``cgvf check``) every stall of the machine costs more position
error than under the 0.1 s ideal lag, and it is pulled back more slowly. The values rest on the
real SITL copters of issue 10 at a pace this slow (max|phi| and centroid error measured there,
bench/README.md "SITL") with room for the simulated fleet's 22 vehicles on one machine; the
barrier is judged exactly as always."""


def thresholds_for(source: str, dynamics: str | None = None) -> dict[str, float]:
    """The objectives' thresholds for a run recorded by ``source`` ("sim", "swarm",
    "swarm-mavlink", "netsim"); MAVLink runs by the vehicles' ``[mavlink] dynamics``."""
    if source == "sim":
        return dict(SIM_THRESHOLDS)
    if source == "swarm-mavlink" and dynamics == "autopilot":
        return dict(AUTOPILOT_THRESHOLDS)
    if source == "swarm-mavlink":
        return dict(MAVLINK_THRESHOLDS)
    return dict(NETWORKED_THRESHOLDS)


def _dynamics(scenario: Any) -> str | None:
    """The vehicle model a MAVLink run was flown with: "ideal-lag" or "autopilot" (real vehicles
    are judged as the autopilot model, which stands in for them)."""
    mavlink = getattr(scenario, "mavlink", None)
    if mavlink is None:
        return None
    return "autopilot" if mavlink.real_vehicles else str(mavlink.dynamics)


def run_metrics(run: Run, source: str = "sim") -> dict[str, Any]:
    """Definition 1's objectives for a run, from its arrays (``cgvf.metrics.compute_metrics``)."""
    from cgvf.metrics import compute_metrics

    scenario = run.scenario
    arrays = run.arrays
    law = scenario.law
    return dict(
        compute_metrics(
            t=np.asarray(arrays["t"], dtype=float),
            x=np.asarray(arrays["x"], dtype=float),
            omega=np.asarray(arrays["omega"], dtype=float),
            omega_target=np.asarray(arrays["omega_target"], dtype=float),
            omega_rate=_omega_rate(run),
            min_pair_distance=_min_pair_distance(run),
            surface=build_surface(scenario),
            sensing_radius=law.sensing_radius,
            safe_radius=law.safe_radius,
            rate_target=target_rate(scenario.n, law.m),
            window_s=scenario.run.metrics_window_s,
            robot_ids=np.asarray(arrays["robot_ids"]),
            thresholds=thresholds_for(source, _dynamics(scenario)),
        )
    )


# ---------------------------------------------------------------------------------------
# Figures


def _colors(count: int) -> Any:
    return matplotlib.colormaps["turbo"](np.linspace(0.05, 0.95, max(count, 1)))


def _robot_colorbar(fig: Figure, ax: Any, ids: np.ndarray, pad: float = 0.02) -> None:
    """A colour bar of the robots: one colour band per robot (the colours ``_colors`` draws them
    in), ticks only at whole robots, labelled with their ids."""
    count = max(len(ids), 1)
    colors = _colors(count)
    cmap = matplotlib.colors.ListedColormap(colors)
    norm = matplotlib.colors.BoundaryNorm(np.arange(count + 1) - 0.5, count)
    bar = fig.colorbar(matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap), ax=ax, shrink=0.7, pad=pad)
    bar.set_label("robot id")
    step = max(1, int(np.ceil(count / 12)))  # at most a dozen labels, each on a whole robot
    ticks = np.arange(0, count, step)
    bar.set_ticks(ticks, labels=[str(ids[i]) for i in ticks] if len(ids) else ["0"])
    bar.minorticks_off()


def _periodic(surface: Surface, axis: int) -> bool:
    """Whether f is 2 pi-periodic in Omega's ``axis`` (checked numerically at a few points)."""
    probe = np.array([[0.3, 0.7], [1.1, -0.4], [-2.0, 2.5]])
    shifted = probe.copy()
    shifted[:, axis] += 2 * np.pi
    a, b = surface.evaluate(probe).f, surface.evaluate(shifted).f
    return bool(np.allclose(a, b, atol=1e-9 * (1 + np.abs(a).max())))


def _mesh_range(surface: Surface, omega: FloatArray, axis: int) -> tuple[float, float]:
    values = omega[..., axis]
    values = values[np.isfinite(values)]
    lo, hi = float(values.min()), float(values.max())
    if _periodic(surface, axis) and hi - lo >= 2 * np.pi - 0.5:
        return 0.0, 2 * np.pi
    margin = 0.15 * max(hi - lo, 0.5)
    return lo - margin, hi + margin


def _surface_mesh(surface: Surface, omega: FloatArray, resolution: int = 72) -> FloatArray:
    """f on a grid over the visited Omega range, shape (resolution, resolution, n)."""
    (a0, a1), (b0, b1) = _mesh_range(surface, omega, 0), _mesh_range(surface, omega, 1)
    w1, w2 = np.meshgrid(np.linspace(a0, a1, resolution), np.linspace(b0, b1, resolution), indexing="ij")
    f = surface.evaluate(np.stack([w1.ravel(), w2.ravel()], axis=1)).f
    return f.reshape(resolution, resolution, -1)


def _velocity(run: Run, index: int) -> FloatArray:
    if "u" in run.arrays:
        return np.asarray(run.arrays["u"][index], dtype=float)
    x, t = np.asarray(run.arrays["x"], dtype=float), np.asarray(run.arrays["t"], dtype=float)
    return np.gradient(x, t, axis=0)[index] if len(t) > 1 else np.zeros_like(x[0])


def _title(scenario: Scenario) -> str:
    case = f" ({scenario.case})" if scenario.case else ""
    space = f"$\\mathbb{{R}}^{scenario.n}$"
    return f"{scenario.name}{case}: N = {scenario.robots.count}, {scenario.surface.kind} in {space}"


def _fig_trajectories(run: Run, surface: Surface, fig: Figure | None = None, ax: Any = None) -> Figure:
    """Fig. 2 (a)/(c); drawn into ``ax`` of ``fig`` when given (a 3-D axes for n >= 3)."""
    standalone = ax is None
    x = np.asarray(run.arrays["x"], dtype=float)
    omega = np.asarray(run.arrays["omega"], dtype=float)
    ids = np.asarray(run.arrays["robot_ids"])
    colors = _colors(len(ids))
    n = x.shape[2]
    mesh = _surface_mesh(surface, omega)
    if n == 2:
        if standalone:
            fig, ax = plt.subplots(figsize=(6.4, 5.2))
        coarse = mesh[::4, ::4]
        ax.plot(coarse[..., 0], coarse[..., 1], color="tab:green", alpha=0.25, lw=0.5)
        ax.plot(coarse[..., 0].T, coarse[..., 1].T, color="tab:green", alpha=0.25, lw=0.5)
        for i in range(len(ids)):
            ax.plot(x[:, i, 0], x[:, i, 1], "--", color=colors[i], lw=0.8)
        ax.scatter(x[0, :, 0], x[0, :, 1], c="black", s=14, label="initial", zorder=3)
        ax.scatter(x[-1, :, 0], x[-1, :, 1], c="red", s=14, label="final", zorder=3)
        ax.set(xlabel="$x_1$ [m]", ylabel="$x_2$ [m]", aspect="equal")
    else:
        if standalone:
            fig = plt.figure(figsize=(7.2, 5.6))
            ax = fig.add_subplot(projection="3d")
        ax.plot_surface(
            mesh[..., 0],
            mesh[..., 1],
            mesh[..., 2],
            color="tab:green",
            alpha=0.18,
            linewidth=0,
            antialiased=True,
            shade=True,
        )
        for i in range(len(ids)):
            ax.plot(x[:, i, 0], x[:, i, 1], x[:, i, 2], "--", color=colors[i], lw=0.7)
        ax.scatter(x[0, :, 0], x[0, :, 1], x[0, :, 2], c="black", s=12, label="initial", depthshade=False)
        ax.scatter(x[-1, :, 0], x[-1, :, 1], x[-1, :, 2], c="red", s=12, label="final", depthshade=False)
        ax.set(xlabel="$x_1$ [m]", ylabel="$x_2$ [m]", zlabel="$x_3$ [m]")
        spans = np.array([np.nanmax(x[..., j]) - np.nanmin(x[..., j]) for j in range(3)])
        spans = np.maximum(spans, 1e-6 + 0.05 * spans.max())
        ax.set_box_aspect(tuple(spans))
        if n > 3:
            ax.set_title(f"first three of {n} coordinates", fontsize=8)
    ax.legend(loc="upper left")
    assert fig is not None
    if standalone:
        _robot_colorbar(fig, ax, ids, pad=0.12 if n > 2 else 0.02)
        fig.suptitle(f"Trajectories on the surface - {_title(run.scenario)}")
    return fig


def _fig_top_view(run: Run, surface: Surface, fig: Figure | None = None, ax: Any = None) -> Figure:
    """Fig. 2 (b)/(d); drawn into ``ax`` of ``fig`` when given."""
    standalone = ax is None
    x = np.asarray(run.arrays["x"], dtype=float)
    omega = np.asarray(run.arrays["omega"], dtype=float)
    ids = np.asarray(run.arrays["robot_ids"])
    colors = _colors(len(ids))
    mesh = _surface_mesh(surface, omega, resolution=40)
    if standalone:
        fig, ax = plt.subplots(figsize=(6.4, 5.6))
    ax.plot(mesh[..., 0], mesh[..., 1], color="tab:green", alpha=0.12, lw=0.5)
    ax.plot(mesh[..., 0].T, mesh[..., 1].T, color="tab:green", alpha=0.12, lw=0.5)
    for i in range(len(ids)):
        ax.plot(x[:, i, 0], x[:, i, 1], "--", color=colors[i], lw=0.6, alpha=0.8)
    extent = float(np.nanmax(np.abs(x[..., :2])))
    arrow = 0.06 * max(extent, 1.0)
    for index, color, label in ((0, "black", "initial"), (-1, "red", "final")):
        v = _velocity(run, index)[:, :2]
        norm = np.linalg.norm(v, axis=1, keepdims=True)
        direction = np.divide(v, norm, out=np.zeros_like(v), where=norm > 0)
        ax.quiver(
            x[index, :, 0],
            x[index, :, 1],
            direction[:, 0] * arrow,
            direction[:, 1] * arrow,
            color=color,
            angles="xy",
            scale_units="xy",
            scale=1,
            width=0.004,
            label=f"{label} (along velocity)",
            zorder=3,
        )
    ax.set(xlabel="$x_1$ [m]", ylabel="$x_2$ [m]", aspect="equal")
    ax.legend(loc="upper right")
    assert fig is not None
    if standalone:
        ax.set_title(f"Top view - {_title(run.scenario)}")
        fig.tight_layout()
    return fig


def _fig_phi(run: Run, phi: FloatArray) -> Figure:
    t = np.asarray(run.arrays["t"], dtype=float)
    ids = np.asarray(run.arrays["robot_ids"])
    colors = _colors(len(ids))
    n = phi.shape[2]
    fig, axes = plt.subplots(
        n, 1, figsize=(6.4, 1.6 + 1.5 * n), sharex=True, squeeze=False, layout="constrained"
    )
    # |phi| on a log axis: the law makes phi decay exponentially (rate k), a straight line here,
    # from metres at the start to the integrator's residual, which a linear axis flattens to 0
    magnitude = np.abs(phi)
    floor = max(float(np.nanmin(magnitude[magnitude > 0])) if np.any(magnitude > 0) else 1e-12, 1e-12)
    for j in range(n):
        ax = axes[j, 0]
        for i in range(len(ids)):
            ax.semilogy(t, np.maximum(magnitude[:, i, j], floor), color=colors[i], lw=0.8)
        ax.set_ylabel(f"$|\\phi_{{i,{j + 1}}}|$ [m]")
    axes[-1, 0].set_xlabel("time $t$ [s]")
    final = float(np.nanmax(magnitude[-1]))
    axes[0, 0].set_title(
        f"Surface errors $|\\phi_{{i,j}}| = |x_{{i,j}} - f_{{i,j}}(\\Omega_i)|$, "
        f"final max $|\\phi|$ = {final:.2e} m"
    )
    _robot_colorbar(fig, axes[:, 0].tolist(), ids)
    fig.suptitle(_title(run.scenario), fontsize=9)
    return fig


def _fig_coordination(run: Run, terms: FloatArray) -> Figure:
    t = np.asarray(run.arrays["t"], dtype=float)
    ids = np.asarray(run.arrays["robot_ids"])
    colors = _colors(len(ids))
    fig, axes = plt.subplots(2, 1, figsize=(6.4, 4.8), sharex=True, layout="constrained")
    for j, ax in enumerate(axes):
        for i in range(len(ids)):
            ax.plot(t, terms[:, i, j], color=colors[i], lw=0.8)
        # symlog: the first instants reach tens of rad/s, the limit is 0; both must be visible
        ax.set_yscale("symlog", linthresh=1e-2)
        ax.set_ylabel(
            f"$c_i(\\omega_{{i,{j + 1}}} - \\hat\\omega_{{i,{j + 1}}}) - \\eta_{{i,{j + 1}}}$ [rad/s]"
        )
    axes[-1].set_xlabel("time $t$ [s]")
    axes[0].set_title(
        "Coordination terms $c_i(\\omega_{i,j} - \\hat\\omega_{i,j}) - \\eta_{i,j}$ (tend to 0)"
    )
    fig.text(
        0.01,
        -0.01,
        "The paper's caption writes $c_i\\omega_{i,j} - \\eta_{i,j}$, which tends to "
        "$c_i\\omega^*_j$ and cannot vanish while $\\Omega^*$ moves;\nplotted is what does vanish "
        "($-\\epsilon_i$, the paper's coordination error $\\epsilon_{i,j} = -c_i\\tilde\\omega_{i,j} + "
        "\\eta_{i,j}$, with $\\hat\\Omega_i$ for $\\Omega^*$).",
        fontsize=7,
        va="top",
    )
    _robot_colorbar(fig, axes.tolist(), ids)
    fig.suptitle(_title(run.scenario), fontsize=9)
    return fig


def _fig_formation(run: Run) -> Figure:
    law = run.scenario.law
    omega = np.asarray(run.arrays["omega"][-1], dtype=float)
    target = np.asarray(run.arrays["omega_target"][-1], dtype=float)
    ids = np.asarray(run.arrays["robot_ids"])
    good = np.all(np.isfinite(omega), axis=1)
    rel = omega[good] - target
    big_r, small_r = law.sensing_radius, law.safe_radius
    fig, ax = plt.subplots(figsize=(6.4, 5.6))
    pairs = all_pairs(rel, big_r)
    upper = pairs.rows < pairs.ids
    if np.any(upper):
        segments = np.stack([rel[pairs.rows[upper]], rel[pairs.ids[upper]]], axis=1)
        distance = np.linalg.norm(segments[:, 0] - segments[:, 1], axis=1)
        lines = LineCollection(
            segments, cmap="viridis", norm=matplotlib.colors.Normalize(small_r, big_r), lw=1.6
        )
        lines.set_array(distance)
        ax.add_collection(lines)
        bar = fig.colorbar(lines, ax=ax, shrink=0.8, pad=0.02)
        bar.set_label(r"neighbour distance $\|\Omega_i - \Omega_k\|$ [rad]")
    for k, point in enumerate(rel):
        ax.add_patch(
            Circle(
                point,
                small_r / 2,
                fill=True,
                alpha=0.25,
                color="tab:blue",
                label="radius $r/2$" if k == 0 else None,
            )
        )
        ax.add_patch(
            Circle(
                point,
                big_r / 2,
                fill=False,
                ls="--",
                lw=0.6,
                color="gray",
                label="radius $R/2$" if k == 0 else None,
            )
        )
    ax.scatter(rel[:, 0], rel[:, 1], s=8, c="black", zorder=3)
    if len(rel) <= 40:
        for point, robot in zip(rel, ids[good], strict=True):
            ax.annotate(str(robot), point, xytext=(2, 2), textcoords="offset points", fontsize=6)
    centroid = rel.mean(axis=0)
    ax.scatter([0], [0], marker="*", s=120, c="red", zorder=4, label=r"target $\Omega^*$")
    ax.scatter([centroid[0]], [centroid[1]], marker="x", s=60, c="black", zorder=4, label="centroid")
    ax.set(
        xlabel=r"$\omega_{i,1} - \omega^*_1$ [rad]",
        ylabel=r"$\omega_{i,2} - \omega^*_2$ [rad]",
        aspect="equal",
    )
    ax.autoscale_view()
    lim = np.abs(rel).max() + big_r
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.legend(loc="upper right")
    ax.set_title(
        f"Final formation in $\\Omega$-space at t = {float(run.arrays['t'][-1]):.1f} s "
        f"(r = {small_r:g}, R = {big_r:g} rad)"
    )
    fig.tight_layout()
    return fig


def _fig_min_distance(run: Run, min_omega: FloatArray) -> Figure:
    law = run.scenario.law
    t = np.asarray(run.arrays["t"], dtype=float)
    x = np.asarray(run.arrays["x"], dtype=float)
    physical = np.array([physical_min_distance(frame[np.all(np.isfinite(frame), axis=1)]) for frame in x])
    fig, axes = plt.subplots(2, 1, figsize=(6.4, 4.6), sharex=True)
    axes[0].plot(t, min_omega, color="tab:blue", lw=1.0, label=r"$\min_{i \neq k} \|\Omega_i - \Omega_k\|$")
    axes[0].axhline(law.safe_radius, color="red", ls="--", lw=1.0, label=f"r = {law.safe_radius:g}")
    axes[0].axhline(law.sensing_radius, color="gray", ls=":", lw=1.0, label=f"R = {law.sensing_radius:g}")
    axes[0].set_ylabel("min pair distance [rad]")
    axes[0].legend(loc="upper right")
    lowest = float(np.nanmin(min_omega))
    axes[0].set_title(
        f"Smallest pairwise distances (over the run: {lowest:.4f} rad in $\\Omega$, "
        f"{float(np.nanmin(physical)):.3f} m physical)"
    )
    axes[1].plot(t, physical, color="tab:purple", lw=1.0)
    axes[1].set_ylabel("min physical distance [m]")
    axes[1].set_xlabel("time $t$ [s]")
    fig.tight_layout()
    return fig


def write_figures(run: Run, directory: Path | None = None) -> list[Path]:
    """Write the six figures as PNG and PDF; returns the paths written."""
    out = run.figures_dir if directory is None else directory
    out.mkdir(parents=True, exist_ok=True)
    surface = build_surface(run.scenario)
    params = build_law_params(run.scenario)
    x = np.asarray(run.arrays["x"], dtype=float)
    omega = np.asarray(run.arrays["omega"], dtype=float)
    phi = _surface_errors(surface, x, omega)
    terms = coordination_terms(omega, _omega_hat(run), _eta(run), params.c)
    written: list[Path] = []
    with plt.rc_context(_STYLE):
        builders = {
            "trajectories_3d": lambda: _fig_trajectories(run, surface),
            "top_view": lambda: _fig_top_view(run, surface),
            "phi": lambda: _fig_phi(run, phi),
            "coordination": lambda: _fig_coordination(run, terms),
            "formation": lambda: _fig_formation(run),
            "min_distance": lambda: _fig_min_distance(run, _min_pair_distance(run)),
        }
        for name in FIGURES:
            fig = builders[name]()
            try:
                for suffix in ("png", "pdf"):
                    path = out / f"{name}.{suffix}"
                    fig.savefig(path, dpi=150)
                    written.append(path)
            finally:
                plt.close(fig)
    return written


def write_case_comparison(runs: Sequence[Run], out_dir: Path, stem: str = "cases") -> list[Path]:
    """The paper's Fig. 2 for two (or more) runs side by side: per run, its trajectories on the
    surface ((a), (c)) and the top view of the initial and final positions ((b), (d)), one row
    per run, titled by the run's case (the ordering each case ends in is the finding).
    Written as ``out_dir/STEM.png`` and ``.pdf``; returns the paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    letters = "abcdefghijklmnopqrstuvwxyz"
    written: list[Path] = []
    with plt.rc_context(_STYLE):
        fig = plt.figure(figsize=(11.5, 4.6 * len(runs)), layout="constrained")
        for row, run in enumerate(runs):
            surface = build_surface(run.scenario)
            three_d = run.scenario.n >= 3
            left = fig.add_subplot(len(runs), 2, 2 * row + 1, projection="3d" if three_d else None)
            right = fig.add_subplot(len(runs), 2, 2 * row + 2)
            _fig_trajectories(run, surface, fig, left)
            _fig_top_view(run, surface, fig, right)
            case = run.scenario.case or run.path.name
            left.set_title(f"({letters[2 * row]}) {case}: trajectories", fontsize=9)
            right.set_title(f"({letters[2 * row + 1]}) {case}: top view, initial and final", fontsize=9)
            _robot_colorbar(fig, right, np.asarray(run.arrays["robot_ids"]))
        names = ", ".join(run.scenario.case or run.path.name for run in runs)
        fig.suptitle(f"{runs[0].scenario.name}: {names} side by side (the paper's Fig. 2)", fontsize=10)
        try:
            for suffix in ("png", "pdf"):
                path = out_dir / f"{stem}.{suffix}"
                fig.savefig(path, dpi=130)
                written.append(path)
        finally:
            plt.close(fig)
    return written


# ---------------------------------------------------------------------------------------
# The report


def make_report(
    run_dir: str | Path, *, figures: bool = True, extra: Mapping[str, Any] | None = None
) -> dict[str, Any]:
    """Recompute metrics, merge into ``metrics.json``, write the figures; return the metrics.

    Parameters
    ----------
    run_dir : a run directory (``swarm.rundir``).
    figures : write ``figures/*.png|pdf`` too.
    extra : keys to add to metrics.json (e.g. simulator statistics).
    """
    if is_partial(run_dir):
        # The recorder died before finishing: rebuild from what it logged (it marks the run partial).
        from recorder.cli import rebuild_partial

        rebuild_partial(run_dir)
    run = read_run(run_dir)
    previous = read_metrics(run.path)
    metrics: dict[str, Any] = {k: previous[k] for k in previous if k not in _COMPUTED}
    source = str((extra or {}).get("source", metrics.get("source", "sim")))
    metrics.update(run_metrics(run, source))
    metrics["degeneracy"] = _degeneracy_message(run)
    if extra:
        metrics.update(extra)
    metrics.setdefault("source", "sim")
    if figures:
        written = write_figures(run)
        metrics["figures"] = sorted({p.stem for p in written})
    write_metrics(run.path, metrics)
    return metrics


def _degeneracy_message(run: Run) -> str | None:
    """Beyond the paper: where f is nearly singular, Omega gaps do not imply physical gaps. Judged at
    every sample (a pole crossed mid-run leaves no trace at the end)."""
    warning = degeneracy_over_run(
        build_surface(run.scenario),
        np.asarray(run.arrays["t"], dtype=float),
        np.asarray(run.arrays["omega"], dtype=float),
        np.asarray(run.arrays["x"], dtype=float),
    )
    return None if warning is None else warning.message


_COMPUTED = (
    *OBJECTIVE_NAMES,
    "physical_min_distance",
    "physical_min_distance_all_time",
    "physical_min_distance_t",
    "ordering",
    "thresholds",
    "degeneracy",
    "figures",
)


def _verdict(ok: Any) -> str:
    return "PASS" if ok else "FAIL"


def _fmt(value: Any, unit: str = "") -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.3g}{(' ' + unit) if unit else ''}"
    return f"{value}{(' ' + unit) if unit else ''}"


def _fill(template: str, values: Mapping[str, Any]) -> str:
    """``template`` with each {key} replaced by ``_fmt(values[key])`` ("-" when missing)."""
    return template.format_map({key: _fmt(values.get(key)) for key in _FIELDS.findall(template)})


_FIELDS = re.compile(r"{(\w+)}")


def partial_line(metrics: Mapping[str, Any]) -> str | None:
    """The one line that says a run is partial (up to which swarm time, and why) or has spans no
    recorder heard (a restarted recorder); None for a complete run recorded throughout."""
    gaps = (metrics.get("recorder") or {}).get("unrecorded_spans_s") or []
    unrecorded = ", ".join(f"[{a:.3g}, {b:.3g}] s" for a, b in gaps)
    if not metrics.get("partial"):
        if not gaps:
            return None
        return f"GAPS IN THE RECORDING: no recorder heard swarm time {unrecorded} (interpolated across)"
    until, planned = metrics.get("recorded_until_s"), metrics.get("planned_duration_s")
    line = f"PARTIAL RUN: recorded up to swarm time {_fmt(until, 's')}"
    if planned is not None:
        line += f" of {_fmt(planned, 's')}"
    if gaps:
        line += f", nothing heard in {unrecorded}"
    return f"{line} ({metrics.get('partial_reason', 'reason unknown')})"


def judged_line(metrics: Mapping[str, Any]) -> str | None:
    """The line saying which span and robots a swarm run's verdicts were computed on, when the
    recorder judged less than every robot over the whole run (``recorder.judged``); else None."""
    judged = (metrics.get("recorder") or {}).get("judged")
    if not judged:
        return None
    parts = []
    if judged.get("robots_left_out"):
        parts.append(f"robots {judged['robots_left_out']} left out")
    if judged.get("restarted_not_judged_s"):
        dead = "; ".join(
            f"{i} in " + ", ".join(f"[{a:.3g}, {b:.3g}] s" for a, b in spans)
            for i, spans in judged["restarted_not_judged_s"].items()
        )
        parts.append(f"not judged while restarting: {dead}")
    if judged.get("held_until_first_record_s"):
        held = len(judged["held_until_first_record_s"])
        parts.append(f"{held} robots held at their start until first heard")
    if judged.get("target_filled_s"):
        parts.append("Omega* filled in from its closed form in " + ", ".join(
            f"[{a:.3g}, {b:.3g}] s" for a, b in judged["target_filled_s"]))
    if not parts:
        return None
    t0, t1 = judged["span_s"]
    return f"JUDGED: {judged['robots']} robots over [{t0:.3g}, {t1:.3g}] s; " + "; ".join(parts)


def format_objectives(metrics: Mapping[str, Any], figures_dir: Path | None = None) -> str:
    """The three objectives of Definition 1 (``cgvf.metrics.OBJECTIVES``) as a table: every check on
    its own row with its own PASS/FAIL, each objective with its overall verdict, and the figures."""
    th = metrics.get("thresholds", {})
    rows = []
    for objective in OBJECTIVES:
        values = metrics.get(objective.name, {})
        overall = _verdict(values.get("ok"))
        if len(objective.checks) > 1:
            rows.append((objective.title, "all of:", "", "", overall, objective.figures))
        for check in objective.checks:
            value = _fill(check.value, values) + (f" {check.unit}" if check.unit else "")
            figures = objective.figures if len(objective.checks) == 1 else ""
            verdict = _verdict(values.get(check.ok))
            rows.append((check.label, check.text, value, _fill(check.required, th), verdict, figures))
    header = ("objective", "measure", "value", "required", "result", "figures")
    widths = [max(len(str(r[c])) for r in [header, *rows]) for c in range(len(header))]
    lines = [
        "  ".join(str(cell).ljust(w) for cell, w in zip(row, widths, strict=True)).rstrip()
        for row in [header, *rows]
    ]
    lines.insert(1, "  ".join("-" * w for w in widths))
    partial = partial_line(metrics)
    if partial is not None:
        lines.insert(0, partial)
    judged = judged_line(metrics)
    if judged is not None:
        lines.insert(0 if partial is None else 1, judged)
    when = metrics.get("physical_min_distance_t")
    lines.append(
        f"physical min distance: {_fmt(metrics.get('physical_min_distance_all_time'), 'm')} over the run"
        f"{f' (t = {when:.3g} s)' if isinstance(when, float) else ''}, "
        f"{_fmt(metrics.get('physical_min_distance'), 'm')} in the final window"
    )
    if metrics.get("degeneracy"):
        lines.append(f"warning: {metrics['degeneracy']}")
    ordering = metrics.get("ordering")
    if ordering is not None:
        lines.append(f"final ordering: {ordering}")
    if figures_dir is not None:
        lines.append(f"figures: {figures_dir}/{{{','.join(FIGURES)}}}.png|pdf")
    return "\n".join(lines)
