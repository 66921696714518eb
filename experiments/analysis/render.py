"""An episode you can watch: the recorded body poses of one episode as a GIF or MP4 animation.

``lsf render RUN.h5 --episode N --out F.gif`` calls :func:`render_episode`. Each frame shows two
views of the robot, drawn from its recorded poses (``poses/ep<N>`` of a run file, float64 or
float32, every 0.1 s of simulated time) with the outlines of Fig. 7 (experiments.analysis.plots): a
side view (x–z, seen from −y, following the robot) and a top view (x–y, the whole path, the base's
trace so far, the maze's walls if any); left limbs light blue, right ones orange. The title carries
the task, the episode (counted from 1 as the console does, and its index in the run file, which
``--episode`` takes), its return and R from the episodes table; each frame its time. Frames play in
real time (10 per second of episode time, the recording's rate); ``fps`` below that skips frames.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.figure import Figure

from experiments.analysis.plots import load_poses, load_run
from experiments.analysis.topview import body_outlines, frame_indices, have_pillow
from experiments.run.runfile import PoseRecord, RecordError
from robot.model import HUMANOID, Model

FORMATS = (".gif", ".mp4")
DPI = 72
SIDE_HALF_WIDTH = 0.35  # [m] of floor either side of the base in the side view
SIDE_HEIGHT = (-0.03, 0.33)  # [m] z range of the side view (the robot is 0.328 m tall)
TOP_MARGIN = 0.25  # [m] around the path in the top view
MARK_EVERY = 0.1  # [m] between the floor marks of the side view
GIF_COLORS = 48  # palette size of a GIF
#: Per link (robot.model order): torso and head dark, the left limbs light blue, the right ones
#: orange, so that the two sides are told apart in both views.
_COLOUR_OF_SIDE = {"L_": "#8fbde6", "R_": "#f2a65a"}
LINK_COLOURS = [_COLOUR_OF_SIDE.get(link.name[:2], "#1f4e79") for link in HUMANOID.links]

#: Side view = top view of the world turned −90° about x: (x, y, z) → (x, z, −y).
_SIDE_ROT = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
_SIDE_QUAT = np.array([np.sqrt(0.5), -np.sqrt(0.5), 0.0, 0.0])


class RenderError(ValueError):
    """Bad input for a rendering (file, episode, format): one line naming the fix."""


@dataclass(frozen=True)
class EpisodeInfo:
    """What the title says about the rendered episode."""

    episode: int
    task: str
    ret: float
    R: float


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton products a ⊗ b of (…, 4) quaternions (w, x, y, z)."""
    w1, x1, y1, z1 = np.moveaxis(a, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(b, -1, 0)
    return np.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
                     w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                     w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], axis=-1)


def side_frame(frame: np.ndarray) -> np.ndarray:
    """A pose frame (links × 7) turned so that its top view (x–y) is the side view (x–z)."""
    frame = np.asarray(frame, dtype=np.float64)
    out = np.empty_like(frame)
    out[:, :3] = frame[:, :3] @ _SIDE_ROT.T
    out[:, 3:] = _quat_mul(np.broadcast_to(_SIDE_QUAT, (len(frame), 4)), frame[:, 3:])
    return out


def side_outlines(frame: np.ndarray, model: Model = HUMANOID) -> list[np.ndarray]:
    """Side-view (x–z) outlines of every link: Fig. 7's outlines of the turned frame."""
    return body_outlines(side_frame(frame), model)


def episode_info(path: Path, episode: int) -> EpisodeInfo:
    """The episodes-table row of ``episode`` (RenderError if the table lacks it)."""
    run = load_run(path)
    rows = run.episodes[run.episodes["episode"] == episode]
    if not len(rows):
        raise RenderError(f"{path}: episode {episode} is not in the episodes table")
    row = rows[-1]
    return EpisodeInfo(episode, row["task"].decode(), float(row["return"]), float(row["R"]))


