"""Many runs at once (experiments.parallel.batch, `lsf reproduce`): a spawned process pool and a
local Ray cluster each run two smoke maze seeds and write the same files; finished runs are skipped;
the maze success count; bad input to `lsf reproduce`."""

from __future__ import annotations

import re
import socket
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from experiments.config import preset
from experiments.parallel.batch import (
    MazeSuccess,
    _Tracker,
    maze_success,
    run_many,
    success_count,
)
from experiments.parallel.jobs import Job, run_progress
from experiments.run.runfile import Recorder, read_config, read_table
from lsf_cli.main import cli
from lsf_cli.reproduce import parse_seeds

SEEDS = (0, 1)
SMOKE_EPISODES = preset("smoke", task="maze").episodes
RAY_EPISODES = 6
TIMING = ("wall_s", "ode_s")  # the only columns that may differ between two runs of a seed


@pytest.fixture(scope="module")
def pool_runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[list[Path], list[str]]:
    out = tmp_path_factory.mktemp("pool")
    lines: list[str] = []
    paths = run_many(SEEDS, out, preset_name="smoke", task="maze", jobs=2, echo=lines.append)
    return paths, lines


def test_pool_writes_one_run_file_per_seed(pool_runs: tuple[list[Path], list[str]]) -> None:
    paths, lines = pool_runs
    assert [p.name for p in paths] == ["maze-s0.h5", "maze-s1.h5"]
    for seed, path in zip(SEEDS, paths, strict=True):
        eps = read_table(path)
        assert len(eps) == SMOKE_EPISODES
        assert np.array_equal(eps["episode"], np.arange(SMOKE_EPISODES))
        assert read_config(path)["seed"] == seed
        assert path.with_suffix(".log").read_text().count("\nep ") >= SMOKE_EPISODES - 1
        assert any(line.startswith(f"s{seed} done") for line in lines)
    # the two seeds are different runs
    a, b = (read_table(p) for p in paths)
    assert not np.array_equal(a["return"], b["return"])


@pytest.mark.ray
def test_ray_writes_the_same_files_as_the_pool(
        pool_runs: tuple[list[Path], list[str]], tmp_path: Path) -> None:
    """The first RAY_EPISODES of the same smoke runs, on Ray: the same files and rows (a shorter
    run of a seed is the start of the longer one, so this costs a fraction of the pool's)."""
    import ray
    pool_paths, _ = pool_runs
    paths = run_many(SEEDS, tmp_path / "ray", preset_name="smoke", task="maze", jobs=2,
                     ray_address="local", episodes=RAY_EPISODES, echo=lambda line: None)
    assert not ray.is_initialized()  # the local cluster it started is shut down
    assert [p.name for p in paths] == [p.name for p in pool_paths]
    assert sorted(p.name for p in (tmp_path / "ray").glob("*.h5")) == ["maze-s0.h5", "maze-s1.h5"]
    for mine, theirs in zip(paths, pool_paths, strict=True):
        a, b = read_table(mine), read_table(theirs)[:RAY_EPISODES]
        assert len(a) == len(b) == RAY_EPISODES
        for col in a.dtype.names:
            if col not in TIMING:
                assert np.array_equal(a[col], b[col]), col
        mine_cfg, their_cfg = read_config(mine), read_config(theirs)
        assert {**mine_cfg, "episodes": 0, "stages": 0} == {**their_cfg, "episodes": 0,
                                                            "stages": 0}


