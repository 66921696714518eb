"""`lsf compare` (experiments/compare/agents.py): agents, statistics, mixed runs refused, and the
smoke comparison end to end through the run pool (real runs)."""

from __future__ import annotations

import json
import os
import shlex
import shutil
import signal
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest
from click.testing import CliRunner
from scipy import stats

from experiments.compare.agents import (
    Agent,
    AgentJob,
    CompareError,
    RunsIncomplete,
    parse_agents,
    run_agents,
    run_file,
)
from experiments.compare.curves import Curves, load_curves
from experiments.compare.reuse import rows_seed
from experiments.compare.stats import (
    bootstrap_ci,
    episodes_to,
    iqm,
    mean_ci,
    moving_mean,
    summarise,
)
from experiments.run.runfile import Recorder, attr_json, open_run, read_table
from lsf_cli.main import cli


def test_parse_agents() -> None:
    assert parse_agents("fusion,scratch:3,scratch:7") == [
        Agent("fusion"), Agent("scratch", 3), Agent("scratch", 7)]
    assert [a.tag for a in parse_agents("fusion,scratch:5")] == ["fusion", "scratch-5dof"]
    for bad, message in [("scratch", "is not an agent"), ("scratch:16", "is not an agent"),
                         ("fusion:3", "is not an agent"), ("ppo", "is not an agent"),
                         ("scratch:3,scratch:3", "names scratch:3 twice")]:
        with pytest.raises(CompareError, match=message):
            parse_agents(bad)


def test_agent_job_config_is_the_agents_run() -> None:
    job = AgentJob(2, "/tmp/x.h5", "smoke", "crawl", 6, "quick", 10, "cmd", "scratch", 5)
    c = job.config()
    assert (c.ls, c.dof, c.seed, c.episodes, c.physics.step_function) == ("scratch", 5, 2, 6,
                                                                          "quick")
    assert job.key == "scratch:5 s2"  # what the pool reports it by


def test_moving_mean_and_episodes_to_threshold() -> None:
    rng = np.random.default_rng(1)
    x = rng.normal(size=50)
    m = moving_mean(x, 20)
    for e in (0, 7, 19, 20, 49):
        assert m[e] == pytest.approx(x[max(0, e - 19): e + 1].mean())
    ramp = np.arange(100.0)  # the 20-episode mean at episode k (1-based) is k - 10.5
    assert episodes_to(ramp, 30.0) == 41
    assert episodes_to(ramp, 1000.0) is None
    assert episodes_to(np.full(30, 5.0), 1.0) == 20  # the first full window
    assert episodes_to(np.full(8, 5.0), 1.0) == 8  # a short run: one window of all of it


def test_confidence_intervals() -> None:
    values = np.array([1.0, 2.0, 4.0])
    ci, how = mean_ci(values)
    half = stats.t.ppf(0.975, 2) * values.std(ddof=1) / np.sqrt(3)
    assert ci == pytest.approx([values.mean() - half, values.mean() + half])
    assert "Student's t over 3 seeds" == how
    five = np.array([1.0, 2.0, 3.0, 4.0, 10.0])
    ci5, how5 = mean_ci(five)
    assert "bootstrap over 5 seeds" in how5
    assert ci5 is not None
    assert ci5[0] < five.mean() < ci5[1]
    assert five.min() <= ci5[0] and ci5[1] <= five.max()
    assert mean_ci(five) == (ci5, how5)  # a fixed bootstrap seed: the same interval
    assert mean_ci(np.array([3.0]))[0] is None
    lo, hi = bootstrap_ci(np.tile(five[:, None], (1, 3)))
    assert lo.shape == (3,) and np.all(lo == lo[0]) and np.all(hi > lo)


def test_iqm() -> None:
    assert iqm(np.array([0.0, 1.0, 2.0, 3.0, 100.0, -100.0, 1.5, 2.5])) == pytest.approx(
        np.mean([1.0, 1.5, 2.0, 2.5]))


