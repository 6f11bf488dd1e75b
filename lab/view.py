"""``cgvf view``: the swarm in 3-D in a browser, live from Zenoh or replayed from a run directory.

What is drawn: the surface f(Omega) as a wireframe sampled from the scenario's parametrization,
every robot at its position x_i (one colour per robot), the target at f(Omega*), the neighbour
links (pairs with ||Omega_i - Omega_j|| < R, the sensing radius of de_eta), and the progress
line's figures (t, max|phi|, min pair distance) as text and as time series.

The viewer is Rerun's web viewer: ``rerun-sdk`` (the ``view`` extra) embeds the viewer's
WebAssembly in its extension module and serves it over HTTP itself, so it works with no
internet; the data goes to the page over Rerun's gRPC server. The process prints one line
with the URL to open.

Sources:

- ``cgvf view ENDPOINT --scenario FILE`` (or ``cgvf view DIR`` of a running ``cgvf up``, whose
  launch.json names the router): subscribes to ``cgvf/<swarm>/diag/*`` and ``.../target``
  like the recorder. The Zenoh callbacks only keep the latest payload per key (no queue);
  a loop at ``--rate-hz`` decodes that snapshot and draws it. A frame that is late is not
  caught up: the next tick draws the newest state, so a slow browser or machine costs frames,
  never memory or the swarm's time. Malformed messages are dropped and counted.
- ``cgvf view DIR`` of a finished run (trajectory.npz): every frame, subsampled to
  ``--rate-hz`` of swarm time, on the viewer's timeline to scrub through.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
import urllib.parse
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.distance import pdist

from cgvf.types import FloatArray

DEFAULT_RATE_HZ = 15.0
MAX_RATE_HZ = 60.0
TIMELINE = "swarm_time"
PERIODIC_KINDS = ("torus", "sphere", "ellipsoid")
"""Surfaces whose parametrization repeats every 2 pi in both coordinates: sampled over one period."""


class ViewError(ValueError):
    """A user error (bad source, missing scenario, missing extra): one line, exit status 2."""


@dataclass(frozen=True)
class Frame:
    """What one picture of the swarm shows.

    Attributes
    ----------
    t_s : swarm time [s]
    robot_ids : (N,) int
    x_m : (N, 3) robot positions [m] (the swarm frame's first three axes, zero-padded when n = 2)
    omega_rad : (N, 2) virtual coordinates [rad]
    target_m : (3,) f(Omega*) [m], or None before the target is heard
    max_abs_phi_m : largest |phi_i| component over the robots (err_phi) [m]
    min_pair_distance_rad : smallest ||Omega_i - Omega_j|| over all pairs [rad] (inf for one robot)
    """

    t_s: float
    robot_ids: np.ndarray
    x_m: FloatArray
    omega_rad: FloatArray
    target_m: FloatArray | None
    max_abs_phi_m: float
    min_pair_distance_rad: float


def as_xyz(points: FloatArray) -> FloatArray:
    """(N, n) -> (N, 3): the first three coordinates, zero-padded for n = 2."""
    pts = np.asarray(points, dtype=float)
    out = np.zeros((pts.shape[0], 3))
    k = min(3, pts.shape[1])
    out[:, :k] = pts[:, :k]
    return out


def neighbour_pairs(omega_rad: FloatArray, sensing_radius_rad: float) -> list[tuple[int, int]]:
    """Index pairs (i < j) with ||Omega_i - Omega_j|| < R (the neighbour set N_i of de_eta)."""
    omega = np.asarray(omega_rad, dtype=float)
    if len(omega) < 2:
        return []
    i, j = np.triu_indices(len(omega), k=1)
    close = pdist(omega) < sensing_radius_rad
    return list(zip(i[close].tolist(), j[close].tolist(), strict=True))


def min_pair_distance(omega_rad: FloatArray) -> float:
    """Smallest pairwise Omega distance [rad]; inf for fewer than two robots."""
    omega = np.asarray(omega_rad, dtype=float)
    return float(pdist(omega).min()) if len(omega) >= 2 else float("inf")


def surface_wireframe(
    surface: Any,
    omega_min_rad: Sequence[float],
    omega_max_rad: Sequence[float],
    lines: int = 24,
    points: int = 64,
) -> list[FloatArray]:
    """Iso-parameter curves of f over a box of Omega: ``lines`` per coordinate, each (points, 3)."""
    w1 = np.linspace(omega_min_rad[0], omega_max_rad[0], points)
    w2 = np.linspace(omega_min_rad[1], omega_max_rad[1], points)
    strips = []
    for value in np.linspace(omega_min_rad[0], omega_max_rad[0], lines):
        strips.append(as_xyz(surface.evaluate(np.column_stack([np.full(points, value), w2])).f))
    for value in np.linspace(omega_min_rad[1], omega_max_rad[1], lines):
        strips.append(as_xyz(surface.evaluate(np.column_stack([w1, np.full(points, value)])).f))
    return strips


def omega_box(kind: str, omega_rad: FloatArray, margin_rad: float = 1.0) -> tuple[list[float], list[float]]:
    """The Omega box the wireframe covers: one period for periodic surfaces, else the robots' span."""
    if kind in PERIODIC_KINDS:
        return [-np.pi, -np.pi], [np.pi, np.pi]
    omega = np.asarray(omega_rad, dtype=float)
    return list(omega.min(axis=0) - margin_rad), list(omega.max(axis=0) + margin_rad)


def robot_colours(count: int) -> np.ndarray:
    """(count, 3) uint8: saturated, evenly spaced hues, so every robot stands out from the grey surface."""
    import colorsys

    return np.array(
        [
            [round(255 * c) for c in colorsys.hsv_to_rgb((k / max(count, 1)) % 1.0, 0.9, 1.0)]
            for k in range(count)
        ],
        dtype=np.uint8,
    )


def status_text(frame: Frame) -> str:
    """The progress line's figures for one frame."""
    gap = frame.min_pair_distance_rad
    gap_text = f"{gap:.3f} rad" if np.isfinite(gap) else "-"
    return (
        f"t {frame.t_s:.2f} s   robots {len(frame.robot_ids)}   max|phi| {frame.max_abs_phi_m:.2e} m   "
        f"min pair {gap_text}"
    )


# ---------------------------------------------------------------------------------------
# Sources


def replay_frames(run: Any, surface: Any, rate_hz: float) -> Iterator[Frame]:
    """Frames of a run directory (``swarm.rundir.Run``), one per 1 / rate_hz of swarm time."""
    arrays = run.arrays
    t = np.asarray(arrays["t"], dtype=float)
    x, omega, target = arrays["x"], arrays["omega"], arrays["omega_target"]
    phi = _phi(surface, x, omega)
    next_t = -np.inf
    for k in range(len(t)):
        if t[k] < next_t and k != len(t) - 1:
            continue
        next_t = t[k] + 1.0 / rate_hz
        yield Frame(
            t_s=float(t[k]),
            robot_ids=np.asarray(arrays["robot_ids"]),
            x_m=as_xyz(x[k]),
            omega_rad=np.asarray(omega[k], dtype=float),
            target_m=as_xyz(surface.evaluate(np.asarray(target[k], dtype=float)[None, :]).f)[0],
            max_abs_phi_m=float(np.abs(phi[k]).max()),
            min_pair_distance_rad=min_pair_distance(omega[k]),
        )


def _phi(surface: Any, x: FloatArray, omega: FloatArray) -> FloatArray:
    """phi_i = x_i - f(Omega_i) (err_phi) for every sample: (T, N, n)."""
    x = np.asarray(x, dtype=float)
    flat = np.asarray(omega, dtype=float).reshape(-1, 2)
    return x - surface.evaluate(flat).f.reshape(x.shape)


class LiveSnapshot:
    """The newest Diagnostics per robot and the newest TargetState, kept by Zenoh callbacks.

    Callbacks store the raw payload under its key and return: nothing queues, so a viewer that
    draws slower than the swarm publishes only skips states. Decoding happens in :meth:`frame`.
    """

    def __init__(self, surface: Any) -> None:
        from swarm.messages import RejectCounter

        self.surface = surface
        self.rejects = RejectCounter()
        self._lock = threading.Lock()
        self._diag: dict[str, bytes] = {}
        self._target: bytes | None = None
        self._decoded: dict[str, Any] = {}

    def on_diagnostics(self, payload: bytes, key: object) -> None:
        with self._lock:
            self._diag[str(key)] = payload

    def on_target(self, payload: bytes, key: object) -> None:
        with self._lock:
            self._target = payload

    def frame(self) -> Frame | None:
        """Decode the latest samples into a frame; None until some robot was heard."""
        from swarm.messages import Diagnostics, TargetState, decode_or_count

        with self._lock:
            diag, target_payload = dict(self._diag), self._target
            self._diag.clear()
        for key, payload in diag.items():
            msg = decode_or_count(Diagnostics, payload, key, self.rejects)
            previous = self._decoded.get(key)
            # a late (reordered) sample never replaces a newer one
            if msg is not None and (previous is None or msg.t_s >= previous.t_s):
                self._decoded[key] = msg
        target = None
        if target_payload is not None:
            target = decode_or_count(TargetState, target_payload, None, self.rejects)
        if target is not None:
            self._target_omega = np.array(target.omega_rad)
        if not self._decoded:
            return None
        msgs = sorted(self._decoded.values(), key=lambda m: m.robot_id)
        omega = np.array([m.omega for m in msgs], dtype=float)
        target_omega = getattr(self, "_target_omega", None)
        return Frame(
            t_s=max(m.t_s for m in msgs),
            robot_ids=np.array([m.robot_id for m in msgs]),
            x_m=as_xyz(np.array([m.x for m in msgs], dtype=float)),
            omega_rad=omega,
            target_m=None
            if target_omega is None
            else as_xyz(self.surface.evaluate(target_omega[None, :]).f)[0],
            max_abs_phi_m=max(float(np.abs(m.phi).max()) for m in msgs),
            min_pair_distance_rad=min_pair_distance(omega),
        )


def run_live(
    snapshot: LiveSnapshot,
    draw: Callable[[Frame], None],
    rate_hz: float,
    stop: threading.Event,
    clock: Callable[[], float] = time.monotonic,
) -> int:
    """Draw the newest state at most ``rate_hz`` times a second until ``stop``; returns frames drawn.

    A tick that comes late is not made up: the next one is scheduled a period after the last
    draw, and only the newest state is drawn (frames are dropped, never queued).
    """
    period_s = 1.0 / rate_hz
    drawn = 0
    last_t: float | None = None
    while not stop.is_set():
        started = clock()
        frame = snapshot.frame()
        if frame is not None and frame.t_s != last_t:
            draw(frame)
            drawn += 1
            last_t = frame.t_s
        stop.wait(max(0.0, period_s - (clock() - started)))
    return drawn


# ---------------------------------------------------------------------------------------
# The Rerun side


class RerunView:
    """Draws frames into a Rerun recording served to the web viewer (``rerun-sdk``, extra ``view``)."""

    def __init__(
        self, scenario: Any, surface: Any, omega0_rad: FloatArray, application: str = "cgvf"
    ) -> None:
        try:
            import rerun as rr
            import rerun.blueprint as rrb
        except ImportError as exc:
            raise ViewError(
                f"the live view needs rerun-sdk: pip install -e '.[view]' ({str(exc).splitlines()[0]})"
            ) from exc
        self.rr = rr
        self.sensing_radius_rad = float(scenario.law.sensing_radius)
        self.colours = robot_colours(len(scenario.robots.ids))
        self.colour_of = {int(r): self.colours[k] for k, r in enumerate(scenario.robots.ids)}
        self.stream = rr.RecordingStream(application, recording_id=f"{scenario.swarm.id}-{time.time():.0f}")
        self.blueprint = rrb.Blueprint(
            rrb.Horizontal(
                rrb.Spatial3DView(origin="/world", name="swarm"),
                rrb.Vertical(
                    rrb.TextDocumentView(origin="/status", name="status"),
                    rrb.TimeSeriesView(origin="/figures", name="figures"),
                    row_shares=[1, 3],
                ),
                column_shares=[3, 1],
            ),
            collapse_panels=True,
        )
        lo, hi = omega_box(scenario.surface.kind, omega0_rad)
        self._static_surface = surface_wireframe(surface, lo, hi)

    def serve(self, web_port: int, grpc_port: int, memory_limit: str) -> str:
        """Start the gRPC server and the web viewer; returns the URL to open."""
        # rerun-sdk 0.47 renamed serve_grpc to serve_relay (same arguments) and deprecated the old name
        serve_relay = getattr(self.stream, "serve_relay", None) or self.stream.serve_grpc
        uri = serve_relay(
            grpc_port=grpc_port, default_blueprint=self.blueprint, server_memory_limit=memory_limit
        )
        self.rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=uri)
        rr = self.rr
        self.stream.log(
            "world/surface",
            rr.LineStrips3D(
                self._static_surface, colors=[(150, 150, 150, 90)], radii=rr.Radius.ui_points(0.6)
            ),
            static=True,
        )
        return f"http://127.0.0.1:{web_port}/?url={urllib.parse.quote(uri, safe='')}"

    def draw(self, frame: Frame) -> None:
        """Log one frame at its swarm time."""
        rr = self.rr
        s = self.stream
        s.set_time(TIMELINE, duration=frame.t_s)
        colours = np.array(
            [self.colour_of.get(int(r), (255, 255, 255)) for r in frame.robot_ids], dtype=np.uint8
        )
        s.log(
            "world/robots",
            rr.Points3D(
                frame.x_m,
                colors=colours,
                radii=rr.Radius.ui_points(9.0),
                labels=[str(r) for r in frame.robot_ids],
            ),
        )
        pairs = neighbour_pairs(frame.omega_rad, self.sensing_radius_rad)
        s.log(
            "world/links",
            rr.LineStrips3D(
                [frame.x_m[[i, j]] for i, j in pairs],
                colors=[(220, 220, 220)],
                radii=rr.Radius.ui_points(1.0),
            ),
        )
        if frame.target_m is not None:
            s.log(
                "world/target",
                rr.Points3D([frame.target_m], colors=[(255, 255, 255)], radii=rr.Radius.ui_points(14.0)),
            )
        s.log("status", rr.TextDocument(status_text(frame)))
        s.log("figures/max_abs_phi_m", rr.Scalars(frame.max_abs_phi_m))
        if np.isfinite(frame.min_pair_distance_rad):
            s.log("figures/min_pair_distance_rad", rr.Scalars(frame.min_pair_distance_rad))


