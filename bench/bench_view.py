"""What ``cgvf view`` costs per frame, against the period it has at its rate, and ``--animate`` per frame.

Per robot count: decoding the newest Diagnostics of every robot (``LiveSnapshot.frame``) and
logging the frame to Rerun's gRPC server (``RerunView.draw``, no browser attached), median of
many frames; the ratio to the 1 / 15 Hz period says how much of one core the live view takes.
Then the animation writer's time per frame (matplotlib 3-D, Agg) for a short simulated run.
Run: ``.venv/bin/python -m bench.bench_view`` (needs the ``view`` extra).
"""

from __future__ import annotations

import io
import statistics
import tempfile
import time
from pathlib import Path

RATE_HZ = 15.0


def _scenario_text(count: int) -> str:
    return f"""
name = "bench-view"
[surface]
kind = "torus"
[robots]
count = {count}
seed = 1
omega_spread_rad = {2.0 if count <= 22 else 6.0}
[run]
duration_s = 2.0
sample_dt_s = 0.05
metrics_window_s = 1.0
"""


def bench_draw(count: int, frames: int = 200) -> tuple[float, float]:
    """(median decode ms, median draw ms) per frame for ``count`` robots."""
    from lab.view import LiveSnapshot, RerunView
    from swarm.messages import Diagnostics
    from swarm.scenario import build_surface, initial_state, loads_scenario
    from swarm.zenoh_session import free_tcp_port

    scenario = loads_scenario(_scenario_text(count))
    surface = build_surface(scenario)
    x0, omega0, _ = initial_state(scenario)
    view = RerunView(scenario, surface, omega0)
    view.serve(free_tcp_port(), free_tcp_port(), "64MiB")
    snapshot = LiveSnapshot(surface)
    decode_ms, draw_ms = [], []
    for k in range(frames):
        for i, robot in enumerate(scenario.robots.ids):
            msg = Diagnostics(
                robot_id=robot, seq=k, t_s=0.05 * k, x=tuple(x0[i]), omega=tuple(omega0[i] + 0.001 * k),
                omega_hat=(0.0, 0.0), omega_rate=(0.0, 0.0), phi=(0.1, 0.0, 0.0), eta=(0.0, 0.0),
                u=(0.0, 0.0, 0.0), min_neighbour_distance=0.5, neighbour_ids=(),
            )  # fmt: skip
            snapshot.on_diagnostics(msg.to_bytes(), f"cgvf/demo/diag/{robot}")
        started = time.perf_counter()
        frame = snapshot.frame()
        decoded = time.perf_counter()
        assert frame is not None
        view.draw(frame)
        drawn = time.perf_counter()
        decode_ms.append(1e3 * (decoded - started))
        draw_ms.append(1e3 * (drawn - decoded))
    view.stream.disconnect()
    return statistics.median(decode_ms), statistics.median(draw_ms)


def bench_animate() -> tuple[int, float]:
    """(frames, ms per frame) of ``write_animation`` (GIF) for a 2 s run of 22 robots."""
    from lab.animate import write_animation
    from lab.cli import run_sim
    from swarm.scenario import loads_scenario

    with tempfile.TemporaryDirectory() as tmp:
        run_sim(loads_scenario(_scenario_text(22)), Path(tmp), report=False, stdout=io.StringIO())
        started = time.perf_counter()
        _, frames = write_animation(Path(tmp), Path(tmp) / "a.gif", fps=15.0, speed=1.0)
        return frames, 1e3 * (time.perf_counter() - started) / frames


def main() -> None:
    period_ms = 1e3 / RATE_HZ
    print(f"cgvf view, per frame (period at {RATE_HZ:g} Hz: {period_ms:.1f} ms)")
    print("| robots | decode ms | draw ms | (decode + draw) / period |")
    print("|---:|---:|---:|---:|")
    for count in (22, 100):
        decode, draw = bench_draw(count)
        print(f"| {count} | {decode:.2f} | {draw:.2f} | {(decode + draw) / period_ms:.3f} |")
    frames, per_frame_ms = bench_animate()
    print(f"cgvf report --animate: {frames} frames, {per_frame_ms:.0f} ms per frame (22 robots, GIF)")


if __name__ == "__main__":
    main()
