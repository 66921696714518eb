"""Top views of recorded episodes (paper Fig. 7): the humanoid's links projected on the floor
(exact outlines of its boxes, spheres and capsules), the arena's walls, snapshots fading from
pale (start) to dark (end), the start and the goal; and the optional GIF animation.

Artists carry a ``gid``: ``wall``, ``path``, ``snapshot:<k>``, ``start``, ``goal``."""

from __future__ import annotations

import importlib.util
from functools import cache
from itertools import product
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # matplotlib is imported by the functions that draw (a fast `lsf` start-up)
    from matplotlib.colors import ListedColormap
    from matplotlib.figure import Figure

from experiments.run.runfile import PoseRecord
from robot.model import HUMANOID, Link, Model

SNAPSHOT_FPS = 1.0  # Fig. 7: "taken in 1-FPS"
GIF_FPS = 10.0  # the optional animation, played in real time


def quat_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion (w, x, y, z), ODE order."""
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def convex_hull(points: np.ndarray) -> np.ndarray:
    """Counter-clockwise convex hull of 2-D points (Andrew's monotone chain)."""
    pts = sorted(map(tuple, np.round(np.asarray(points, dtype=float), 12)))
    if len(pts) < 3:
        return np.array(pts)

    def half(seq: list[tuple[float, float]]) -> list[tuple[float, float]]:
        out: list[tuple[float, float]] = []
        for p in seq:
            while len(out) >= 2 and ((out[-1][0] - out[-2][0]) * (p[1] - out[-2][1])
                                     - (out[-1][1] - out[-2][1]) * (p[0] - out[-2][0])) <= 0:
                out.pop()
            out.append(p)
        return out

    lower, upper = half(pts), half(pts[::-1])
    return np.array(lower[:-1] + upper[:-1])


_ANGLES = np.linspace(0.0, 2.0 * np.pi, 24, endpoint=False)
_CIRCLE = np.stack([np.cos(_ANGLES), np.sin(_ANGLES)], axis=1)


def link_outline(link: Link, pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """Top-view (x–y) outline of a link's geom at ``pos``/``quat``: the exact projection of the
    box, sphere or capsule (caps included; capsule axis = body z, as ODE's)."""
    pos = np.asarray(pos, dtype=float)
    rot = quat_matrix(quat)
    if link.shape == "sphere":
        return pos[:2] + link.size[0] * _CIRCLE
    if link.shape == "capsule":
        r, length = link.size
        ends = [pos + rot[:, 2] * s * 0.5 * length for s in (-1.0, 1.0)]
        return convex_hull(np.concatenate([e[:2] + r * _CIRCLE for e in ends]))
    half = 0.5 * np.asarray(link.size, dtype=float)
    corners = np.array(list(product(*[(-h, h) for h in half])))
    return convex_hull((corners @ rot.T + pos)[:, :2])


def body_outlines(frame: np.ndarray, model: Model = HUMANOID) -> list[np.ndarray]:
    """Top-view outlines of every link in one frame (links × (x, y, z, qw, qx, qy, qz))."""
    if frame.shape != (len(model.links), 7):
        raise ValueError(f"a pose frame of shape {frame.shape}: ({len(model.links)}, 7) expected")
    return [link_outline(link, row[:3], row[3:]) for link, row in zip(model.links, frame,
                                                                       strict=True)]


def frame_indices(n_frames: int, dt: float, fps: float) -> np.ndarray:
    """Indices of the frames taken at ``fps`` (frame 0, then every 1/fps seconds)."""
    stride = max(1, round(1.0 / (fps * dt)))
    return np.arange(0, n_frames, stride)


@cache
def fade_colormap() -> ListedColormap:
    """Snapshot colours over time: pale blue (start) to dark blue (end)."""
    from matplotlib import colormaps
    from matplotlib.colors import ListedColormap

    return ListedColormap(colormaps["Blues"](np.linspace(0.3, 1.0, 256)), name="lsf-fade")


def _fade(s: float) -> tuple[float, float, float, float]:
    """Colour at the fraction ``s`` of the time: pale, transparent early; dark, opaque late."""
    r, g, b, _ = fade_colormap()(s)
    return (r, g, b, 0.25 + 0.65 * s)


def _figsize(poses: PoseRecord, width: float = 7.0) -> tuple[float, float]:
    """A figure size fitting the arena's and the robot's extent (axes ≈ width − 1.5 in)."""
    xy = np.concatenate([np.reshape(poses.walls, (-1, 2)), np.asarray(poses.frames)[:, :, :2]
                         .reshape(-1, 2)])
    w, h = np.ptp(xy, axis=0) + 0.1
    return width, float(np.clip((width - 1.5) * h / w + 1.2, 3.0, 9.0))


def _arena(ax: Any, poses: PoseRecord) -> None:
    for (x1, y1), (x2, y2) in poses.walls:
        ax.plot([x1, x2], [y1, y2], "-", color="0.15", lw=2.5, solid_capstyle="butt", gid="wall")
    ax.set_aspect("equal")
    ax.set(xlabel="x [m]", ylabel="y [m]")


def make_fig7(poses: PoseRecord, fps: float = SNAPSHOT_FPS, model: Model = HUMANOID,
              goal: tuple[float, float, float] | None = None, task: str = "",
              caption: str = "") -> Figure:
    """Top view of the arena and the robot every 1/fps seconds, fading from pale (start) to
    dark (end); a thin line traces the base link; the start (the base's first position) and,
    given ``goal`` = (x, y, radius), the goal region are drawn. The episode is numbered as the
    console counts (from 1); ``caption`` (run, preset, step function) is the title's 2nd line."""
    from matplotlib.cm import ScalarMappable
    from matplotlib.collections import PolyCollection
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle

    fig = Figure(figsize=_figsize(poses), layout="constrained")
    ax = fig.add_subplot()
    _arena(ax, poses)
    frames = np.asarray(poses.frames)
    idx = frame_indices(len(frames), poses.dt, fps)
    t_last = max(idx[-1] * poses.dt, poses.dt)
    for k, i in enumerate(idx):
        colour = _fade(i * poses.dt / t_last)
        ax.add_collection(PolyCollection(body_outlines(frames[i], model), facecolors=[colour],
                                         edgecolors=[colour[:3]], linewidths=0.4,
                                         gid=f"snapshot:{k}"), autolim=True)
    ax.plot(frames[:, 0, 0], frames[:, 0, 1], "-", color="0.5", lw=0.6, gid="path")
    ax.plot(frames[0, 0, 0], frames[0, 0, 1], "o", ms=7, mfc="none", mec="C2", mew=1.6,
            label="start", gid="start", zorder=5)
    if goal is not None:
        gx, gy, radius = goal
        ax.add_patch(Circle((gx, gy), radius, facecolor=(1.0, 0.5, 0.0, 0.15), edgecolor="C1",
                            lw=1.4, ls="--", label="goal", gid="goal"))
        ax.update_datalim([(gx - radius, gy - radius), (gx + radius, gy + radius)])
    ax.autoscale_view()
    mappable = ScalarMappable(norm=Normalize(0.0, t_last), cmap=fade_colormap())
    fig.colorbar(mappable, cax=ax.inset_axes((1.03, 0.0, 0.03, 1.0)), label="time [s]")
    what = f"{task}, " if task else ""
    ax.set_title(f"Fig. 7  Snapshots of episode {poses.episode + 1} ({what}{fps:g} FPS)"
                 + (f"\n{caption}" if caption else ""), fontsize="medium")
    fig.legend(loc="outside lower center", ncols=2, fontsize="small", frameon=False)
    return fig


def have_pillow() -> bool:
    return importlib.util.find_spec("PIL") is not None


def write_gif(poses: PoseRecord, path: Path, fps: float = GIF_FPS,
              model: Model = HUMANOID) -> Path:
    """Animate the recorded poses (top view) at ``fps`` frames per second of episode time."""
    from matplotlib.animation import PillowWriter
    from matplotlib.collections import PolyCollection
    from matplotlib.figure import Figure

    frames = np.asarray(poses.frames)
    idx = frame_indices(len(frames), poses.dt, fps)
    width, height = _figsize(poses, width=6.5)
    fig = Figure(figsize=(width - 1.0, height))  # no colorbar
    fig.subplots_adjust(left=0.14, right=0.97, bottom=0.14, top=0.9)
    ax = fig.add_subplot()
    _arena(ax, poses)
    outlines = [body_outlines(frames[i], model) for i in idx]
    everything = np.concatenate([np.concatenate(o) for o in outlines]
                                + [np.reshape(poses.walls, (-1, 2))])
    lo, hi = everything.min(0) - 0.05, everything.max(0) + 0.05
    ax.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]))
    body = PolyCollection([], facecolors=["C0"], edgecolors=["k"], linewidths=0.4)
    ax.add_collection(body)
    clock = ax.set_title("")
    path = Path(path)
    writer = PillowWriter(fps=fps)  # type: ignore[arg-type]  # a float fps works (frame ms)
    with writer.saving(fig, str(path), dpi=80):
        for i, outline in zip(idx, outlines, strict=True):
            body.set_verts(outline)
            clock.set_text(f"t = {i * poses.dt:.1f} s")
            writer.grab_frame()
    return path