# ---------------------------------------------------------------------------------------
# Command line


def _rate(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number in (0, {MAX_RATE_HZ:g}], got {text!r}") from None
    if not 0 < value <= MAX_RATE_HZ:
        raise argparse.ArgumentTypeError(f"must be a number in (0, {MAX_RATE_HZ:g}], got {text!r}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags of ``cgvf view``."""
    parser.add_argument(
        "source",
        help="a Zenoh router endpoint (tcp/HOST:PORT, needs --scenario), or a run directory: "
        "replayed if it has trajectory.npz, else followed live through its launch.json",
    )
    from swarm.cli_common import add_common_arguments, add_scenario_arguments

    add_scenario_arguments(
        parser, required=False,
        scenario_help="scenario TOML (needed live from an endpoint; default: the run directory's)",
    )  # fmt: skip
    parser.add_argument(
        "--rate-hz",
        type=_rate,
        default=DEFAULT_RATE_HZ,
        help=f"frames drawn per second (default {DEFAULT_RATE_HZ:g})",
    )
    parser.add_argument(
        "--web-port", type=int, default=None, help="HTTP port of the web viewer (default: a free one)"
    )
    parser.add_argument(
        "--grpc-port", type=int, default=None, help="port of the data server (default: a free one)"
    )
    parser.add_argument(
        "--memory-limit",
        default="512MiB",
        help="data kept for late browsers; the oldest goes first (default 512MiB)",
    )
    add_common_arguments(parser)


def _resolve(args: argparse.Namespace) -> dict[str, Any]:
    """Which source, which scenario, which endpoint; raises ViewError naming the argument."""
    from swarm.rundir import SCENARIO_FILE, TRAJECTORY_FILE
    from swarm.scenario import ScenarioError, load_scenario

    source = str(args.source)
    path = Path(source)
    out: dict[str, Any] = {"replay": None, "endpoint": None}
    scenario_path = args.scenario
    if path.is_dir():
        if (path / TRAJECTORY_FILE).is_file():
            out["replay"] = path
        elif (path / "launch.json").is_file():
            try:
                launch = json.loads((path / "launch.json").read_text())
                out["endpoint"] = str(launch["connect"])
                out["swarm"] = launch.get("swarm")
                # the run's subscribe-only credentials (a path, 0600), when its router wants them
                out["zenoh_config"] = launch.get("zenoh_config")
            except (ValueError, KeyError, TypeError) as exc:
                raise ViewError(
                    f"{path / 'launch.json'}: cannot read its 'connect' endpoint ({exc})"
                ) from exc
        else:
            raise ViewError(
                f"{path}: neither a finished run (no {TRAJECTORY_FILE}) nor a running one (no launch.json)"
            )
        scenario_path = scenario_path or path / SCENARIO_FILE
    elif (
        "/" in source
        and not path.exists()
        and source.split("/", 1)[0] in ("tcp", "udp", "tls", "quic", "unixsock-stream")
    ):
        out["endpoint"] = source
        if scenario_path is None:
            raise ViewError("--scenario: needed to draw the surface when the source is an endpoint")
    else:
        raise ViewError(f"source: {source!r} is neither a run directory nor a Zenoh endpoint (tcp/HOST:PORT)")
    try:
        out["scenario"] = load_scenario(scenario_path, case=args.case)
    except ScenarioError as exc:
        raise ViewError(str(exc).splitlines()[0]) from exc
    if args.swarm:
        out["swarm"] = args.swarm
    out["swarm"] = out.get("swarm") or out["scenario"].swarm.id
    return out


def run_from_args(args: argparse.Namespace) -> int:
    """Handler of ``cgvf view``: serve until SIGINT/SIGTERM (exit 0), 2 on a user error."""
    from swarm.cli_common import setup_logging
    from swarm.zenoh_session import free_tcp_port, init_zenoh_logging

    setup_logging(args, "cgvf-view")
    init_zenoh_logging()  # Zenoh's own warnings and errors into this process's log
    try:
        source = _resolve(args)
        scenario = source["scenario"]
        from swarm.scenario import build_surface, initial_state

        surface = build_surface(scenario)
        run = None
        if source["replay"] is not None:
            from swarm.rundir import RunDirError, read_run

            try:
                run = read_run(source["replay"])
            except RunDirError as exc:
                raise ViewError(str(exc).splitlines()[0]) from exc
            omega0 = np.asarray(run.arrays["omega"][0], dtype=float)
        else:
            omega0 = initial_state(scenario)[1]
        view = RerunView(scenario, surface, omega0)
        try:
            url = view.serve(
                args.web_port or free_tcp_port(), args.grpc_port or free_tcp_port(), args.memory_limit
            )
        except (RuntimeError, ValueError) as exc:  # a port in use, a bad --memory-limit
            raise ViewError(f"cannot serve the viewer: {str(exc).splitlines()[0]}") from exc
    except ViewError as exc:
        sys.stderr.write(f"cgvf view: error: {exc}\n")
        return 2
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    print(f"cgvf view: open {url}", flush=True)
    if run is not None:
        count = 0
        for frame in replay_frames(run, surface, args.rate_hz):
            view.draw(frame)
            count += 1
        print(
            f"cgvf view: {count} frames of {source['replay']} on the {TIMELINE!r} timeline; Ctrl-C ends",
            flush=True,
        )
        stop.wait()
        return 0
    return _serve_live(source, surface, view, args.rate_hz, stop)


def _serve_live(
    source: dict[str, Any], surface: Any, view: RerunView, rate_hz: float, stop: threading.Event
) -> int:
    import zenoh

    from swarm.messages import keys
    from swarm.zenoh_session import zenoh_config

    snapshot = LiveSnapshot(surface)
    swarm = source["swarm"]
    config = zenoh_config(
        mode="client",
        connect=[source["endpoint"]],
        connect_timeout_s=30.0,
        config_file=source.get("zenoh_config"),
    )
    with zenoh.open(config) as session:
        subscribers = [
            session.declare_subscriber(
                keys.diag_all(swarm),
                lambda s: snapshot.on_diagnostics(bytes(s.payload.to_bytes()), s.key_expr),
            ),
            session.declare_subscriber(
                keys.target(swarm), lambda s: snapshot.on_target(bytes(s.payload.to_bytes()), s.key_expr)
            ),
        ]
        print(f"cgvf view: following swarm {swarm!r} at {source['endpoint']}", flush=True)
        try:
            drawn = run_live(snapshot, view.draw, rate_hz, stop)
        finally:
            for subscriber in subscribers:
                subscriber.undeclare()
    print(
        f"cgvf view: {drawn} frames drawn; rejected messages: {snapshot.rejects.as_dict() or 0}", flush=True
    )
    return 0


def register(subparsers: Any) -> None:
    """Add ``cgvf view`` to the ``cgvf`` CLI (lab/cli.py's SUBCOMMANDS table)."""
    parser = subparsers.add_parser(
        "view",
        help="the swarm in 3-D in a browser, live or from a run directory",
        description="The swarm in 3-D in a browser, live from Zenoh or replayed from a run directory.",
    )
    add_arguments(parser)
    parser.set_defaults(func=run_from_args)


def main(argv: Sequence[str] | None = None) -> int:
    """Standalone entry ``cgvf-view`` (same as ``cgvf view``)."""
    from swarm.cli_common import OneLineParser

    parser = OneLineParser(prog="cgvf-view")
    add_arguments(parser)
    return run_from_args(parser.parse_args(argv))