def test_summarise() -> None:
    rng = np.random.default_rng(0)
    fast = Curves("fusion", (0, 1, 2), np.linspace(0, 10, 300) + rng.normal(0, 0.1, (3, 300)))
    slow = Curves("scratch:3", (0, 1, 2), np.linspace(0, 4, 300) + rng.normal(0, 0.1, (3, 300)))
    s = summarise([fast, slow], {"task": "crawl", "physics": {"step_function": "quick"}},
                  final=100)
    a = s["agents"]
    assert a["fusion"]["final_R_mean"] == pytest.approx(fast.R[:, -100:].mean())
    assert s["threshold"] == pytest.approx(0.5 * a["fusion"]["final_R_mean"])
    assert a["fusion"]["episodes_to_threshold"] < 300
    assert a["scratch:3"]["episodes_to_threshold"] is None  # 4 < half of ~8.3
    assert (s["seeds"], s["episodes"], s["step_function"]) == ([0, 1, 2], 300, "quick")
    for entry in a.values():
        assert set(entry) >= {"final_R_mean", "final_R_ci95", "iqm", "episodes_to_threshold"}


def _fake_run(path: Path, seed: int, R: np.ndarray, step_function: str = "quick",
              ls: str = "scratch", episodes: int | None = None) -> Path:
    config = {"task": "crawl", "ls": ls, "dof": 3, "seed": seed, "preset": "smoke",
              "episodes": len(R) if episodes is None else episodes,
              "physics": {"step_function": step_function}}
    with Recorder.create(path, config) as rec:
        for e, r in enumerate(R):
            rec.append("episodes", {"episode": e, "task": "crawl", "R": r})
    return path


def test_mixed_and_unfinished_runs_are_refused(tmp_path: Path) -> None:
    a = _fake_run(tmp_path / "a.h5", 0, np.ones(5))
    b = _fake_run(tmp_path / "b.h5", 1, np.ones(5), ls="fusion")
    curves, shared = load_curves({"scratch:3": [a], "fusion": [b]})  # agents and seeds differ
    assert shared["physics"] == {"step_function": "quick"}
    c = _fake_run(tmp_path / "c.h5", 2, np.ones(5), step_function="step")
    with pytest.raises(CompareError, match=r"mixed runs: .*c\.h5 differ in step function"):
        load_curves({"scratch:3": [a, c]})
    with pytest.raises(CompareError, match="are the same file"):
        load_curves({"scratch:3": [a], "fusion": [a]})
    d = _fake_run(tmp_path / "d.h5", 3, np.ones(5), episodes=9)
    with pytest.raises(CompareError, match="mixed runs"):  # another budget
        load_curves({"scratch:3": [a, d]})
    with pytest.raises(CompareError, match="5 of 9 episodes done"):
        load_curves({"scratch:3": [d]})
    with pytest.raises(CompareError, match="no such run file"):
        load_curves({"scratch:3": [tmp_path / "missing.h5"]})


def test_cli_bad_input_is_one_line() -> None:
    runner = CliRunner()
    for args, message in [
        (["maze", "--out", "x"], "compare runs one stage"),
        (["crawl", "--agents", "fusion,sarsa", "--out", "x"], "'sarsa' is not an agent"),
        (["crawl", "--seeds", "3-1", "--out", "x"], "is empty"),
        (["crawl", "--episodes", "0", "--out", "x"], "--episodes 0 must be at least 1"),
        (["turn-left", "--fusion-from", "x*.h5", "--out", "x"], "--fusion-from reads crawl "
                                                               "stages: give TASK crawl"),
    ]:
        res = runner.invoke(cli, ["compare", *args])
        assert res.exit_code == 2, res.output
        assert message in res.output and len(res.output.strip().splitlines()) == 1


