"""LS-hierarchy (paper §3.5): a discrete action space H of subtasks with one category label.

GEN_spl(LS-hier, Task) for a task with a ``subtask_category`` C (the maze: "locomotion"): the
subtasks are the tasks of category C that already have behavior modules, in sequence order.
A new H is made the first time, and again whenever that set changes ([D]: a new H′, and so a new
planning module, rather than resizing). Executing h ∈ H runs LS fusion on subtask h from the
robot's current state (lsf.engine.Fusion.execute_subtask).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class HSpace:
    """A hierarchical action space: its id (as recorded, e.g. "H0"), its subtasks and their
    durations T_sub, set once when H is built (calibrated, docs/maze.md; empty: the task's
    configured durations, as H spaces saved before calibration existed)."""

    name: str
    actions: tuple[str, ...]
    durations: tuple[float, ...] = ()

    def duration(self, h: int) -> float | None:
        return self.durations[h] if self.durations else None


def gen_hierarchy(
    subtask_category: str | None,
    categories: Mapping[str, str],
    pools: Mapping[str, Sequence[object]],
    existing: Sequence[HSpace],
    next_index: int,
) -> HSpace | None:
    """The new H for a task, or None (no subtask category, no subtask has modules, or the
    newest H already has exactly these subtasks). ``categories`` and ``pools`` are keyed by task
    name in sequence order."""
    if subtask_category is None:
        return None
    actions = tuple(t for t, c in categories.items() if c == subtask_category and pools.get(t))
    if not actions or (existing and existing[-1].actions == actions):
        return None
    return HSpace(f"H{next_index}", actions)
