"""The mixed primitive schedule (docs/maze.md §11, issue 19 §2): which episodes are chained, what
a chained episode records and changes, its resume after a kill, and the sequential schedule
untouched. On the real smoke HumanoidMaze run with ``--primitive-schedule mixed``
(tests/conftest.py ``smoke_mixed``: crawl 16, turn-left 8, turn-right 8, maze 4)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from experiments.config import config_from_dict, preset
from experiments.run import checkpoint
from experiments.run.resume import RunError, plan, with_source_sections
from experiments.run.runfile import TABLES, open_run, read_config, read_table
from experiments.run.runner import Branch, episode_dicts, load_agent_state, make_agent
from robot.sim import Simulator
from tasks.schedule import Schedule, ScheduleConfig, chained

LSF = str(Path(sys.executable).with_name("lsf"))
ENV = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
KILLED_IN_CHECKPOINT = str(Path(__file__).with_name("lsf_killed_in_checkpoint.py"))
MIXED = ["run", "maze", "--preset", "smoke", "--seed", "0", "--primitive-schedule", "mixed",
         "--checkpoint-every", "4", "--episodes", "32"]
TIMING = ("wall_s", "ode_s")
PRIMITIVES = {"crawl", "turn-left", "turn-right"}


def expected_chained(stages: tuple[tuple[str, int], ...], share_quarter: bool = True) -> list[int]:
    """The chained episodes of a share of 1/4, written out: every 4th episode (k = 3, 7, ...) of
    each primitive stage but the first."""
    out, start = [], 0
    for i, (task, n) in enumerate(stages):
        if i > 0 and task in PRIMITIVES:
            out += [start + k for k in range(n) if k % 4 == 3]
        start += n
    return out


def before(name: str, rows: np.ndarray, n: int) -> np.ndarray:
    """A table's rows as a run of the first ``n`` episodes has them."""
    if name != "modules":
        return rows[rows["episode"] < n]
    rows = rows[rows["created"] < n].copy()
    rows["removed"][rows["removed"] >= n] = -1
    return rows


def assert_same_tables(path: Path, reference: Path, n: int) -> None:
    """Every table equal to the reference's first ``n`` episodes' but the timings, bit for
    bit."""
    with open_run(path) as f, open_run(reference) as g:
        for name in TABLES:
            a, b = f[name][...], before(name, g[name][...], n)
            assert a.dtype == b.dtype and len(a) == len(b), (name, len(a), len(b))
            for col in a.dtype.names or ():
                if col not in TIMING:
                    assert np.array_equal(a[col], b[col]), (name, col)


# ----------------------------------------------------------------------------- the rule
def test_the_chained_episodes_are_evenly_spread_and_fixed_by_the_share() -> None:
    assert [k for k in range(12) if chained(k, 0.25)] == [3, 7, 11]
    assert all(chained(k, 1.0) for k in range(5))
    assert [k for k in range(30) if chained(k, 0.1)] == [9, 19, 29]
    for share in (0.25, 0.29, 0.1, 1 / 3, 0.7):  # ⌊n·share⌋ of the first n, exactly
        assert sum(chained(k, share) for k in range(1000)) == int(1000 * share + 1e-9)
    sched = Schedule.of([("crawl", 8), ("turn-left", 8), ("turn-right", 4), ("maze", 8)])
    mixed = ScheduleConfig("mixed")
    got = [e for e in range(28) if sched.chained(e, mixed, PRIMITIVES)]
    assert got == expected_chained(sched.stages) == [11, 15, 19]  # not crawl's, not the maze's
    assert not any(sched.chained(e, ScheduleConfig(), PRIMITIVES) for e in range(28))
    assert sched.introduced(8) == ("crawl", "turn-left") and sched.introduced(7) == ("crawl",)


@pytest.mark.parametrize(("kwargs", "needle"), [
    ({"primitive_schedule": "shuffled"}, "primitive_schedule='shuffled' is unknown"),
    ({"mixed_share": 0.0}, "mixed_share=0.0 must be in (0, 1]"),
    ({"chain_segment": -1.0}, "chain_segment=-1.0 must be positive"),
])
def test_bad_schedule_settings_are_one_line_errors(kwargs: dict[str, Any], needle: str) -> None:
    with pytest.raises(ValueError) as e:
        ScheduleConfig(**kwargs)
    assert needle in str(e.value) and "\n" not in str(e.value)


def test_mixed_needs_the_maze_sequence_from_the_command(tmp_path: Path) -> None:
    res = subprocess.run([LSF, "run", "crawl", "--preset", "smoke", "--primitive-schedule",
                          "mixed", "--out", str(tmp_path / "c.h5")], capture_output=True,
                         text=True, env=ENV, timeout=120, check=False)
    assert res.returncode == 2 and res.stderr.count("\n") == 1, res.stderr
    assert "use it with the task maze" in res.stderr and not (tmp_path / "c.h5").exists()


# ----------------------------------------------------------------------------- the smoke run
@pytest.fixture(scope="module")
def mixed(smoke_mixed: Any) -> dict[str, Any]:
    path = smoke_mixed.path
    return {"run": smoke_mixed, "episodes": read_table(path),
            "subtasks": read_table(path, "subtasks")}


