"""``cgvf report DIR --animate``: a run as a video, the robots on the surface over time.

One frame per ``speed / fps`` seconds of swarm time (the run plays ``speed`` times faster than it
ran), each the robots at their positions x_i over a wireframe of f, the target at f(Omega*),
and the title giving the time, the smallest pairwise Omega distance and max|phi|.

MP4 (H.264) through the ffmpeg binary that the ``imageio-ffmpeg`` wheel ships (extra ``view``),
or GIF through Pillow (a matplotlib dependency, so always there); the suffix of the output
path chooses.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from cgvf.types import FloatArray

FORMATS = (".mp4", ".gif")


class AnimationError(ValueError):
    """A user error (bad path suffix, fps, missing ffmpeg): one line, exit status 2."""


def frame_indices(t_s: FloatArray, fps: float, speed: float) -> np.ndarray:
    """Sample index shown in each video frame: one every ``speed / fps`` s of swarm time, nearest sample.

    The first frame is the first sample and the last frame lies within one frame step of the end.
    """
    t = np.asarray(t_s, dtype=float)
    step_s = speed / fps
    count = int(math.floor((t[-1] - t[0]) / step_s + 1e-9)) + 1
    wanted = t[0] + step_s * np.arange(count)
    index = np.clip(np.searchsorted(t, wanted), 0, len(t) - 1)
    left = np.clip(index - 1, 0, len(t) - 1)
    nearer_left = np.abs(t[left] - wanted) < np.abs(t[index] - wanted)
    return np.where(nearer_left, left, index)


def _render(run: Any, surface: Any, indices: np.ndarray, dpi: int) -> Iterator[np.ndarray]:
    """RGB frames (H, W, 3) uint8, one per index, from one reused matplotlib figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .view import as_xyz, min_pair_distance, omega_box

    x = np.asarray(run.arrays["x"], dtype=float)
    omega = np.asarray(run.arrays["omega"], dtype=float)
    target = np.asarray(run.arrays["omega_target"], dtype=float)
    t = np.asarray(run.arrays["t"], dtype=float)
    count = x.shape[1]
    colours = matplotlib.colormaps["turbo"](np.linspace(0.05, 0.95, max(count, 1)))
    lo, hi = omega_box(run.scenario.surface.kind, omega[0])
    w1, w2 = np.meshgrid(np.linspace(lo[0], hi[0], 40), np.linspace(lo[1], hi[1], 40), indexing="ij")
    mesh = as_xyz(surface.evaluate(np.column_stack([w1.ravel(), w2.ravel()])).f).reshape(40, 40, 3)
    all_xyz = as_xyz(x.reshape(-1, x.shape[2]))
    every = np.concatenate([all_xyz, mesh.reshape(-1, 3)])
    fig = plt.figure(figsize=(6.4, 5.4), dpi=dpi)
    try:
        ax = fig.add_subplot(projection="3d")
        ax.plot_wireframe(mesh[..., 0], mesh[..., 1], mesh[..., 2], color="0.6", alpha=0.35, linewidth=0.4)
        lows, highs = np.nanmin(every, axis=0), np.nanmax(every, axis=0)
        ax.set(xlim=(lows[0], highs[0]), ylim=(lows[1], highs[1]), zlim=(lows[2], highs[2]))
        ax.set_box_aspect(tuple(np.maximum(highs - lows, 1e-6 + 0.05 * (highs - lows).max())))
        ax.set(xlabel="$x_1$ [m]", ylabel="$x_2$ [m]", zlabel="$x_3$ [m]")
        first = as_xyz(x[indices[0]])
        robots = ax.scatter(first[:, 0], first[:, 1], first[:, 2], c=colours, s=22, depthshade=False)
        goal = as_xyz(surface.evaluate(target[indices[0]][None, :]).f)
        (marker,) = ax.plot(goal[:, 0], goal[:, 1], goal[:, 2], "k*", markersize=12)
        title = ax.set_title("")
        for k in indices:
            xyz = as_xyz(x[k])
            robots._offsets3d = (xyz[:, 0], xyz[:, 1], xyz[:, 2])
            goal = as_xyz(surface.evaluate(target[k][None, :]).f)
            marker.set_data_3d(goal[:, 0], goal[:, 1], goal[:, 2])
            phi = float(np.abs(x[k] - surface.evaluate(omega[k]).f).max())
            gap = min_pair_distance(omega[k])
            title.set_text(f"t = {t[k]:6.2f} s   min pair distance {gap:.3f} rad   max|phi| {phi:.2e} m")
            fig.canvas.draw()
            yield np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    finally:
        plt.close(fig)


def write_animation(
    run_dir: str | Path, out_path: str | Path, fps: float = 15.0, speed: float = 4.0, dpi: int = 100
) -> tuple[Path, int]:
    """Write the run in ``run_dir`` as ``out_path`` (.mp4 or .gif); returns (path, frames written).

    Raises
    ------
    AnimationError
        On a bad suffix, fps or speed, or an MP4 without imageio-ffmpeg.
    swarm.rundir.RunDirError
        If ``run_dir`` is not a readable run directory.
    """
    from swarm.rundir import read_run
    from swarm.scenario import build_surface

    out_path = Path(out_path)
    suffix = out_path.suffix.lower()
    if suffix not in FORMATS:
        raise AnimationError(f"--animate: the file must end in {' or '.join(FORMATS)}, got {out_path.name!r}")
    if not (math.isfinite(fps) and 0 < fps <= 120):
        raise AnimationError(f"--fps: must be in (0, 120], got {fps:g}")
    if not (math.isfinite(speed) and speed > 0):
        raise AnimationError(f"--speed: must be > 0, got {speed:g}")
    if suffix == ".mp4":
        try:
            import imageio_ffmpeg
        except ImportError as exc:
            raise AnimationError(
                "--animate: an MP4 needs imageio-ffmpeg (pip install -e '.[view]'); a .gif needs nothing more"
            ) from exc
    run = read_run(run_dir)
    surface = build_surface(run.scenario)
    indices = frame_indices(run.arrays["t"], fps, speed)
    frames = _render(run, surface, indices, dpi)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    written = 0
    if suffix == ".gif":
        from PIL import Image

        images = [Image.fromarray(frame) for frame in frames]
        images[0].save(
            out_path,
            save_all=True,
            append_images=images[1:],
            duration=round(1000 / fps),
            loop=0,
            optimize=False,
        )
        written = len(images)
    else:
        first = next(frames)
        height, width = first.shape[:2]
        writer = imageio_ffmpeg.write_frames(
            str(out_path), (width, height), fps=fps, codec="libx264", pix_fmt_out="yuv420p",
            macro_block_size=2, ffmpeg_log_level="error",
        )  # fmt: skip
        writer.send(None)  # the generator's priming step
        try:
            for frame in _chain(first, frames):
                writer.send(np.ascontiguousarray(frame))
                written += 1
        finally:
            writer.close()
    return out_path, written


def _chain(first: np.ndarray, rest: Iterator[np.ndarray]) -> Iterator[np.ndarray]:
    yield first
    yield from rest