@pytest.mark.integration
def test_smoke_comparison_end_to_end(tmp_path: Path) -> None:
    """The done-when command: real runs through the pool, the figure, the tables; a rerun
    skips the finished runs and writes the same table."""
    out = tmp_path / "D"
    args = ["compare", "crawl", "--preset", "smoke", "--agents", "fusion,scratch:3",
            "--seeds", "0-1", "--out", str(out), "--jobs", "2"]
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 0, res.output
    lines = res.output.splitlines()
    # one pool over every (agent, seed) job, seed-major: scratch:3 s0 shares the cores with
    # fusion s0 (one pool per agent would start fusion s1 second, and scratch:3 only after)
    assert _started(lines) == ["fusion s0", "scratch:3 s0", "fusion s1", "scratch:3 s1"]
    first_done = next(i for i, line in enumerate(lines) if ": done, " in line)
    assert lines.index(f"scratch:3 s0: started ({out.resolve()}/crawl-scratch-3dof-s0.log)") \
        < first_done
    assert sorted(line.split(": done, ")[0] for line in lines if ": done, " in line) == [
        "fusion s0", "fusion s1", "scratch:3 s0", "scratch:3 s1"]
    for name in ("compare.png", "compare.pdf", "compare.md", "compare.json"):
        assert (out / name).stat().st_size > 0
    table = json.loads((out / "compare.json").read_text())
    assert set(table) >= {"agents", "seeds", "episodes", "step_function"}
    assert table["seeds"] == [0, 1] and table["episodes"] == 8
    assert table["step_function"] == "step"
    assert set(table["agents"]) == {"fusion", "scratch:3"}
    for name, tag in (("fusion", "fusion"), ("scratch:3", "scratch-3dof")):
        per_seed = [read_table(out / f"crawl-{tag}-s{s}.h5")["R"].mean() for s in (0, 1)]
        entry = table["agents"][name]
        assert entry["final_R_mean"] == pytest.approx(np.mean(per_seed))
        lo, hi = entry["final_R_ci95"]
        assert lo <= entry["final_R_mean"] <= hi
        assert "episodes_to_threshold" in entry and "iqm" in entry
    assert "| fusion |" in (out / "compare.md").read_text()
    again = CliRunner().invoke(cli, args)
    assert again.exit_code == 0, again.output
    assert "4 finished, 0 to run" in again.output
    assert json.loads((out / "compare.json").read_text()) == table


def _started(lines: list[str]) -> list[str]:
    return [line.split(": started (")[0] for line in lines if ": started (" in line]


def _stop_on(line_end: str, sig: int, lines: list[str]) -> Callable[[str], None]:
    """An echo that keeps the lines and sends ``sig`` to this process (the one of the pool,
    as a terminal or a scheduler would) when a line ends with ``line_end``."""

    def echo(line: str) -> None:
        lines.append(line)
        if line.endswith(line_end):
            os.kill(os.getpid(), sig)

    return echo


AGENTS = [Agent("fusion"), Agent("scratch", 3)]


@pytest.mark.integration
def test_a_stop_names_every_agent_and_seed_in_the_pools_order(tmp_path: Path) -> None:
    """SIGTERM once fusion s0 started (real pool, smoke runs): it stops (before its first
    episode, or after its episode in progress, checkpointed), the others are not started,
    the message lists them seed-major, and the exit code is 143."""
    lines: list[str] = []
    with pytest.raises(RunsIncomplete) as e:
        run_agents("crawl", AGENTS, [0, 1], tmp_path, preset_name="smoke", jobs=1,
                   echo=_stop_on("crawl-fusion-s0.log)", signal.SIGTERM, lines))
    assert _started(lines) == ["fusion s0"]
    assert "fusion s0: stopped, checkpointed" in lines
    assert str(e.value) == ("fusion s0, scratch:3 s0, fusion s1, scratch:3 s1 stopped, "
                            "checkpointed; rerun the same command to resume them")
    assert e.value.interrupted and e.value.exit_code == 128 + signal.SIGTERM