def test_chained_episodes_and_their_segments_are_recorded(mixed: dict[str, Any]) -> None:
    config, ep, sub = mixed["run"].config, mixed["episodes"], mixed["subtasks"]
    chain = expected_chained(config.stages)
    assert chain == [19, 23, 27, 31]
    assert list(ep["episode"][ep["chained"]]) == chain
    for e in chain:
        row, seg = ep[e], sub[sub["episode"] == e]
        task = row["task"].decode()
        assert len(seg) >= 2 and list(seg["index"]) == list(range(len(seg)))
        assert (seg["task"][-1].decode(), seg["module"][-1]) == (task, row["module"])  # T by B
        introduced = {"crawl", "turn-left"} if e < 24 else PRIMITIVES
        assert {t.decode() for t in seg["task"]} <= introduced and seg["learning"].all()
        mine = seg[seg["module"] == row["module"]]
        assert row["return"] == pytest.approx(mine["return"].sum(), abs=1e-12)
        assert row["R"] == pytest.approx(mine["return"].sum() / mine["duration"].sum())
        assert row["duration"] == pytest.approx(seg["duration"].sum(), abs=1e-9)
        assert row["actions"] == seg["actions"].sum()
        drawn, step = seg["duration"][:-1], config.schedule.chain_segment
        assert np.all(drawn >= step - 1e-9)  # each ran its chain_segment (none ended early)
        assert drawn.sum() >= config.tasks.max_time - step - 1e-9  # the last: at most one left
    # only chained and maze episodes have segments; the maze's are its own
    assert set(np.unique(sub["episode"])) == {*chain, *range(32, 36)}
    assert {t.decode() for t in sub["task"][sub["episode"] >= 32]} <= PRIMITIVES


def test_the_maze_calibrates_from_episodes_that_are_not_chained(mixed: dict[str, Any]) -> None:
    run = mixed["run"]
    with open_run(run.path) as f:
        calibration = {c["task"]: c for c in json.loads(f.attrs["calibration"])}
    assert calibration["turn-left"]["episodes"] == calibration["turn-right"]["episodes"] == 6
    agent = run.agent
    fresh = make_agent(run.config)  # a checkpoint without recent episodes rebuilds the same
    fresh.fill_recent(episode_dicts(mixed["episodes"]))
    for name in PRIMITIVES:
        assert fresh.states[name].recent == agent.states[name].recent
        assert len(agent.states[name].recent) == (16 if name == "crawl" else 6)


def module_state(agent: Any) -> dict[int, tuple[str, int]]:
    """Per behavior module of a primitive: its statistics and N_epsB."""
    return {b.id: (json.dumps({k: np.asarray(v).tolist() for k, v in b.stats.state_dict().items()}),
                   b.policy.learner.n_episodes)
            for name in PRIMITIVES for b in agent.states[name].pool}


def task_state(agent: Any) -> dict[str, tuple]:
    """Per primitive task: n_T, its current module and its recent episodes (calibration)."""
    return {name: (st.n_t, None if st.current is None else st.current.id, list(st.recent))
            for name, st in agent.states.items() if name in PRIMITIVES}


def test_a_chained_episode_updates_only_bs_statistics(mixed: dict[str, Any]) -> None:
    """From the snapshot at the turn-left stage's start, the run's episodes 16-23 again: the
    chained episode 23 (a crawl segment in it) changes B's statistics, B's N_epsB (by one)
    and T's n_T, and no other module's statistics or N_epsB, no other task's counters,
    current module or recent episodes; the modules that ran a segment learned."""
    run, ep, sub = mixed["run"], mixed["episodes"], mixed["subtasks"]
    c = checkpoint.read_snapshot(run.path, 16)
    agent = make_agent(run.config)
    load_agent_state(agent, c.arrays)
    rng, sim = checkpoint.restore_rng(c.meta["rng"]), Simulator(run.config.physics.sim_config())
    for e in range(16, 23):
        res, row = agent.episode(sim, rng)
        assert res.ret == ep["return"][e] and row["chained"] == (e == 19)
    modules, tasks = module_state(agent), task_state(agent)
    weights = {b.id: b.policy.wf.theta.copy() for n in PRIMITIVES for b in agent.states[n].pool}
    res, row = agent.episode(sim, rng)
    assert row["chained"] and row["task"] == "turn-left"
    assert (res.ret, res.R, res.duration) == (ep["return"][23], ep["R"][23], ep["duration"][23])
    b = row["module"]
    modules_after, tasks_after = module_state(agent), task_state(agent)
    assert modules_after[b][0] != modules[b][0]  # B's statistics
    assert modules_after[b][1] == modules[b][1] + 1  # one episode, however many segments
    assert {m: v for m, v in modules_after.items() if m != b} == {
        m: v for m, v in modules.items() if m != b}
    n_t, current, recent = tasks["turn-left"]
    assert tasks_after["turn-left"] == (n_t + 1, current, recent)  # no calibration record
    assert {t: v for t, v in tasks_after.items() if t != "turn-left"} == {
        t: v for t, v in tasks.items() if t != "turn-left"}
    ran = {int(m) for m in sub["module"][sub["episode"] == 23]}
    others = ran - {b}
    for m in ran:  # every module that ran a segment learned
        (module,) = [x for n in PRIMITIVES for x in agent.states[n].pool if x.id == m]
        assert not np.array_equal(module.policy.wf.theta, weights[m]), m
    assert others and others <= {x.id for x in agent.states["crawl"].pool}  # T's: B's