def test_progress_comes_from_the_run_files_rows(
        pool_runs: tuple[list[Path], list[str]], tmp_path: Path) -> None:
    paths, _ = pool_runs
    rows = read_table(paths[0])
    eta = rows["wall_s"][-20:].mean() * 4
    s = round(eta)
    assert run_progress(paths[0], SMOKE_EPISODES + 4) == (
        f"ep {SMOKE_EPISODES}/{SMOKE_EPISODES + 4} "
        f"(ETA {s // 3600}:{s // 60 % 60:02d}:{s % 60:02d})")
    assert run_progress(tmp_path / "none.h5", 10) is None
    with Recorder.create(tmp_path / "empty.h5", {"episodes": 10}, command="test"):
        pass
    assert run_progress(tmp_path / "empty.h5", 10) is None
    # the status line of `lsf reproduce` reads the same rows (no log text is parsed)
    jobs = [Job(seed, str(path), "smoke", "maze", None, "step", 10, "test")
            for seed, path in zip(SEEDS, paths, strict=True)]
    tracker = _Tracker(jobs, 0, lambda line: None, status_every=0.0)
    tracker.started(0)
    line = tracker.status_line()
    assert f"running: s0 ep {SMOKE_EPISODES}/{SMOKE_EPISODES} (ETA 0:00:00); waiting: 1" in line


def test_rerun_skips_finished_runs(pool_runs: tuple[list[Path], list[str]]) -> None:
    paths, _ = pool_runs
    files = [f for p in paths for f in (p, p.with_name(p.name + ".ckpt"))]
    before = [f.stat().st_mtime_ns for f in files]
    lines: list[str] = []
    again = run_many(SEEDS, paths[0].parent, preset_name="smoke", jobs=2, echo=lines.append)
    assert again == paths
    assert [f.stat().st_mtime_ns for f in files] == before
    assert sum("finished already" in line for line in lines) == 2


def test_other_options_on_finished_runs_are_refused(
        pool_runs: tuple[list[Path], list[str]]) -> None:
    paths, _ = pool_runs
    with pytest.raises(ValueError, match="other options"):
        run_many(SEEDS, paths[0].parent, preset_name="smoke", step_function="quick",
                 echo=lambda line: None)


def test_bad_arguments_raise_before_any_run(tmp_path: Path) -> None:
    for kw, msg in (({"seeds": []}, "no seeds"), ({"seeds": [0, 0]}, "repeat"),
                    ({"seeds": [-1]}, "non-negative"), ({"seeds": [0], "jobs": 0}, "jobs"),
                    ({"seeds": [0], "preset_name": "huge"}, "preset")):
        with pytest.raises(ValueError, match=msg):
            run_many(out_dir=tmp_path, echo=lambda line: None, **kw)
    assert not any(tmp_path.iterdir())


# ----------------------------------------------------------------------------- success
def _maze_run(path: Path, maze_returns: list[float], crawl: int = 3,
              goal_reward: float = 10.0) -> Path:
    stages = (("crawl", crawl), *((("maze", len(maze_returns)),) if maze_returns else ()))
    config = replace(preset("smoke", "maze"), stages=stages, episodes=sum(n for _, n in stages))
    config = replace(config, maze=replace(config.maze, goal_reward=goal_reward))
    with Recorder.create(path, config.to_dict(), command="test") as rec:
        for ep in range(crawl):
            rec.append("episodes", {"episode": ep, "task": "crawl", "return": 50.0})
        for k, ret in enumerate(maze_returns):
            rec.append("episodes", {"episode": crawl + k, "task": "maze", "task_episode": k,
                                    "return": ret})
    return path


def test_success_count_looks_at_the_last_maze_episodes(tmp_path: Path) -> None:
    late = _maze_run(tmp_path / "late.h5", [0.0] * 70 + [10.0] + [0.0] * 5)
    early = _maze_run(tmp_path / "early.h5", [10.0] + [0.0] * 60)  # 10 only before the last 50
    none = _maze_run(tmp_path / "none.h5", [])  # the crawl's returns are no goal
    often = _maze_run(tmp_path / "often.h5", [10.0, 0.0, 10.0])
    lines: list[str] = []
    assert success_count([late, early, none, often], echo=lines.append) == 2
    assert len(lines) == 4
    assert lines[0].startswith(f"{late}: reached") and "1 of the last 50" in lines[0]
    assert lines[1].startswith(f"{early}: not reached")
    assert "no maze episodes" in lines[2]
    assert maze_success(often) == MazeSuccess(often, 3, 3, 2)
    assert success_count([early], last=61, echo=None) == 1
    own = _maze_run(tmp_path / "own.h5", [5.0, 0.0], goal_reward=5.0)  # judged by its own goal
    assert maze_success(own) == MazeSuccess(own, 2, 2, 1)
    with pytest.raises(ValueError, match="last"):
        success_count([late], last=0)