def load_episode(path: Path, episode: int | None) -> tuple[PoseRecord, EpisodeInfo]:
    """The poses of ``episode`` (None: the last recorded) and its row; RenderError (one line)
    for a file without poses or an episode without them."""
    run = load_run(path)  # RecordError: missing, foreign, damaged
    if not run.pose_episodes:
        raise RenderError(f"{path}: no poses recorded; run with `lsf run ... --record-poses N` "
                          "to record episode N")
    if episode is not None and episode not in run.pose_episodes:
        shown = ", ".join(map(str, run.pose_episodes[:20]))
        more = ", ..." if len(run.pose_episodes) > 20 else ""
        raise RenderError(f"{path}: no poses recorded for episode {episode}; recorded: "
                          f"{shown}{more} (episodes count from 0)")
    poses = load_poses(run, episode)
    assert poses is not None
    return poses, episode_info(path, poses.episode)


def _check_out(out: Path) -> None:
    suffix = out.suffix.lower()
    if suffix not in FORMATS:
        raise RenderError(f"--out {out}: give a .gif or .mp4 file name")
    if suffix == ".gif" and not have_pillow():
        raise RenderError("a GIF needs pillow: pip install pillow (or write an .mp4)")
    if suffix == ".mp4" and shutil.which("ffmpeg") is None:
        raise RenderError("an MP4 needs ffmpeg, which is not installed here: install it "
                          "(apt-get install ffmpeg) or write a .gif")
    if out.is_dir():
        raise RenderError(f"--out {out} is a directory; give a file name")


def _top_limits(frames: np.ndarray, walls: Sequence) -> tuple[np.ndarray, np.ndarray]:
    xy = np.concatenate([frames[:, :, :2].reshape(-1, 2), np.reshape(walls, (-1, 2))])
    lo, hi = xy.min(0) - TOP_MARGIN, xy.max(0) + TOP_MARGIN
    centre, half = 0.5 * (lo + hi), 0.5 * max(float(np.max(hi - lo)), 1.0)
    return centre - half, centre + half


def _figure(poses: PoseRecord, info: EpisodeInfo, frames: np.ndarray) -> tuple[Figure, dict]:
    """The static figure (axes, floor, walls, title) and the artists that change per frame."""
    fig = Figure(figsize=(9.0, 3.9))
    FigureCanvasAgg(fig)
    fig.subplots_adjust(left=0.07, right=0.98, bottom=0.13, top=0.84, wspace=0.25)
    side = fig.add_subplot(1, 2, 1)
    top = fig.add_subplot(1, 2, 2)
    fig.suptitle(f"{info.task}, episode {info.episode + 1} (index {info.episode}): return "
                 f"{info.ret:+.2f}, R {info.R:+.3f}", fontsize="medium")
    side.set(xlabel="x − x_base(t) [m]", ylabel="z [m]", title="side view (following the base)",
             xlim=(-SIDE_HALF_WIDTH, SIDE_HALF_WIDTH), ylim=SIDE_HEIGHT)
    side.set_aspect("equal", adjustable="box")
    side.axhline(0.0, color="0.35", lw=1.2, gid="floor")
    top.set(xlabel="x [m]", ylabel="y [m]", title="top view")
    lo, hi = _top_limits(frames, poses.walls)
    top.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]))
    top.set_aspect("equal", adjustable="box")
    for (x1, y1), (x2, y2) in poses.walls:
        top.plot([x1, x2], [y1, y2], "-", color="0.15", lw=2.0, gid="wall")
    style: dict[str, Any] = {"facecolors": LINK_COLOURS, "edgecolors": ["k"], "linewidths": 0.4,
             "animated": True}
    artists = {
        # floor marks every 0.1 m: they move past as the robot does
        "marks": side.add_collection(LineCollection([], colors="0.35", lw=1.0, animated=True)),
        "side": side.add_collection(PolyCollection([], gid="side", **style)),
        "path": top.plot([], [], "-", color="0.5", lw=0.8, gid="path", animated=True)[0],
        "top": top.add_collection(PolyCollection([], gid="top", **style)),
        "time": side.text(0.03, 0.93, "", transform=side.transAxes, va="top", gid="time",
                          animated=True),
    }
    return fig, artists