def test_a_mixed_run_killed_midway_resumes_bit_identical(mixed: dict[str, Any],
                                                         tmp_path: Path) -> None:
    """`lsf run ... --primitive-schedule mixed --episodes 32` (the primitive stages: cheaper)
    SIGKILLed while it writes the checkpoint at episode 24 (its 7th), after the chained
    episodes 19 and 23: resumed from episode 20, it ends equal to the uninterrupted run's
    first 32 episodes."""
    out = tmp_path / "k.h5"
    cmd = [sys.executable, KILLED_IN_CHECKPOINT, "7", *MIXED, "--out", str(out)]
    res = subprocess.run(cmd, capture_output=True, text=True, env=ENV, timeout=300, check=False)
    assert res.returncode == -9, res.stderr
    assert checkpoint.read(out).episodes_done == 20
    res = subprocess.run([LSF, *MIXED, "--out", str(out), "--resume"], capture_output=True,
                         text=True, env=ENV, timeout=300, check=False)
    assert res.returncode == 0, res.stderr
    assert "at episode 20/32" in res.stdout
    assert_same_tables(out, mixed["run"].path, 32)
    assert read_config(out)["schedule"] == read_config(mixed["run"].path)["schedule"]


def test_sequential_is_the_mixed_run_until_its_first_chained_episode(
        mixed: dict[str, Any], smoke_maze: Any) -> None:
    """The sequential smoke run (the session's reference) and the mixed one share every row
    before episode 19; the sequential run has no chained episode and no segment rows."""
    seq, ep = read_table(smoke_maze.path), mixed["episodes"]
    for col in ep.dtype.names or ():
        if col not in TIMING:
            assert np.array_equal(seq[col][:19], ep[col][:19]), col
    assert not seq["chained"].any()
    assert set(np.unique(read_table(smoke_maze.path, "subtasks")["episode"])) <= set(range(32, 36))
    assert read_config(smoke_maze.path)["schedule"]["primitive_schedule"] == "sequential"


# ----------------------------------------------------------------------------- configs
def test_a_branch_may_set_the_schedule_before_the_turns_only(smoke_maze: Any,
                                                             tmp_path: Path) -> None:
    """Planned only: mixed may start at the turn-left stage (16), not after it (24); a branch
    takes its source's schedule unless it sets one; old configs read sequential."""
    mix = preset("smoke", task="maze", seed=2, schedule=ScheduleConfig("mixed", 0.5, 0.15))
    start = plan(mix, tmp_path / "a.h5", False, False, Branch(smoke_maze.path, 16))
    assert start.ckpt is not None and start.config.schedule.mixed
    with pytest.raises(RunError, match="schedule.mixed_share"):
        plan(mix, tmp_path / "b.h5", False, False, Branch(smoke_maze.path, 24))
    source = json.loads(json.dumps(mix.to_dict()))
    assert with_source_sections(preset("smoke", task="maze"), source).schedule == mix.schedule
    del source["schedule"]  # a run made before the schedule existed
    assert config_from_dict(source).schedule == ScheduleConfig()


def test_readers_leave_chained_episodes_out_or_mark_them(mixed: dict[str, Any],
                                                         tmp_path: Path) -> None:
    """`lsf bench maze` counts them per stage and keeps their segments out of the maze's
    subtask figures; Figs. 4-6 leave them out and say so; `lsf show` prints the schedule."""
    from click.testing import CliRunner

    from experiments.analysis.plots import plot_runs
    from experiments.bench.maze import summarize
    from lsf_cli.main import cli

    path, sub = mixed["run"].path, mixed["subtasks"]
    s = summarize(path, window=4)
    assert [st["chained"] for st in s["stages"]] == [0, 2, 2, 0]
    assert s["stages"][1]["episodes"] == 8
    first = s["stages"][1]["first4"]  # 16, 17, 18, 20: the chained 19 left out
    assert first["episodes"] == [16, 20]
    assert first["R"] == round(float(np.mean(mixed["episodes"]["R"][[16, 17, 18, 20]])), 4)
    maze_rows = int(np.count_nonzero(sub["episode"] >= 32))
    assert sum(t["executions"] for t in s["maze"]["subtasks"].values()) == maze_rows
    said: list[str] = []
    plot_runs([path], tmp_path, ("6",), echo=said.append)
    assert any("4 chained episodes" in line and "left out of Figs. 4-6" in line for line in said)
    out = CliRunner().invoke(cli, ["show", str(path)]).output
    assert "schedule       mixed (chained: 0.25" in out and "2 chained)" in out
