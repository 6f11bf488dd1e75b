"""`cgvf view`'s pure parts (neighbour links, wireframe, frames of a run, the live snapshot) and
`cgvf report --animate` on a short real simulation: frame count, frames that differ, bad input."""

from __future__ import annotations

import io
import threading
from pathlib import Path

import numpy as np
import pytest

from lab.cli import main as cgvf
from lab.cli import run_sim
from lab.view import (
    LiveSnapshot,
    neighbour_pairs,
    omega_box,
    replay_frames,
    robot_colours,
    run_live,
    surface_wireframe,
)
from swarm.messages import Diagnostics, TargetState
from swarm.rundir import read_run
from swarm.scenario import build_surface, loads_scenario

SMALL = """
name = "small"
[surface]
kind = "torus"
[robots]
count = 5
seed = 3
[run]
duration_s = 2.0
sample_dt_s = 0.1
metrics_window_s = 1.0
"""


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("run")
    run_sim(loads_scenario(SMALL), out, report=False, stdout=io.StringIO())
    return out


def test_neighbour_pairs_are_the_pairs_within_r() -> None:
    omega = np.array([[0.0, 0.0], [0.5, 0.0], [0.0, 0.59], [3.0, 3.0]])
    assert neighbour_pairs(omega, 0.6) == [(0, 1), (0, 2)]  # (1, 2) is 0.77 apart, robot 3 alone
    assert neighbour_pairs(omega[:1], 0.6) == []


def test_wireframe_lies_on_the_surface() -> None:
    surface = build_surface(loads_scenario(SMALL))
    lo, hi = omega_box("torus", np.zeros((1, 2)))
    strips = surface_wireframe(surface, lo, hi, lines=6, points=10)
    assert len(strips) == 12 and all(s.shape == (10, 3) for s in strips)
    radius = np.hypot(np.hypot(strips[0][:, 0], strips[0][:, 1]) - 6.0, strips[0][:, 2])
    assert np.allclose(radius, 2.0)  # the torus's tube, a = 6, b = 2


def test_robot_colours_are_distinct_and_saturated() -> None:
    colours = robot_colours(22).astype(int)
    assert len({tuple(c) for c in colours}) == 22
    assert np.all(colours.max(axis=1) - colours.min(axis=1) > 150)  # far from the grey surface


def test_replay_frames_follow_the_run(sim_run: Path) -> None:
    run = read_run(sim_run)
    surface = build_surface(run.scenario)
    frames = list(replay_frames(run, surface, rate_hz=5.0))
    assert [round(f.t_s, 6) for f in frames] == [0.0, 0.2, 0.4, 0.6, 0.8, 1.0, 1.2, 1.4, 1.6, 1.8, 2.0]
    assert all(f.x_m.shape == (5, 3) and f.target_m is not None for f in frames)
    assert frames[0].max_abs_phi_m > frames[-1].max_abs_phi_m  # converging onto the surface
    assert frames[0].min_pair_distance_rad == pytest.approx(
        float(run.arrays["min_pair_distance"][0]), rel=1e-6
    )


def _diag(robot_id: int, seq: int, t_s: float, omega: tuple[float, float]) -> Diagnostics:
    return Diagnostics(
        robot_id=robot_id, seq=seq, t_s=t_s, x=(7.0, 0.0, 0.0), omega=omega, omega_hat=(0.0, 0.0),
        omega_rate=(0.0, 0.0), phi=(0.5, -0.25, 0.0), eta=(0.0, 0.0), u=(0.0, 0.0, 0.0),
        min_neighbour_distance=float("inf"), neighbour_ids=(), missed_deadlines=0, link_dropped=0,
        link_delayed=0, rx_rejected=0, t_compute_s=0.0,
    )  # fmt: skip


def test_live_snapshot_keeps_only_the_newest_and_counts_garbage() -> None:
    surface = build_surface(loads_scenario(SMALL))
    snap = LiveSnapshot(surface)
    assert snap.frame() is None
    for seq in range(50):  # a burst: only the last sample per robot survives, nothing queues
        snap.on_diagnostics(_diag(1, seq, seq * 0.02, (0.0, 0.0)).to_bytes(), "cgvf/s/diag/1")
    snap.on_diagnostics(_diag(2, 0, 0.5, (0.3, 0.0)).to_bytes(), "cgvf/s/diag/2")
    snap.on_diagnostics(b"CG\x01garbage", "cgvf/s/diag/3")
    snap.on_target(TargetState(0, 0.9, (0.0, 0.0), (0.0, 0.0)).to_bytes(), "cgvf/s/target")
    frame = snap.frame()
    assert frame is not None
    assert frame.robot_ids.tolist() == [1, 2] and frame.t_s == pytest.approx(0.98)
    assert frame.min_pair_distance_rad == pytest.approx(0.3) and frame.max_abs_phi_m == 0.5
    assert np.allclose(frame.target_m, [8.0, 0.0, 0.0])  # f(0, 0) on the (6, 2) torus
    assert snap.rejects.total == 1


