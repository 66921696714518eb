"""Files written by older lsf (tests/data/old; its README says which commit wrote each, and how):
a format-0 and a format-1 checkpoint whose configs lack a field added since resume with this lsf
to the old code's own continuation, bit for bit; `lsf show`, `lsf plot` and `lsf bench maze` read
an `lsf-run/1` run file. Expected values come from the old files' own rows (h5py)."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from experiments.run import checkpoint
from experiments.run.runfile import TABLES, read_config
from lsf_cli.main import cli

DATA = Path(__file__).with_name("data") / "old"
#: the options the old runs were made with (tests/data/old/README.md: A)
ARGS = ["run", "turn-left", "--ls", "scratch", "--dof", "3", "--preset", "smoke", "--seed", "0",
        "--checkpoint-every", "2", "--record-poses", "1"]
TIMING = ("wall_s", "ode_s")


def raw(path: Path) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], dict[str, object]]:
    """Tables, poses and attributes of an HDF5 run file, read with h5py alone."""
    with h5py.File(path, "r") as f:
        tables = {k: f[k][...] for k in TABLES if k in f}
        poses = {k: f["poses"][k][...] for k in f.get("poses", {})}
        return tables, poses, dict(f.attrs)


def copy_old(name: str, dst: Path, with_checkpoint: bool = True) -> Path:
    out = dst / name
    shutil.copyfile(DATA / name, out)
    if with_checkpoint:
        shutil.copyfile(checkpoint.checkpoint_path(DATA / name), checkpoint.checkpoint_path(out))
    return out


@pytest.mark.parametrize("fmt", [0, 1])
def test_an_old_checkpoint_resumes_to_the_old_codes_own_continuation(fmt: int,
                                                                      tmp_path: Path) -> None:
    """The old run (4 episodes, its checkpoint at 4), continued by this lsf to 8 episodes, is
    the old code's continuation: every column of every table the old file has (but timings)
    and the poses of episode 1 (every link's pose, as the old code recorded them), bit for bit.
    The config lacks tasks.turn_abbreviation_scale: the run keeps 1.0, the behaviour from
    before the field (LEGACY_VALUES), not today's 0.5."""
    out = copy_old(f"f{fmt}-turn-left.h5", tmp_path)
    with h5py.File(checkpoint.checkpoint_path(out), "r") as f:
        assert int(f.attrs.get("format", 0)) == fmt and int(f.attrs["episodes_done"]) == 4
        saved = json.loads(f.attrs["meta"])["config"]
    assert "turn_abbreviation_scale" not in saved["tasks"]
    res = CliRunner().invoke(cli, [*ARGS, "--episodes", "8", "--resume", "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "at episode 4/8" in res.output
    got, got_poses, _ = raw(out)
    want, want_poses, _ = raw(DATA / f"f{fmt}-turn-left-cont.h5")
    assert len(want["episodes"]) == 8
    for name, rows in want.items():
        assert len(got[name]) == len(rows), name
        for col in rows.dtype.names:
            if col not in TIMING:
                assert np.array_equal(got[name][col], rows[col]), (name, col)
    for name in set(got) - set(want):  # tables the old schema did not have: empty here
        assert len(got[name]) == 0, name
    assert sorted(got_poses) == sorted(want_poses) == ["ep1"]
    assert want_poses["ep1"].shape[1:] == (18, 7)  # every link's pose
    assert got_poses["ep1"].tobytes() == want_poses["ep1"].tobytes()
    assert read_config(out)["tasks"]["turn_abbreviation_scale"] == 1.0
    assert "keeping the run's own values" in res.output  # the note may list only the first few
    assert ("format 0" in res.output and "could not be verified" in res.output) == (fmt == 0)


@pytest.mark.parametrize("fmt", [0, 1])
def test_show_and_plot_read_an_old_run_file(fmt: int, tmp_path: Path) -> None:
    path = copy_old(f"f{fmt}-turn-left.h5", tmp_path, with_checkpoint=False)
    tables, _, attrs = raw(path)
    assert attrs["schema"] == ("lsf-run/1" if fmt == 0 else "lsf-run/2")
    n = len(tables["episodes"])
    res = CliRunner().invoke(cli, ["show", str(path)])
    assert res.exit_code == 0, res.output
    assert re.search(rf"^episodes\s+{n} done / {n} configured$", res.output, re.M), res.output
    r = tables["episodes"]["R"][-min(n, 10):].mean()
    assert re.search(rf"^\s+turn-left\s+{n} episodes\s+last R {r:+.4f}", res.output, re.M)
    res = CliRunner().invoke(cli, ["plot", str(path), "--out", str(tmp_path / "figs")])
    assert res.exit_code == 0, res.output
    for k in (4, 5, 6, 7):  # fig 7 from the old poses of episode 1
        assert (tmp_path / "figs" / f"fig{k}.png").stat().st_size > 1000


def test_show_plot_and_bench_maze_read_a_schema_1_maze_run(tmp_path: Path) -> None:
    """The smoke HumanoidMaze written by lsf before schema 2 (no evaluations, subtasks or
    calibration): each command reads it and reports what its rows hold."""
    path = copy_old("f0-maze.h5", tmp_path, with_checkpoint=False)
    tables, poses, attrs = raw(path)
    assert attrs["schema"] == "lsf-run/1" and "evaluations" not in tables
    ep = tables["episodes"]
    config = json.loads(str(attrs["config"]))
    stages = [(str(t), int(k)) for t, k in config["stages"]]
    assert [t for t, _ in stages] == ["crawl", "turn-left", "turn-right", "maze"]
    counts = {t: int(np.count_nonzero(ep["task"] == t.encode())) for t, _ in stages}
    assert counts == dict(stages)

    res = CliRunner().invoke(cli, ["show", str(path)])
    assert res.exit_code == 0, res.output
    assert re.search(rf"^episodes\s+{len(ep)} done / {len(ep)} configured$", res.output, re.M)
    for task, k in counts.items():
        assert re.search(rf"^\s+{task}\s+{k} episodes\s", res.output, re.M), (task, res.output)

    res = CliRunner().invoke(cli, ["plot", str(path), "--out", str(tmp_path / "figs")])
    assert res.exit_code == 0, res.output
    assert sorted(poses) == [f"ep{len(ep) - 1}"]  # the last maze episode, for fig 7
    for k in (4, 5, 6, 7):
        assert (tmp_path / "figs" / f"fig{k}.png").stat().st_size > 1000

    out = tmp_path / "bench" / "maze.json"
    res = CliRunner().invoke(cli, ["bench", "maze", str(path), "--window", "4", "--out",
                                   str(out)])
    assert res.exit_code == 0, res.output
    s = json.loads(out.read_text())
    assert s["episodes_done"] == len(ep) and s["git_commit"] == attrs["git_commit"]
    assert [(st["task"], st["episodes"]) for st in s["stages"]] == list(counts.items())
    for st in s["stages"]:
        rows = ep[ep["task"] == st["task"].encode()]
        assert st["last4"]["R"] == pytest.approx(rows["R"][-4:].mean(), abs=1e-4), st["task"]
        assert st["first4"]["R"] == pytest.approx(rows["R"][:4].mean(), abs=1e-4), st["task"]
    maze = s["maze"]
    goals = ep["return"][ep["task"] == b"maze"] >= config["maze"]["goal_reward"]
    assert maze["goals_learning"] == int(np.count_nonzero(goals))
    assert maze["evaluations"] == [] and maze["subtasks"] == {}  # schema 1 has none
    assert maze["final_evaluations"]["maze_success"] is False
    assert maze["final_evaluations"]["episode"] is None
    assert maze["calibration"]["durations"] is None