@pytest.mark.integration
def test_a_failure_names_its_agent_and_seed(tmp_path: Path) -> None:
    """fusion s0's worker cannot open its log (a directory is in the way) and dies; the pool
    goes on with scratch:3 s0, stopped by SIGINT once started: one line each, naming the agent
    and the seed; exit 1 (a failure, not only a stop)."""
    fusion_log = run_file(tmp_path, "crawl", AGENTS[0], 0).with_suffix(".log")
    fusion_log.mkdir()
    lines: list[str] = []
    with pytest.raises(RunsIncomplete) as e:
        run_agents("crawl", AGENTS, [0, 1], tmp_path, preset_name="smoke", jobs=1,
                   echo=_stop_on("crawl-scratch-3dof-s0.log)", signal.SIGINT, lines))
    failed = (f"fusion s0 failed: its worker process died (exit code 1) (see {fusion_log})")
    assert _started(lines) == ["fusion s0", "scratch:3 s0"]
    assert failed in lines and "scratch:3 s0: stopped, checkpointed" in lines
    assert str(e.value) == (f"{failed}; scratch:3 s0, fusion s1, scratch:3 s1 stopped, "
                            "checkpointed; rerun the same command to resume them")
    assert not e.value.interrupted and e.value.exit_code == 1


# ----------------------------------------------------- crawl stages of maze runs (--fusion-from)
MAZE_CRAWL = 16  # episodes of the smoke maze run's crawl stage (experiments.config)
TIMING = ("wall_s", "ode_s")


@pytest.fixture(scope="module")
def crawl_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """`lsf run crawl --preset smoke --seed 0 --episodes 16`: as long as the smoke maze run's
    crawl stage (tests/conftest.py: smoke_maze, `lsf run maze --preset smoke --seed 0`)."""
    out = tmp_path_factory.mktemp("crawl-run") / "crawl-fusion-s0.h5"
    res = CliRunner().invoke(cli, ["run", "crawl", "--preset", "smoke", "--seed", "0",
                                   "--episodes", str(MAZE_CRAWL), "--out", str(out)])
    assert res.exit_code == 0, res.output
    return out


def _first_episodes(path: Path, n: int) -> dict[str, np.ndarray]:
    """What a run's first ``n`` episodes wrote, but for the timing columns: their rows, the
    modules created in them (removed: as at their end) and their selection events."""
    episodes = read_table(path)[:n].copy()
    for column in TIMING:
        episodes[column] = 0.0
    modules = read_table(path, "modules")
    modules = modules[modules["created"] < n].copy()
    modules["removed"][modules["removed"] >= n] = -1
    selection = read_table(path, "selection")
    return {"episodes": episodes, "modules": modules,
            "selection": selection[selection["episode"] < n]}


def test_the_crawl_stage_of_a_maze_run_is_the_crawl_run(smoke_maze: Any, crawl_run: Path
                                                        ) -> None:
    """Bit for bit: every row of the crawl stage of `lsf run maze` (episodes, modules,
    selection events; not the wall times) is that of `lsf run crawl`, same seed and preset."""
    maze, crawl = _first_episodes(smoke_maze.path, MAZE_CRAWL), _first_episodes(crawl_run,
                                                                                 MAZE_CRAWL)
    assert len(read_table(crawl_run)) == MAZE_CRAWL
    assert set(read_table(smoke_maze.path)["task"][MAZE_CRAWL:]) == {b"turn-left",
                                                                      b"turn-right", b"maze"}
    assert len(crawl["modules"]) > 1 and len(crawl["selection"]) > MAZE_CRAWL
    for table, rows in crawl.items():
        assert maze[table].dtype == rows.dtype and maze[table].tobytes() == rows.tobytes(), table


def _compare(*args: str) -> Any:
    return CliRunner().invoke(cli, ["compare", "crawl", "--preset", "smoke", *args])


