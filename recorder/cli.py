"""``cgvf-recorder``: record a running swarm and write its run directory.

Subscribes to ``cgvf/<swarm>/diag/*``, ``.../target``, ``.../stats/agent/*`` and, until swarm time
``ROBOT_STATE_UNTIL_S``, ``.../omega/*``; declares the liveliness tokens
``cgvf/<swarm>/alive/recorder/0`` and ``cgvf/<swarm>/ready/recorder/0`` once subscribed (the start
barrier waits for the latter; the epoch is then learnt from the target's announcement unless
``--epoch`` is given, ``swarm.barrier``), so everything from the robots' initial announcements on is
heard; records until swarm time reaches ``--duration-s`` plus ``--linger-s`` or until
SIGINT/SIGTERM, then resamples (``recorder.recorder``) and writes DIR through
``swarm.rundir.write_run``. Exit 0 when the run directory was written, 1 when the recording cannot
make one (the message says why), 4 when it was written but some expected robot was heard fewer than
twice and is missing from it, 2 for bad input (including a DIR another live recorder is writing).

DIR/scenario.toml is written first and every payload goes to DIR/segments as it arrives
(``recorder.segments``), so a recorder killed mid-run leaves a directory ``cgvf report`` rebuilds
(:func:`rebuild_partial`); a recorder started again on the same DIR appends to the log. Stopped by a
signal before the run's end, the recorder writes DIR marked ``"partial": true``.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from swarm.messages import keys
from swarm.verdicts import run_health

from .recorder import InitialStates, Recording, RecordingError, recorder_metrics, resample
from .segments import SegmentWriter, mark_closed

EXIT_INCOMPLETE = 4

ROBOT_STATE_UNTIL_S = 5.0
"""The recorder hears RobotState (N x publish rate samples/s, its largest input) for the initial
announcements and a latency and gap sample over the first seconds only: the trajectory comes from
Diagnostics, so the rest of that stream was work for nothing at N = 50 and 100 (bench/README.md
"Scale": it did not by itself stop the recorder's input from collapsing on a loaded machine)."""


@dataclass(frozen=True)
class RecorderConfig:
    """What the recorder needs: where to listen, until when, where to write."""

    scenario_path: Path
    case: str | None
    swarm_id: str
    epoch_s: float | None
    """None: learn it at the start barrier."""
    out_dir: Path
    end_s: float
    sample_dt_s: float
    robot_ids: tuple[int, ...]
    start_timeout_s: float = 300.0
    robot_state_until_s: float = ROBOT_STATE_UNTIL_S
    """Swarm time [s] after which RobotState is no longer subscribed to (:data:`ROBOT_STATE_UNTIL_S`)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``cgvf-recorder`` (and of ``cgvf recorder``)."""
    from swarm.cli_common import add_common_arguments, add_epoch_arguments, add_flag, add_scenario_arguments
    from swarm.zenoh_session import add_zenoh_arguments

    add_scenario_arguments(parser, scenario_help="resolved scenario TOML (the launcher passes it)")
    add_epoch_arguments(parser)
    parser.add_argument("--out", type=Path, required=True, metavar="DIR", help="run directory to write")
    add_flag(parser, "--duration-s", aliases=("--duration",), type=float, default=None, metavar="S",
             help="swarm time to stop at [s] (default: the scenario's run.duration_s)")
    add_flag(parser, "--linger-s", aliases=("--linger",), type=float, default=1.0, metavar="S",
             help="keep listening this long after --duration-s [s] (default 1)")
    add_common_arguments(parser)
    add_zenoh_arguments(parser, default_mode="client")


def build_parser() -> argparse.ArgumentParser:
    from swarm.cli_common import OneLineParser, plain_text

    parser = OneLineParser(prog="cgvf-recorder", description=plain_text(__doc__.splitlines()[0]))
    add_arguments(parser)
    return parser


def register(subparsers: Any) -> None:
    """Add ``cgvf recorder`` (the same process as ``cgvf-recorder``) to the ``cgvf`` CLI."""
    parser = subparsers.add_parser("recorder", help="record a swarm into a run directory")
    add_arguments(parser)
    parser.set_defaults(func=run_from_args)


def run(
    cfg: RecorderConfig,
    session: Any,
    stop: threading.Event,
    clock: Callable[[], float] = time.time,
    poll_s: float = 0.05,
) -> Recording:
    """Record until ``stop`` is set or swarm time reaches ``cfg.end_s``; return the recording.

    ``clock`` is Unix time [s]; swarm time is ``clock() - cfg.epoch_s`` when the epoch is given,
    else the start barrier's (:class:`swarm.clock.PendingEpochClock`).

    Raises
    ------
    StartTimeout
        When no epoch was announced within ``cfg.start_timeout_s``.
    """
    from swarm.barrier import EpochFollower
    from swarm.clock import PendingEpochClock

    log = SegmentWriter(cfg.out_dir)
    recording = Recording(list(cfg.robot_ids), log=log)
    swarm = cfg.swarm_id
    pending: PendingEpochClock | None = None
    if cfg.epoch_s is None:
        pending = PendingEpochClock(cfg.start_timeout_s)
        swarm_now = pending.now
    else:
        epoch_s = cfg.epoch_s

        def swarm_now() -> float:
            return clock() - epoch_s

    def payload(sample: Any) -> bytes:
        return bytes(sample.payload.to_bytes())

    # Callbacks stay tiny (decode, check, append): the work happens after the run.
    subscribers = [
        session.declare_subscriber(
            keys.diag_all(swarm), lambda s: recording.on_diagnostics(payload(s), s.key_expr)
        ),
        session.declare_subscriber(keys.target(swarm), lambda s: recording.on_target(payload(s), s.key_expr)),
        session.declare_subscriber(
            keys.stats_all(swarm), lambda s: recording.on_stats(payload(s), s.key_expr)
        ),
    ]
    # the full-rate states of either scheme, never the slow copies (agent/neighbourhood.py): each
    # state once, so the recorder's sequence counts stay exact
    states: Any = [
        session.declare_subscriber(
            key, lambda s: recording.on_robot_state(payload(s), s.key_expr, swarm_now())
        )
        for key in (keys.omega_all(swarm), keys.omega_cells_all(swarm))
    ]
    token = session.liveliness().declare_token(keys.alive(swarm, "recorder", 0))
    follower = EpochFollower(session, swarm, pending) if pending is not None else None
    ready = session.liveliness().declare_token(keys.ready(swarm, "recorder", 0))
    try:
        while not stop.is_set() and swarm_now() < cfg.end_s:
            if pending is not None:
                pending.check_start()
            if states is not None and swarm_now() >= cfg.robot_state_until_s:
                for subscriber in states:  # ROBOT_STATE_UNTIL_S: the announcements and a sample are in
                    subscriber.undeclare()
                states = None
            stop.wait(poll_s)
            log.flush_if_due()
    finally:
        if follower is not None:
            follower.close()
        ready.undeclare()
        token.undeclare()
        for subscriber in subscribers if states is None else [*subscribers, *states]:
            subscriber.undeclare()
        log.close()
    return Recording.from_log(log.path, list(cfg.robot_ids))


def initial_states(scenario: Any) -> InitialStates:
    """The scenario's initial states, for holding robots not yet heard (``recorder.recorder``)."""
    import numpy as np

    from cgvf.law import target_rate
    from swarm.scenario import initial_state

    x0, omega0, _ = initial_state(scenario)
    return InitialStates(
        robot_ids=tuple(scenario.robots.ids),
        x0=x0,
        omega0=omega0,
        drift_rad_s=np.asarray(target_rate(scenario.n, scenario.law.m), dtype=float),
        target_omega0=np.asarray(scenario.target.omega0, dtype=float),
    )


def write(
    recording: Recording, scenario: Any, cfg: RecorderConfig, partial_reason: str | None = None
) -> dict[str, Any]:
    """Resample and write the run directory; returns the metrics written (source, recorder, links).

    ``partial_reason`` (the run was cut short: the recorder was stopped or killed) marks
    metrics.json ``"partial": true`` with the reason and ``recorded_until_s``, the swarm time
    the trajectory ends at.
    """
    from swarm.rundir import write_run
    from swarm.scenario import build_surface

    arrays = resample(
        recording, cfg.sample_dt_s, surface=build_surface(scenario), initial=initial_states(scenario)
    )
    metrics = recorder_metrics(recording, arrays)
    metrics["recorder"]["robot_state_heard_until_s"] = cfg.robot_state_until_s
    if partial_reason is not None:
        metrics["partial"] = True
        metrics["partial_reason"] = partial_reason
        metrics["recorded_until_s"] = float(arrays["t"][-1])
        metrics["planned_duration_s"] = float(scenario.run.duration_s)
    metrics["run_health"] = run_health(
        recording.columns(), list(cfg.robot_ids), int(metrics["links"]["missed_deadlines"]),
        scenario.swarm.control_rate_hz, scenario.run.duration_s, scenario.swarm.vehicles == "mavlink",
    )  # fmt: skip
    if scenario.swarm.vehicles == "mavlink":
        metrics["source"] = "swarm-mavlink"  # judged on lagging vehicles (lab.report.MAVLINK_THRESHOLDS)
    write_run(cfg.out_dir, scenario, arrays, metrics)
    return metrics


PARTIAL_REASON_KILLED = (
    "the recorder did not finish (it or its launcher was killed); rebuilt from its segment log"
)
PARTIAL_REASON_LIVE = "the recorder is still recording; rebuilt from its segment log so far"


def rebuild_partial(run_dir: str | Path) -> dict[str, Any]:
    """Rebuild trajectory.npz and metrics.json of a partial run from its segment log.

    For ``cgvf report`` on a directory whose recorder died (``swarm.rundir.is_partial``): every
    record intact on disk is replayed, a torn last one ignored; metrics.json says ``"partial":
    true``. The directory stays partial (a restarted recorder may still append and finish it).

    Raises
    ------
    swarm.rundir.RunDirError
        When scenario.toml is missing or the log holds too little for a trajectory.
    """
    from swarm.rundir import SCENARIO_FILE, RunDirError
    from swarm.scenario import load_scenario

    from .segments import log_path

    path = Path(run_dir)
    if not (path / SCENARIO_FILE).exists():
        raise RunDirError(f"{path / SCENARIO_FILE}: missing (not a run directory?)")
    scenario = load_scenario(path / SCENARIO_FILE)
    recording = Recording.from_log(log_path(path), list(scenario.robots.ids))
    cfg = RecorderConfig(
        scenario_path=path / SCENARIO_FILE, case=None, swarm_id=scenario.swarm.id, epoch_s=None,
        out_dir=path, end_s=scenario.run.duration_s, sample_dt_s=scenario.run.sample_dt_s,
        robot_ids=tuple(scenario.robots.ids),
    )  # fmt: skip
    from .segments import writer_alive

    reason = PARTIAL_REASON_LIVE if writer_alive(path) else PARTIAL_REASON_KILLED
    try:
        return write(recording, scenario, cfg, reason)
    except RecordingError as exc:
        raise RunDirError(f"{log_path(path)}: partial run, no trajectory can be rebuilt: {exc}") from exc


def main(argv: Sequence[str] | None = None) -> int:
    from swarm.procs import enable_stack_dumps

    enable_stack_dumps()
    return run_from_args(build_parser().parse_args(argv))


def run_from_args(args: argparse.Namespace) -> int:
    """Record with parsed arguments; returns the exit status."""
    import zenoh

    from swarm.cli_common import setup_logging
    from swarm.scenario import ScenarioError, load_scenario
    from swarm.zenoh_session import config_from_args, init_zenoh_logging

    setup_logging(args, "recorder")
    init_zenoh_logging()  # Zenoh's own warnings and errors into this process's log
    try:
        scenario = load_scenario(args.scenario, case=args.case)
    except ScenarioError as exc:
        print(f"cgvf-recorder: {exc}", file=sys.stderr)
        return 2
    duration = scenario.run.duration_s if args.duration_s is None else args.duration_s
    cfg = RecorderConfig(
        scenario_path=args.scenario,
        case=args.case,
        swarm_id=args.swarm or scenario.swarm.id,
        epoch_s=args.epoch,
        out_dir=args.out,
        end_s=duration + args.linger_s,
        sample_dt_s=scenario.run.sample_dt_s,
        robot_ids=tuple(scenario.robots.ids),
        start_timeout_s=args.start_timeout_s,
    )
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    from swarm.clock import StartTimeout
    from swarm.rundir import RunDirError, write_scenario

    try:
        # first, so that a recorder killed mid-run leaves a directory cgvf report can read
        write_scenario(cfg.out_dir, scenario)
    except RunDirError as exc:
        print(f"cgvf-recorder: --out: {exc}", file=sys.stderr)
        return 2
    from .segments import SegmentLogBusy

    with zenoh.open(config_from_args(args)) as session:
        try:
            recording = run(cfg, session, stop)
        except StartTimeout as exc:
            print(f"cgvf-recorder: {exc}", file=sys.stderr)
            return 1
        except SegmentLogBusy as exc:
            print(f"cgvf-recorder: --out: {exc}", file=sys.stderr)
            return 2
    partial_reason = None
    if stop.is_set():
        partial_reason = f"the recorder was stopped by a signal before the run's end ({cfg.end_s:g} s)"
    try:
        metrics = write(recording, scenario, cfg, partial_reason)
        mark_closed(cfg.out_dir)
    except RecordingError as exc:
        from swarm.rundir import write_metrics

        # No trajectory, but the counters say why (missed deadlines, gaps, who was heard).
        cfg.out_dir.mkdir(parents=True, exist_ok=True)
        write_metrics(cfg.out_dir, {**recorder_metrics(recording), "recorder_error": str(exc)})
        mark_closed(cfg.out_dir)  # judged: cgvf report would fail the same way again
        print(f"cgvf-recorder: no trajectory written: {exc}; counters in {cfg.out_dir}/metrics.json",
              file=sys.stderr)
        return 1
    summary = metrics["recorder"]
    print(
        f"cgvf-recorder: wrote {cfg.out_dir}: {summary['samples']['diagnostics']} diagnostics samples, "
        f"{summary['gaps_total']} gaps, rejected {summary['rejected'] or 'none'}",
        file=sys.stderr,
    )
    if summary["robots_unrecorded"]:
        print(
            f"cgvf-recorder: incomplete run: robots {summary['robots_unrecorded']} were heard fewer than "
            "twice and are not in the run directory",
            file=sys.stderr,
        )
        return EXIT_INCOMPLETE
    return 0


if __name__ == "__main__":
    sys.exit(main())
