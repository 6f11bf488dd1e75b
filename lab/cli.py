"""The ``cgvf`` command: ``cgvf sim`` and ``cgvf report`` here, the rest registered lazily.

Other subcommands live with their code and are listed in :data:`SUBCOMMANDS` as
``"module:register"``. Only the module of the subcommand being run is imported, so a
missing or broken module (or a slow import such as zenoh) never affects ``cgvf sim``.
A module's ``register(subparsers)`` adds exactly one parser, named as in the table, and
sets ``func=handler`` on it with ``handler(args) -> int`` (the exit status).

Exit status (``cgvf sim`` and ``cgvf up`` alike, ``swarm.verdicts``): 0 every objective met,
1 an objective failed (the barrier r breached included) or the simulation failed; ``--exit-zero``
makes a completed run 0 whatever its verdicts; 2 bad input (scenario, run directory, flags: one
line on stderr, no traceback), 130 interrupted.
"""

from __future__ import annotations

import argparse
import importlib
import math
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from swarm.cli_common import (
    OneLineParser,
    add_common_arguments,
    add_flag,
    add_scenario_arguments,
    add_version_argument,
    setup_logging,
)
from swarm.rundir import RunDirError, write_run
from swarm.scenario import (
    SIM_METHODS,
    Scenario,
    ScenarioError,
    build_law_params,
    build_surface,
    initial_state,
    load_scenario,
)
from swarm.verdicts import objectives_met, run_exit_code

from .progress import ProgressLine

SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "up": ("lab.launcher:register", "run the multi-process swarm on this machine"),
    "check": ("lab.check:register", "speeds and accelerations a scenario demands vs the vehicles' limits"),
    "sweep": ("lab.sweep:register", "sweep link delay, loss, jitter and bursts, seeds per cell"),
    "router": ("lab.router:register", "the Zenoh router every process meets at"),
    "recorder": ("recorder.cli:register", "record a swarm's messages into a run directory"),
    "inspect": ("bridge.inspect:register", "MAVLink setpoints, acks and rejections per vehicle (tlogs)"),
    "view": ("lab.view:register", "the swarm in 3-D in a browser, live or from a run directory"),
    "agent": ("agent.cli:register", "one robot's controller"),
    "target": ("target.cli:register", "the virtual target"),
    "bridge": ("bridge.cli:register", "Zenoh <-> MAVLink bridge for vehicles"),
    "simhost": ("simhost.cli:register", "kinematic vehicles speaking MAVLink 2 over UDP"),
    "compose": ("lab.compose:register", "a Docker Compose file: a service for every process of a run"),
}
"""name -> ("module:register", one-line help). Add a line to add a subcommand."""

USER_ERRORS: tuple[type[Exception], ...] = (ScenarioError, RunDirError)
"""Errors caused by the user's input: reported in one line, exit status 2."""


_OneLineParser = OneLineParser
"""The parser of every ``cgvf`` subcommand (swarm.cli_common): a usage error is one line, exit 2."""


# ---------------------------------------------------------------------------------------
# cgvf sim


def _progress_text(
    t: float, duration_s: float, info: dict[str, Any], started: float, clock: Callable[[], float]
) -> str:
    gap = info.get("min_pair_distance")
    gap_text = f"{gap:.4f}" if isinstance(gap, float) and math.isfinite(gap) else "-"
    phi = info.get("max_abs_phi")
    phi_text = f"max|phi| {phi:.2e} m  " if isinstance(phi, float) and math.isfinite(phi) else ""
    return (
        f"sim t = {t:7.2f} / {duration_s:g} s  {phi_text}min pair distance {gap_text} rad  "
        f"wall {clock() - started:6.1f} s"
    )


def degeneracy_ahead(scenario: Scenario, omega0: Any) -> str | None:
    """Before a run: a warning when the initial states or the formation's path (around Omega*(t)
    over the run) come near a degenerate point of the surface's parametrization
    (``cgvf.diagnostics.path_degeneracy``), else None."""
    from cgvf.diagnostics import path_degeneracy
    from cgvf.law import target_rate

    law = scenario.law
    return path_degeneracy(
        build_surface(scenario),
        np.asarray(omega0, dtype=float),
        np.asarray(scenario.target.omega0, dtype=float),
        target_rate(scenario.n, law.m),
        scenario.run.duration_s,
        law.sensing_radius,
    )


