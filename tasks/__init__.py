"""Tasks: start pose, per-step reward and termination (crawl, turn-left, turn-right, maze)."""

from tasks.base import Task, TaskConfig
from tasks.crawl import Crawl
from tasks.maze import Maze, MazeConfig
from tasks.turn import Turn, turn_left, turn_right

PRIMITIVE_TASKS = ("crawl", "turn-left", "turn-right")
TASKS = (*PRIMITIVE_TASKS, "maze")


def make_task(name: str, config: TaskConfig | None = None, maze: MazeConfig | None = None) -> Task:
    """A task by name; ``maze`` configures the maze (and only the maze)."""
    config = config or TaskConfig()
    if name == "crawl":
        return Crawl(config=config)
    if name == "turn-left":
        return turn_left(config=config)
    if name == "turn-right":
        return turn_right(config=config)
    if name == "maze":
        return Maze(config=config, maze=maze or MazeConfig())
    raise ValueError(f"unknown task {name!r}; use one of: {', '.join(TASKS)}")


__all__ = ["PRIMITIVE_TASKS", "TASKS", "Crawl", "Maze", "Task", "TaskConfig", "Turn", "make_task"]
