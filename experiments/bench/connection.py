"""How well the primitives connect (docs/maze.md §10; the paper blames its one failed run on "a poor
connection between the crawling policy and the turning policy").

``measure``: from a run's stage snapshot (default: the maze's start), with the subtasks as the
maze would execute them (its H and calibrated durations, built from the snapshot's state as the
maze's first episode would), greedy and learning nothing, in the open (no walls): every pair
A → B of the primitives, and B alone, each ``n`` times from the varied starts of the maze's
greedy evaluations. For each pair: B's effect per execution (bigger is better: the crawl's
displacement along its own heading, a turn's heading change in its own direction), its spread,
how often the body ends flipped, and a score = B's mean effect after A / B's mean effect alone
(None where B alone does almost nothing: below ``ALMOST_NOTHING``).

``lsf bench maze`` shows the same pairs from a maze stage's ``subtasks`` table
(experiments.bench.maze.connection_matrix): what happened while learning.
"""

from __future__ import annotations

import itertools
import time
from pathlib import Path
from typing import Any

import numpy as np

from experiments.bench.maze import subtask_effect
from experiments.config import RunConfig, config_from_dict
from experiments.run import checkpoint
from experiments.run.runner import load_agent_state, make_agent
from lsf.engine import Fusion
from robot.sim import Simulator
from tasks.maze import Maze, placed_pose

#: the random stream of the measure: default_rng([seed, CONNECTION_STREAM])
CONNECTION_STREAM = 0x636F6E6E
#: B's mean effect alone below which no score is given (crawl [m], turns [rad])
ALMOST_NOTHING = {"crawl": 0.01, "turn-left": 0.05, "turn-right": 0.05}
PRIMITIVES = ("crawl", "turn-left", "turn-right")


class ConnectionMeasureError(ValueError):
    """A run file or episode the measure cannot use (one line)."""


def _snapshot(path: Path, episode: int | None) -> tuple[RunConfig, checkpoint.Checkpoint, int]:
    _, meta = checkpoint.read_meta(path)
    config = config_from_dict(meta.get("config", {}))
    if config.task != "maze":
        raise ConnectionMeasureError(f"{path}: not a HumanoidMaze run (task {config.task})")
    if episode is None:
        start = 0
        for task, n in config.stages:
            if task == "maze":
                episode = start
                break
            start += n
        else:
            raise ConnectionMeasureError(f"{path}: its sequence has no maze stage; give --episode")
    try:
        return config, checkpoint.read_snapshot(path, episode), episode
    except checkpoint.CheckpointError as e:
        raise ConnectionMeasureError(f"{path} --episode {episode}: {e}") from None


def _flipped(sim: Simulator, maze: Maze) -> bool:
    return bool(sim.base_rotation()[2, 0] > maze.maze.flip_z)


def measure(path: Path, episode: int | None = None, n: int = 10, seed: int = 0,
            explore: bool = False) -> dict[str, Any]:
    """The connection matrix of run file ``path`` at its snapshot ``episode`` (see the module);
    ``explore``: the modules at their current τ instead of greedy."""
    if n < 1:
        raise ConnectionMeasureError(f"n={n} must be at least 1")
    config, ckpt, episode = _snapshot(Path(path), episode)
    agent = make_agent(config)
    assert isinstance(agent, Fusion)
    load_agent_state(agent, ckpt.arrays)
    if agent.needs_recent:
        from experiments.run.runner import episode_dicts

        agent.fill_recent(episode_dicts(ckpt.tables["episodes"]))
    h_space = agent.hierarchy("maze")
    maze = agent.states["maze"].task
    assert isinstance(maze, Maze)
    index = {a: i for i, a in enumerate(h_space.actions)}
    missing = [p for p in PRIMITIVES if p not in index]
    if missing:
        raise ConnectionMeasureError(f"{path} at episode {episode}: no module yet for "
                               f"{', '.join(missing)}")
    sim = Simulator(config.physics.sim_config())
    rng = np.random.default_rng([seed, CONNECTION_STREAM])
    lying = maze.model.pose(maze.config.start_pose)
    t0 = time.perf_counter()

    def trial(before: str | None, after: str) -> tuple[float, bool]:
        x, y, psi = maze.evaluation_start(rng)
        sim.reset(placed_pose(lying, (x, y), psi), walls=())  # in the open
        if before is not None:
            agent.greedy_subtask(sim, maze, h_space, index[before], rng, explore=explore)
        res = agent.greedy_subtask(sim, maze, h_space, index[after], rng, explore=explore)
        rows = np.array([(res.displacement, res.turn)],
                        dtype=[("displacement", "f8"), ("turn", "f8")])
        return float(subtask_effect(after, rows)[0]), _flipped(sim, maze)

    def cell(before: str | None, after: str) -> dict[str, Any]:
        got = [trial(before, after) for _ in range(n)]
        effect = np.array([g[0] for g in got])
        return {"before": before, "after": after, "effect_mean": float(effect.mean()),
                "effect_sd": float(effect.std()), "flips": int(sum(g[1] for g in got))}

    alone = {b: cell(None, b) for b in PRIMITIVES}
    pairs = []
    for a, b in itertools.product(PRIMITIVES, PRIMITIVES):
        c = cell(a, b)
        base = alone[b]["effect_mean"]
        c["score"] = (c["effect_mean"] / base if abs(base) >= ALMOST_NOTHING[b] else None)
        pairs.append(c)
    return {
        "run_file": str(path), "episode": episode, "n": n, "seed": seed,
        "h_space": h_space.name,
        "durations_s": dict(zip(h_space.actions, h_space.durations, strict=True))
        if h_space.durations else None,
        "step_function": config.physics.step_function,
        "policy": "current tau" if explore else "greedy",
        "pairs": pairs, "alone": list(alone.values()),
        "wall_s": round(time.perf_counter() - t0, 1),
        "definitions": {
            "effect": "B's effect per execution, bigger is better: crawl = displacement along "
                      "its own heading [m], turn-left / turn-right = heading change in the "
                      "turn's own direction [rad]",
            "flips": "executions of B after which the torso lies on its back (maze.flip_z)",
            "score": "B's mean effect after A over its mean effect alone (from the lying "
                     "start); null where B alone does almost nothing "
                     f"({ALMOST_NOTHING})",
            "starts": "the varied starts of the maze's greedy evaluations, in the open (no "
                      "walls); greedy (tau 0) at both A and B (policy 'current tau': each "
                      "module's own Boltzmann tau), nothing learned. In the open a start "
                      "moved or turned is the same motion: greedy on the deterministic robot "
                      "the spread is ~0",
        },
    }