def test_fusion_from_reads_the_fusion_rows_and_runs_the_others(smoke_maze: Any,
                                                              crawl_run: Path,
                                                              tmp_path: Path) -> None:
    """The fusion agent's rows are the maze run's first 8 (those of `lsf run crawl`); scratch:3
    runs as without --fusion-from; the JSON and the table name the file."""
    out = tmp_path / "D"
    pattern = str(smoke_maze.path.parent / "maze-s*.h5")
    res = _compare("--agents", "scratch:3,fusion", "--seeds", "0", "--episodes", "8",
                   "--fusion-from", pattern, "--out", str(out))
    assert res.exit_code == 0, res.output
    assert f"fusion s0: the first 8 crawl episodes of {smoke_maze.path}" in res.output
    assert "1 runs of crawl (1 agents x 1 seeds" in res.output
    assert _started(res.output.splitlines()) == ["scratch:3 s0"]
    table = json.loads((out / "compare.json").read_text())
    assert list(table["agents"]) == ["scratch:3", "fusion"] and table["episodes"] == 8
    assert table["agents"]["fusion"]["final_R_per_seed"] == [read_table(crawl_run)["R"][:8].mean()]
    scratch = read_table(out / "crawl-scratch-3dof-s0.h5")["R"]
    assert table["agents"]["scratch:3"]["final_R_per_seed"] == [scratch.mean()]
    assert table["fusion_from"] == {"pattern": pattern, "files": [str(smoke_maze.path)],
                                    "episodes": 8}
    assert not (out / "crawl-fusion-s0.h5").exists()
    assert f"crawl episodes of `{smoke_maze.path}` (read, not run)" in (out / "compare.md"
                                                                        ).read_text()


def _refused(res: Any, message: str) -> None:
    assert res.exit_code == 2, res.output
    assert message in res.output and len(res.output.strip().splitlines()) == 1, res.output


def test_fusion_from_refuses_files_that_differ(smoke_maze: Any, crawl_run: Path,
                                               tmp_path: Path) -> None:
    """One line naming the file and the difference, before any run; nothing written."""
    maze = smoke_maze.path
    out = tmp_path / "D"
    given = ["--agents", "fusion,scratch:3", "--out", str(out), "--seeds", "0"]
    sequence = "its sequence (crawl 16, turn-left 8, turn-right 8, maze 4)"
    for args, message in [
        (["--step-function", "quick"], "other step function (step, the comparison's is quick)"),
        (["--preset", "paper"], "other crawl settings: preset (source 'smoke', now 'paper'); "),
        (["--episodes", "17"], f"too few episodes: {sequence} starts with 16 crawl episodes, "
                               "the comparison has 17"),
    ]:
        _refused(_compare(*given, "--episodes", "16", "--fusion-from", str(maze), *args),
                 f"{maze}: {message}")
    _refused(_compare(*given, "--seeds", "0-1", "--episodes", "16", "--fusion-from", str(maze)),
             f"--fusion-from '{maze}' matches no run of seed 1")
    both = tmp_path / "both"
    both.mkdir()
    for path in (maze, crawl_run):
        (both / path.name).symlink_to(path)
    _refused(_compare(*given, "--episodes", "16", "--fusion-from", str(both / "*.h5")),
             f"{both / crawl_run.name} and {both / maze.name} are both runs of seed 0")
    _refused(_compare(*given, "--fusion-from", str(tmp_path / "none*.h5")),
             f"--fusion-from '{tmp_path / 'none*.h5'}' matches no file")
    _refused(_compare("--agents", "scratch:3", "--out", str(out), "--fusion-from", str(maze)),
             "--fusion-from reads crawl stages: give TASK crawl and the fusion agent")
    assert not out.exists()


#: A writer that `lsf run` could be: the run file open to append (experiments.run.runfile.Recorder),
#: its rows 10..15 appended and flushed when told, open until told again.
WRITER = """
import sys
from experiments.run.runfile import Recorder, attr_json, open_run, read_table
rows = read_table(sys.argv[2])
with Recorder.open(sys.argv[1]) as rec:
    print("open", flush=True)
    sys.stdin.readline()
    for row in rows[10:16]:
        rec.append("episodes", {k: row[k] for k in rows.dtype.names})
    rec.flush()
    print("appended", flush=True)
    sys.stdin.readline()
"""