def test_run_live_draws_at_most_once_per_new_state() -> None:
    surface = build_surface(loads_scenario(SMALL))
    snap = LiveSnapshot(surface)
    stop = threading.Event()
    drawn: list[float] = []

    def draw(frame: object) -> None:
        drawn.append(frame.t_s)  # type: ignore[attr-defined]
        if len(drawn) == 1:
            snap.on_diagnostics(_diag(1, 1, 0.1, (0.0, 0.0)).to_bytes(), "cgvf/s/diag/1")
        elif len(drawn) == 2:
            stop.set()

    snap.on_diagnostics(_diag(1, 0, 0.0, (0.0, 0.0)).to_bytes(), "cgvf/s/diag/1")
    timer = threading.Timer(10.0, stop.set)  # a bound, should the loop never draw twice
    timer.start()
    try:
        assert run_live(snap, draw, 50.0, stop) == 2
    finally:
        timer.cancel()
    assert drawn == [0.0, 0.1]


def test_view_user_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cgvf(["view", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "neither a finished run" in err
    assert cgvf(["view", "tcp/127.0.0.1:7447"]) == 2
    assert "--scenario" in capsys.readouterr().err
    assert cgvf(["view", "runs/nothere-at-all"]) == 2
    assert "neither a run directory nor a Zenoh endpoint" in capsys.readouterr().err


@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_animation_has_the_expected_frames_and_they_differ(
    sim_run: Path, tmp_path: Path, suffix: str
) -> None:
    from lab.animate import frame_indices, write_animation

    if suffix == ".mp4":
        pytest.importorskip("imageio_ffmpeg", reason="the view extra is not installed")
    t = read_run(sim_run).arrays["t"]
    assert frame_indices(t, fps=10.0, speed=1.0).tolist() == list(range(0, 21, 1))
    assert frame_indices(t, fps=5.0, speed=1.0).tolist() == list(range(0, 21, 2))
    assert frame_indices(t, fps=2.5, speed=1.0).tolist() == list(range(0, 21, 4))
    # 6 frames, not 11: each is a 3-D figure drawn, most of this test's cost; 6 show the same
    path, written = write_animation(sim_run, tmp_path / f"run{suffix}", fps=2.5, speed=1.0, dpi=50)
    assert written == 6 and path.stat().st_size > 0
    frames = _read_frames(path)
    assert len(frames) == 6
    assert all(f.shape == frames[0].shape for f in frames)
    changed = [
        np.mean(np.abs(a.astype(int) - b.astype(int))) for a, b in zip(frames, frames[1:], strict=False)
    ]
    assert min(changed) > 0  # every frame shows a new instant (the title's time at least)


def _read_frames(path: Path) -> list[np.ndarray]:
    if path.suffix == ".gif":
        from PIL import Image, ImageSequence

        with Image.open(path) as image:
            return [np.asarray(frame.convert("RGB")) for frame in ImageSequence.Iterator(image)]
    import subprocess

    import imageio_ffmpeg
    from PIL import Image

    # ffmpeg (the one imageio-ffmpeg ships) decodes to PNG files: imageio-ffmpeg's own frame
    # reader leaves its pipes to the garbage collector (a ResourceWarning, an error here)
    frames_dir = path.parent / f"{path.stem}_frames"
    frames_dir.mkdir()
    subprocess.run(
        [imageio_ffmpeg.get_ffmpeg_exe(), "-i", str(path), str(frames_dir / "%05d.png")],
        check=True,
        timeout=120,
    )
    frames = []
    for png in sorted(frames_dir.glob("*.png")):
        with Image.open(png) as image:
            frames.append(np.asarray(image.convert("RGB")))
    return frames


def test_report_animate_flag(sim_run: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = cgvf(["report", str(sim_run), "--animate", str(sim_run / "a.gif"), "--fps", "2", "--speed", "1"])
    assert code in (0, 1)  # the verdict of a 2 s run; the animation is written either way
    assert "animation:" in capsys.readouterr().out and (sim_run / "a.gif").is_file()
    assert cgvf(["report", str(sim_run), "--animate", str(sim_run / "a.avi")]) == 2
    assert "must end in .mp4 or .gif" in capsys.readouterr().err


def test_a_late_sample_never_replaces_a_newer_one() -> None:
    snap = LiveSnapshot(build_surface(loads_scenario(SMALL)))
    snap.on_diagnostics(_diag(1, 5, 1.0, (0.0, 0.0)).to_bytes(), "cgvf/s/diag/1")
    assert snap.frame().t_s == 1.0  # type: ignore[union-attr]
    snap.on_diagnostics(_diag(1, 4, 0.8, (0.0, 0.0)).to_bytes(), "cgvf/s/diag/1")  # reordered by the link
    assert snap.frame().t_s == 1.0  # type: ignore[union-attr]


def test_view_port_in_use_is_one_line(sim_run: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("rerun", reason="the view extra is not installed")
    import socket

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        assert cgvf(["view", str(sim_run), "--grpc-port", str(port)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot serve the viewer" in err


def test_up_view_flag_reaches_the_config() -> None:
    import argparse

    from lab.launcher import add_up_arguments, config_from_args

    parser = argparse.ArgumentParser()
    add_up_arguments(parser)
    assert config_from_args(parser.parse_args(["s.toml", "--out", "d", "--view"])).view
    assert not config_from_args(parser.parse_args(["s.toml", "--out", "d"])).view
