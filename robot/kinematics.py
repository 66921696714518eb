"""Rotations and the humanoid's forward kinematics: where every link is for a whole-body pose.

:func:`forward_kinematics` is how :meth:`robot.sim.Simulator.reset` imposes a start pose
(docs/humanoid-model.md §1.2); the quaternion helpers are shared with the tasks.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from robot.model import BASE, Model, Pose


def quat_to_rot(q: Sequence[float]) -> np.ndarray:
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def rot_to_quat(r: np.ndarray) -> tuple[float, float, float, float]:
    """Rotation matrix to a unit quaternion (w, x, y, z), w >= 0."""
    t = r[0, 0] + r[1, 1] + r[2, 2]
    if t > 0:
        s = 2.0 * math.sqrt(1.0 + t)
        q = (0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s)
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k])
        v = [0.0, 0.0, 0.0]
        v[i] = 0.25 * s
        v[j] = (r[j, i] + r[i, j]) / s
        v[k] = (r[k, i] + r[i, k]) / s
        q = ((r[k, j] - r[j, k]) / s, *v)
    q = np.array(q) / np.linalg.norm(q)
    if q[0] < 0:
        q = -q
    w, x, y, z = (float(c) for c in q)
    return w, x, y, z


def axis_angle(axis: Sequence[float], angle: float) -> np.ndarray:
    """Rodrigues' rotation matrix about a unit axis."""
    a = np.asarray(axis, dtype=float)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * (k @ k)


def forward_kinematics(model: Model, pose: Pose) -> list[tuple[np.ndarray, np.ndarray]]:
    """World (position, rotation) of every link for a whole-body pose.

    Each link's motion from the zero pose is a rigid map p -> R p + t. A positive hinge angle q
    turns the parent by +q about the axis relative to the child, so the child turns by -q about
    the anchor relative to its parent (docs/humanoid-model.md §1.2).
    """
    n = len(model.links)
    maps: list[tuple[np.ndarray, np.ndarray] | None] = [None] * n
    base_zero = np.array(model.links[BASE].pos) + [0.0, 0.0, model.base_height]
    q0 = np.asarray(pose.base_quat, dtype=float)
    r0 = quat_to_rot(q0 / np.linalg.norm(q0))  # SkyAI's lying quaternion has norm 0.99999973
    maps[BASE] = (r0, np.asarray(pose.base_pos) - r0 @ base_zero)
    pending = list(enumerate(model.joints))
    while pending:
        rest = []
        for i, j in pending:
            parent = maps[j.parent]
            if parent is None:
                rest.append((i, j))
                continue
            rp, tp = parent
            a = np.array(j.anchor) + [0.0, 0.0, model.base_height]
            rj = axis_angle(j.axis, -pose.q[i])
            # child map = parent map ∘ (rotation rj about the zero-pose anchor a)
            maps[j.child] = (rp @ rj, rp @ (a - rj @ a) + tp)
        pending = rest
    out = []
    for k, link in enumerate(model.links):
        m = maps[k]
        assert m is not None  # every link hangs from the base
        r, t = m
        p0 = np.array(link.pos) + [0.0, 0.0, model.base_height]
        out.append((r @ p0 + t, r @ quat_to_rot(link.quat)))
    return out


def link_poses(model: Model, frames: np.ndarray) -> np.ndarray:
    """(n, links, 7) every link's position and quaternion (x, y, z, qw, qx, qy, qz) for
    ``frames`` (n, 7 + joints) of the torso's position and quaternion and the hinge angles, as
    :meth:`robot.sim.Simulator.base_and_angles` gives them (forward kinematics: a rigid
    skeleton; on a simulated episode it matches ODE's own link poses to well under 0.1 mm)."""
    frames = np.asarray(frames, dtype=float)
    n_joints = len(model.joints)
    if frames.ndim != 2 or frames.shape[1] != 7 + n_joints:
        raise ValueError(f"frames of shape {frames.shape}: (n, {7 + n_joints}) expected")
    out = np.empty((len(frames), len(model.links), 7))
    for i, row in enumerate(frames):
        pose = Pose("frame", tuple(row[:3]), tuple(row[3:7]), tuple(row[7:]))
        for k, (p, r) in enumerate(forward_kinematics(model, pose)):
            out[i, k, :3] = p
            out[i, k, 3:] = rot_to_quat(r)
    return out