def _draw_frame(fig: Figure, artists: dict, frames: np.ndarray, i: int, dt: float,
                model: Model) -> np.ndarray:
    """Update the moving artists to frame ``i``, draw them, return the RGB image."""
    x = frames[i, 0, 0]
    ks = np.arange(np.ceil((x - SIDE_HALF_WIDTH) / MARK_EVERY),
                   np.floor((x + SIDE_HALF_WIDTH) / MARK_EVERY) + 1)
    artists["marks"].set_segments([[(k * MARK_EVERY - x, 0.0), (k * MARK_EVERY - x, -0.02)]
                                   for k in ks])
    side = side_frame(frames[i])
    side[:, 0] -= x
    far_first = np.argsort(-frames[i, :, 1], kind="stable")  # seen from −y: +y links behind
    outlines = body_outlines(side, model)
    artists["side"].set_verts([outlines[k] for k in far_first])
    artists["side"].set_facecolor([LINK_COLOURS[k] for k in far_first])
    artists["top"].set_verts(body_outlines(frames[i], model))
    artists["path"].set_data(frames[: i + 1, 0, 0], frames[: i + 1, 0, 1])
    artists["time"].set_text(f"t = {i * dt:4.1f} s")
    for a in artists.values():
        fig.draw_artist(a)
    return np.asarray(cast(FigureCanvasAgg, fig.canvas).buffer_rgba())[..., :3].copy()


def render_frames(poses: PoseRecord, info: EpisodeInfo, fps: float = 10.0,
                  model: Model = HUMANOID) -> list[np.ndarray]:
    """The RGB images (H × W × 3, uint8) of the animation: the static parts drawn once, the
    bodies, trace, floor marks and clock per frame (blitting)."""
    frames = np.asarray(poses.frames, dtype=np.float64)
    fig, artists = _figure(poses, info, frames)
    canvas = cast(FigureCanvasAgg, fig.canvas)
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)
    images = []
    for i in frame_indices(len(frames), poses.dt, fps):
        canvas.restore_region(background)
        images.append(_draw_frame(fig, artists, frames, int(i), poses.dt, model))
    return images


def write_gif(images: Sequence[np.ndarray], out: Path, rate: float) -> None:
    """A looping GIF of ``images`` at ``rate`` frames per second, on one palette of GIF_COLORS
    colours taken from the first, middle and last images (no dithering): small files, the same
    colours in every frame."""
    from PIL import Image

    sample = np.concatenate([images[0], images[len(images) // 2], images[-1]])
    palette = Image.fromarray(sample).quantize(GIF_COLORS, dither=Image.Dither.NONE)
    frames = [Image.fromarray(im).quantize(palette=palette, dither=Image.Dither.NONE)
              for im in images]
    frames[0].save(out, save_all=True, append_images=frames[1:],
                   duration=round(1000.0 / rate), loop=0, optimize=True)


def write_mp4(images: Sequence[np.ndarray], out: Path, rate: float) -> None:
    """An H.264 MP4 of ``images`` through ffmpeg (raw RGB frames on its standard input)."""
    h, w, _ = images[0].shape
    cmd = ["ffmpeg", "-loglevel", "error", "-y", "-f", "rawvideo", "-pix_fmt", "rgb24",
           "-s", f"{w}x{h}", "-r", f"{rate:g}", "-i", "-", "-vf",
           "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-pix_fmt", "yuv420p", "-c:v", "libx264", str(out)]
    data = b"".join(np.ascontiguousarray(im).tobytes() for im in images)
    res = subprocess.run(cmd, input=data, capture_output=True, check=False)
    if res.returncode != 0:
        detail = (res.stderr.decode(errors="replace").strip().splitlines() or ["?"])[-1]
        raise RenderError(f"ffmpeg failed writing {out}: {detail}")


def render_episode(path: Path, out: Path, episode: int | None = None, fps: float = 10.0,
                   model: Model = HUMANOID) -> Path:
    """Write the animation of ``episode``'s poses (side and top views) to ``out`` (.gif or
    .mp4); returns ``out``. RenderError / RecordError (one line) on bad input."""
    out = Path(out)
    _check_out(out)
    if not fps > 0:
        raise RenderError(f"--fps {fps}: must be positive")
    poses, info = load_episode(Path(path), episode)
    stride = max(1, round(1.0 / (fps * poses.dt)))
    rate = 1.0 / (poses.dt * stride)  # real time
    images = render_frames(poses, info, fps, model)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp{out.suffix}")
    try:
        (write_gif if out.suffix.lower() == ".gif" else write_mp4)(images, tmp, rate)
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    return out


__all__ = ["FORMATS", "RecordError", "RenderError", "load_episode", "render_episode",
           "render_frames", "side_frame", "side_outlines"]