def run_sim(
    scenario: Scenario,
    out_dir: Path,
    *,
    report: bool = True,
    progress: ProgressLine | None = None,
    clock: Callable[[], float] = time.monotonic,
    stdout: Any = None,
) -> dict[str, Any]:
    """Simulate a scenario with the reference simulator, write the run directory, report on it.

    Returns the metrics (as written to ``out_dir/metrics.json``).
    """
    from cgvf.estimator import build_graph
    from cgvf.simulate import EstimatorSetup, simulate

    from .report import format_objectives, make_report

    stdout = sys.stdout if stdout is None else stdout
    surface = build_surface(scenario)
    params = build_law_params(scenario)
    x0, omega0, init_report = initial_state(scenario)
    print(
        f"{scenario.name}{f' [{scenario.case}]' if scenario.case else ''}: {scenario.robots.count} robots, "
        f"{scenario.surface.kind} in R^{scenario.n}, {scenario.run.duration_s:g} s, {scenario.run.method}",
        file=stdout,
    )
    print(init_report, file=stdout)
    ahead = degeneracy_ahead(scenario, omega0)
    if ahead is not None:
        print(f"warning: {ahead}", file=stdout)
    ids = scenario.robots.ids
    estimator = None
    if not scenario.target.heard_by_all:
        index = {robot: i for i, robot in enumerate(ids)}
        graph: Any = scenario.estimator.graph
        if not isinstance(graph, str):
            graph = [(index[i], index[j]) for i, j in graph]
        pinned = np.zeros(len(ids), dtype=bool)
        pinned[[index[i] for i in scenario.target.heard_by]] = True
        # robots that do not hear the target start by believing it is where they are
        estimator = EstimatorSetup(pinned, build_graph(graph, len(ids)), scenario.estimator.gain, None)
    started = clock()
    duration = scenario.run.duration_s

    def on_progress(t: float, info: dict[str, Any]) -> None:
        if progress is not None:
            progress.update(_progress_text(t, duration, info, started, clock))

    run = scenario.run
    try:
        result = simulate(
            surface,
            params,
            x0,
            omega0,
            duration,
            target_omega0=np.array(scenario.target.omega0),
            sample_dt_s=run.sample_dt_s,
            estimator=estimator,
            method=run.method,
            fixed_step_s=run.fixed_step_s,
            rtol=run.rtol,
            atol=run.atol,
            progress=on_progress,
        )
    finally:
        if progress is not None:
            progress.finish()
    wall_s = clock() - started
    arrays = result.trajectory_arrays()
    arrays["robot_ids"] = np.array(ids, dtype=np.int64)
    write_run(out_dir, scenario, arrays, {"source": "sim"})
    extra = {
        "source": "sim",
        "simulator": {**result.stats, "wall_time_s": wall_s},
        "degeneracy_ahead": ahead,
    }
    metrics = make_report(out_dir, figures=report, extra=extra)
    print(format_objectives(metrics, figures_dir=out_dir / "figures" if report else None), file=stdout)
    print(f"run directory: {out_dir}  (simulated {duration:g} s in {wall_s:.1f} s wall)", file=stdout)
    return metrics


def _cmd_sim(args: argparse.Namespace) -> int:
    setup_logging(args, "cgvf-sim")
    overrides: dict[str, Any] = {}
    if args.duration_s is not None:
        overrides["run.duration_s"] = args.duration_s
    if args.seed is not None:
        overrides["robots.seed"] = args.seed
    if args.method is not None:
        overrides["run.method"] = args.method
    if args.allow_hooks:
        overrides["surface.allow_hook"] = True
    scenario = load_scenario(args.scenario, case=args.case, overrides=overrides)
    try:  # before the simulation, not after it: a bad --out must not cost a run
        Path(args.out).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RunDirError(f"--out: cannot create run directory {str(args.out)!r}: {exc.strerror}") from exc
    metrics = run_sim(scenario, Path(args.out), report=not args.no_report, progress=ProgressLine())
    return run_exit_code(metrics, exit_zero=args.exit_zero)


def _cmd_report(args: argparse.Namespace) -> int:
    from swarm.rundir import read_run

    from .report import format_objectives, make_report, write_case_comparison

    setup_logging(args, "cgvf-report")
    dirs = [Path(d) for d in args.dir]
    if args.out is not None and len(dirs) < 2:
        raise RunDirError("--out: only with two or more run directories (where their comparison goes)")
    ok = True
    for directory in dirs:
        metrics = make_report(directory, figures=not args.no_figures)
        if len(dirs) > 1:
            print(f"== {directory}")
        print(format_objectives(metrics, figures_dir=None if args.no_figures else directory / "figures"))
        ok = ok and objectives_met(metrics)
    if args.animate is not None:
        if len(dirs) > 1:
            raise RunDirError("--animate: one run directory at a time")
        from .animate import AnimationError, write_animation

        directory = dirs[0]
        target = Path(args.animate) if args.animate else directory / "figures" / "animation.mp4"
        try:
            path, frames = write_animation(directory, target, fps=args.fps, speed=args.speed)
        except AnimationError as exc:
            sys.stderr.write(f"cgvf report: error: {exc}\n")
            return 2
        print(f"animation: {path} ({frames} frames at {args.fps:g} fps, {args.speed:g}x swarm time)")
    if len(dirs) > 1 and not args.no_figures:
        out = args.out if args.out is not None else dirs[0] / "figures"
        written = write_case_comparison([read_run(d) for d in dirs], out)
        print(f"side by side (the paper's Fig. 2): {written[0]}")
    return 0 if ok else 1


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number > 0, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a number > 0, got {text!r}")
    return value


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text!r}")
    return value


