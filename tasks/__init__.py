"""Tasks: start pose, per-step reward and termination (crawl, turn-left, turn-right, maze)."""

from tasks.base import Task, TaskConfig
from tasks.crawl import Crawl
from tasks.turn import Turn, turn_left, turn_right

PRIMITIVE_TASKS = ("crawl", "turn-left", "turn-right")


def make_task(name: str, config: TaskConfig | None = None) -> Task:
    """A primitive task by name."""
    config = config or TaskConfig()
    if name == "crawl":
        return Crawl(config=config)
    if name == "turn-left":
        return turn_left(config=config)
    if name == "turn-right":
        return turn_right(config=config)
    raise ValueError(f"unknown task {name!r}; use one of: {', '.join(PRIMITIVE_TASKS)}")


__all__ = ["PRIMITIVE_TASKS", "Crawl", "Task", "TaskConfig", "Turn", "make_task"]
