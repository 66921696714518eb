"""`lsf bench connection` (experiments/bench/connection.py) on the smoke maze run's snapshot at
the maze's start, and the connection matrix of `lsf bench maze` from a subtasks table."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from click.testing import CliRunner

from experiments.bench.connection import ALMOST_NOTHING, PRIMITIVES, measure
from experiments.bench.maze import connection_matrix
from experiments.run.runfile import SUBTASK_DTYPE
from lsf_cli.main import cli


def test_the_measure_runs_every_pair_from_the_snapshot_and_changes_nothing(
        smoke_maze, tmp_path: Path) -> None:
    before = smoke_maze.path.read_bytes()
    out = tmp_path / "c.json"
    res = CliRunner().invoke(cli, ["bench", "connection", str(smoke_maze.path), "--n", "2",
                                   "--json", "--out", str(out)])
    assert res.exit_code == 0, res.output
    got = json.loads(out.read_text())
    assert got["episode"] == 32 and got["n"] == 2 and got["policy"] == "greedy"  # maze start
    assert [(c["before"], c["after"]) for c in got["pairs"]] == [
        (a, b) for a in PRIMITIVES for b in PRIMITIVES]
    assert [c["after"] for c in got["alone"]] == list(PRIMITIVES)
    alone = {c["after"]: c["effect_mean"] for c in got["alone"]}
    for c in got["pairs"]:
        assert 0 <= c["flips"] <= 2 and c["effect_sd"] >= 0
        if abs(alone[c["after"]]) < ALMOST_NOTHING[c["after"]]:
            assert c["score"] is None
        else:
            assert np.isclose(c["score"], c["effect_mean"] / alone[c["after"]])
    assert smoke_maze.path.read_bytes() == before  # it only reads the run
    # the same seed, the same numbers
    again = measure(smoke_maze.path, n=2)
    assert again["pairs"] == got["pairs"] and again["alone"] == got["alone"]


def test_the_measure_refuses_an_episode_without_snapshot(smoke_maze) -> None:
    res = CliRunner().invoke(cli, ["bench", "connection", str(smoke_maze.path),
                                   "--episode", "5"])
    assert res.exit_code == 2 and "no snapshot at episode 5" in res.output, res.output


def test_the_matrix_of_a_subtasks_table_groups_by_the_subtask_before() -> None:
    rows = [(7, 0, "crawl", 0.2, 0.0), (7, 1, "turn-right", 0.0, -1.0), (7, 2, "crawl", 0.1, 0.0),
            (8, 0, "crawl", 0.3, 0.0), (8, 1, "crawl", 0.5, 0.1)]
    table = np.zeros(len(rows), dtype=SUBTASK_DTYPE)
    for name, column in zip(("episode", "index", "task", "displacement", "turn"),
                            zip(*rows, strict=True),
                            strict=True):
        table[name] = column
    got = {(c["before"], c["after"]): (c["executions"], c["effect_mean"])
           for c in connection_matrix(table)}
    assert got == {("start", "crawl"): (2, 0.25), ("turn-right", "crawl"): (1, 0.1),
                   ("crawl", "crawl"): (1, 0.5), ("crawl", "turn-right"): (1, 1.0)}