def _add_sim(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "sim",
        help="run the reference simulator on a scenario and report",
        description="Run the reference simulator (exact neighbour knowledge) and write a "
        "run directory: scenario.toml, trajectory.npz, metrics.json, figures/.",
    )
    add_scenario_arguments(p, positional=True, swarm=False)
    p.add_argument("--out", required=True, type=Path, metavar="DIR", help="run directory to write")
    add_flag(p, "--duration-s", aliases=("--duration",), type=_positive_float, metavar="S",
             help="override run.duration_s [s]")
    p.add_argument("--seed", type=_seed, help="override robots.seed")
    p.add_argument(
        "--allow-hooks", action="store_true", help="run a surface.hook (Python code named by the scenario)"
    )
    p.add_argument("--method", choices=SIM_METHODS,
                   help="override run.method (the scenario's default: BDF): one of scipy's solve_ivp "
                        "methods, or fixed (a fixed step)")
    p.add_argument("--no-report", action="store_true", help="write metrics.json but no figures")
    p.add_argument(
        "--exit-zero",
        action="store_true",
        help="exit 0 whenever the run completed, even if an objective failed",
    )
    add_common_arguments(p)
    p.set_defaults(func=_cmd_sim)


def _add_report(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "report", help="figures, metrics.json and the objectives table of a run directory"
    )
    p.add_argument(
        "dir", type=Path, nargs="+",
        help="run directory (written by cgvf sim or by the swarm's recorder); with two or more, also "
        "their figures side by side, e.g. case1 and case2 as the paper's Fig. 2",
    )  # fmt: skip
    p.add_argument("--out", type=Path, default=None,
                   help="directory for the side-by-side figure (default: the first run's figures/)")
    p.add_argument("--no-figures", action="store_true",
                   help="metrics.json and the objectives table only (the figures take seconds per run)")
    p.add_argument(
        "--animate", nargs="?", const="", default=None, metavar="FILE",
        help="also write the run as a video: FILE.mp4 or FILE.gif (default DIR/figures/animation.mp4)",
    )  # fmt: skip
    p.add_argument("--fps", type=_positive_float, default=15.0, help="video frames per second (default 15)")
    p.add_argument(
        "--speed", type=_positive_float, default=4.0, help="swarm seconds per video second (default 4)"
    )
    add_common_arguments(p)
    p.set_defaults(func=_cmd_report)


# ---------------------------------------------------------------------------------------
# Parser and entry point


class SubcommandUnavailable(ImportError):
    """A subcommand's module (or its ``register``) cannot be imported in this installation."""


def _load_register(name: str) -> Callable[[Any], None]:
    module_name, _, function = SUBCOMMANDS[name][0].partition(":")
    try:
        register: Callable[[Any], None] = getattr(importlib.import_module(module_name), function)
    except (ImportError, AttributeError) as exc:
        raise SubcommandUnavailable(str(exc).splitlines()[0] if str(exc) else type(exc).__name__) from exc
    return register


def build_parser(selected: str | None = None) -> argparse.ArgumentParser:
    """The ``cgvf`` parser; only the ``selected`` external subcommand's module is imported.

    Raises
    ------
    SubcommandUnavailable
        If ``selected`` names a subcommand whose module cannot be imported.
    """
    parser = _OneLineParser(
        prog="cgvf", description="Coordinated guiding vector fields for robot swarms on surfaces."
    )
    add_version_argument(parser)
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_OneLineParser)
    subparsers.required = True
    _add_sim(subparsers)
    _add_report(subparsers)
    for name, (_target, help_text) in SUBCOMMANDS.items():
        if name == selected:
            _load_register(name)(subparsers)
        else:
            # listed for --help only; when run, this name is the selected one and registers itself
            subparsers.add_parser(name, help=help_text)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Parse, dispatch, and turn domain errors into one-line messages with exit status 2."""
    from swarm.procs import enable_stack_dumps

    enable_stack_dumps()
    args_list = list(sys.argv[1:] if argv is None else argv)
    selected = next((a for a in args_list if not a.startswith("-")), None)
    try:
        parser = build_parser(selected if selected in SUBCOMMANDS else None)
    except SubcommandUnavailable as exc:
        sys.stderr.write(f"cgvf {selected}: not available in this installation ({exc})\n")
        return 2
    args = parser.parse_args(args_list)
    try:
        return int(args.func(args))
    except USER_ERRORS as exc:
        sys.stderr.write(f"cgvf {args.command}: error: {str(exc).splitlines()[0]}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write(f"cgvf {args.command}: interrupted\n")
        return 130
    except Exception as exc:
        from cgvf.simulate import SimulationError

        if isinstance(exc, SimulationError):
            sys.stderr.write(f"cgvf {args.command}: simulation failed: {str(exc).splitlines()[0]}\n")
            return 1
        raise


if __name__ == "__main__":
    raise SystemExit(main())