# ----------------------------------------------------------------------------- CLI
def test_parse_seeds() -> None:
    assert parse_seeds("0-9") == list(range(10))
    assert parse_seeds("3") == [3]
    assert parse_seeds("0, 2,5-7") == [0, 2, 5, 6, 7]


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("args, msg", [
    (["--seeds", "9-0"], "empty"),
    (["--seeds", "a"], "give seeds"),
    (["--seeds", "-1"], "give seeds"),
    (["--seeds", "0-"], "give seeds"),
    (["--seeds", "1,1"], "twice"),
    (["--jobs", "0"], "at least 1"),
    (["--ray", ""], "needs an address"),
    pytest.param(["--ray", "no-port"], "HOST:PORT", marks=pytest.mark.ray),
    pytest.param(["--ray", "127.0.0.1:PORT"], "no Ray cluster at 127.0.0.1", marks=pytest.mark.ray),
])
def test_cli_bad_input_exits_2(args: list[str], msg: str, tmp_path: Path) -> None:
    args = [a.replace("PORT", str(_closed_port())) for a in args]
    res = CliRunner().invoke(cli, ["reproduce", "--preset", "smoke", "--out", str(tmp_path / "r"),
                                   "--figures", str(tmp_path / "f"), *args])
    assert res.exit_code == 2, res.output
    assert msg in res.output
    assert not (tmp_path / "r").exists() or not any((tmp_path / "r").glob("*.h5"))


def test_cli_on_finished_runs_plots_and_counts(
        pool_runs: tuple[list[Path], list[str]], tmp_path: Path) -> None:
    paths, _ = pool_runs
    figures = tmp_path / "figures"
    res = CliRunner().invoke(cli, ["reproduce", "--seeds", "0-1", "--preset", "smoke", "--out",
                                   str(paths[0].parent), "--figures", str(figures)])
    assert res.exit_code == 0, res.output
    greedy = k = 0  # from the rows: the maze success, and the old measure
    for p in paths:
        eps, evals = read_table(p), read_table(p, "evaluations")
        final = evals[evals["episode"] == evals["episode"].max()]
        assert len(final) == 4  # the smoke preset's final evaluations
        greedy += 2 * int(final["goal"].sum()) >= len(final)
        maze = eps["return"][eps["task"] == b"maze"]
        k += bool(np.any(maze[-50:] >= read_config(p)["maze"]["goal_reward"]))
    assert re.search(rf"^maze success \(the goal in at least half of the final greedy "
                     rf"evaluations, each run by its own rule\): {greedy}/2$", res.output,
                     re.M), res.output
    assert re.search(rf"^goal touched in the last 50 learning episodes \(with exploration\): "
                     rf"{k}/2$", res.output, re.M), res.output
    assert (figures / "fig4.png").exists() and (figures / "fig6.pdf").exists()
    assert res.output.count("finished already") == 2


def test_a_partial_run_resumes_to_the_uninterrupted_one(
        pool_runs: tuple[list[Path], list[str]], tmp_path: Path) -> None:
    paths, _ = pool_runs
    run_many([0], tmp_path, preset_name="smoke", episodes=12, jobs=1, echo=lambda line: None)
    assert len(read_table(tmp_path / "maze-s0.h5")) == 12
    lines: list[str] = []
    run_many([0], tmp_path, preset_name="smoke", jobs=1, echo=lines.append)
    assert any("resumed at episode 12" in line for line in lines), lines
    a, b = read_table(tmp_path / "maze-s0.h5"), read_table(paths[0])
    for col in a.dtype.names:
        if col not in TIMING:
            assert np.array_equal(a[col], b[col]), col