def test_fusion_from_reads_a_run_being_written(smoke_maze: Any, tmp_path: Path) -> None:
    """A maze run cut back to 10 episodes (as an interrupted one) and open in its writer:
    refused (10 of 16 done); once the writer has appended its 16th crawl episode, read while it
    is still open, and never changed; the JSON records the command."""
    live = tmp_path / "live" / "maze-s0.h5"
    live.parent.mkdir()
    shutil.copy(smoke_maze.path, live)
    with h5py.File(live, "r+") as f:
        f["episodes"].resize((10,))
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    writer = subprocess.Popen([sys.executable, "-c", WRITER, str(live), str(smoke_maze.path)],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)
    assert writer.stdin is not None and writer.stdout is not None
    try:
        assert writer.stdout.readline().strip() == "open"
        out = tmp_path / "D"
        args = ["compare", "crawl", "--preset", "smoke", "--agents", "fusion", "--seeds", "0",
                "--episodes", "16", "--fusion-from", str(live.parent / "*.h5"), "--out", str(out)]
        _refused(CliRunner().invoke(cli, args), f"{live}: too few episodes: 10 of the 16 crawl "
                                                "episodes done")
        writer.stdin.write("append\n")
        writer.stdin.flush()
        assert writer.stdout.readline().strip() == "appended"
        before = live.read_bytes()
        lsf = Path(sys.executable).with_name("lsf")
        res = subprocess.run([str(lsf), *args], capture_output=True, text=True, env=env,
                             timeout=120, check=False)
        assert res.returncode == 0, res.stderr
        assert live.read_bytes() == before
        writer.stdin.write("close\n")
        writer.stdin.flush()
        assert writer.wait(timeout=60) == 0
    finally:
        if writer.poll() is None:
            writer.kill()
    table = json.loads((out / "compare.json").read_text())
    assert table["command"] == shlex.join(["lsf", *args])
    R = read_table(smoke_maze.path)["R"][:MAZE_CRAWL]
    assert table["agents"]["fusion"]["final_R_per_seed"] == [R.mean()]


def test_a_branch_holds_its_sources_seed_before_the_branch(smoke_maze: Any, tmp_path: Path
                                                           ) -> None:
    """`lsf run maze --seed 1 --branch` of the seed-0 maze run at episode 16 (one turn-left
    episode on): its crawl rows are seed 0's, served as seed 0, never as seed 1."""
    branch = tmp_path / "runs" / "maze-s1.h5"
    res = CliRunner().invoke(cli, ["run", "maze", "--preset", "smoke", "--seed", "1",
                                   "--episodes", "17", "--branch", str(smoke_maze.path),
                                   "--from-episode", "16", "--out", str(branch)])
    assert res.exit_code == 0, res.output
    given = ["--agents", "fusion", "--episodes", "16", "--out", str(tmp_path / "D")]
    _refused(_compare(*given, "--seeds", "1", "--fusion-from", str(branch)),
             f"--fusion-from '{branch}' matches no run of seed 1")
    res = _compare(*given, "--seeds", "0", "--fusion-from", str(branch))
    assert res.exit_code == 0, res.output
    table = json.loads((tmp_path / "D" / "compare.json").read_text())
    R = read_table(smoke_maze.path)["R"][:MAZE_CRAWL]
    assert table["agents"]["fusion"]["final_R_per_seed"] == [R.mean()]
    with open_run(branch) as f:
        source = attr_json(f, "branch")
    assert rows_seed(branch, {"seed": 1}, source, 16) == 0
    with pytest.raises(CompareError, match="its first 17 episodes are of two seeds"):
        rows_seed(branch, {"seed": 1}, source, 17)  # a branch taken before the episodes read
