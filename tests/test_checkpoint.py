"""Checkpoint format 2 and what it promises: older checkpoints still resume, damage is caught
(and the previous generation used), stage snapshots and branching, resume with the run's own
config, write failures, SIGTERM. All on real smoke runs."""

from __future__ import annotations

import dataclasses
import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest

from experiments.config import (
    FIELDS_V0,
    LEGACY_VALUES,
    RunConfig,
    config_from_dict,
    leaf_paths,
    preset,
    with_legacy_values,
)
from experiments.run import checkpoint
from experiments.run.digest import digests
from experiments.run.runfile import (
    TABLES,
    RecordError,
    open_run,
    read_config,
    read_poses,
    read_table,
)
from experiments.run.runner import Branch, Interrupted, run
from robot.kinematics import link_poses
from robot.model import HUMANOID
from tasks.base import TaskConfig
from tasks.maze import MazeConfig

LSF = str(Path(sys.executable).with_name("lsf"))
ENV = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
MAZE = ["run", "maze", "--preset", "smoke", "--seed", "0", "--checkpoint-every", "8"]
TIMING = ("wall_s", "ode_s")


def lsf(*args: object, **kw: object) -> subprocess.CompletedProcess[str]:
    return subprocess.run([LSF, *map(str, args)], capture_output=True, text=True, env=ENV,
                          timeout=900, check=False, **kw)  # type: ignore[call-overload]


def one_line_error(res: subprocess.CompletedProcess[str], *needles: str) -> str:
    assert res.returncode == 2, (res.returncode, res.stdout, res.stderr)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


def rows(path: Path) -> dict[str, np.ndarray]:
    with open_run(path) as f:
        return {name: f[name][...] for name in TABLES if name in f}


def assert_same_rows(a: np.ndarray, b: np.ndarray, name: str = "") -> None:
    assert len(a) == len(b), (name, len(a), len(b))
    for col in a.dtype.names:
        if col not in TIMING:
            assert np.array_equal(a[col], b[col]), (name, col)


def assert_same_run(path: Path, reference: Path) -> None:
    got, want = rows(path), rows(reference)
    for name in want:
        assert_same_rows(got[name], want[name], name)


@pytest.fixture(scope="module")
def ref(smoke_maze: Any) -> Path:
    """The session's uninterrupted smoke HumanoidMaze run of seed 0 (36 episodes; stages at
    16, 24, 32; a checkpoint every 4), made with the same options as MAZE."""
    return Path(smoke_maze.path)


def start_from(ref: Path, snapshot: int, dst: Path) -> Path:
    """A copy of ``ref`` whose newest checkpoint is its snapshot at ``snapshot``."""
    shutil.copyfile(ref, dst)
    shutil.copyfile(checkpoint.snapshot_path(ref, snapshot), checkpoint.checkpoint_path(dst))
    return dst


def flip_byte_in(path: Path, dataset: str) -> None:
    """Flip one byte inside ``dataset``'s stored data, in the file's raw bytes."""
    with h5py.File(path, "r") as f:
        ds = f[dataset]
        offset = ds.id.get_offset()
        assert offset is not None, "contiguous dataset expected"
    with open(path, "r+b") as fh:
        fh.seek(offset + 3)
        b = fh.read(1)
        fh.seek(offset + 3)
        fh.write(bytes([b[0] ^ 0x5A]))


def module_array(path: Path) -> str:
    with h5py.File(path, "r") as f:
        names: list[str] = []
        f["arrays"].visititems(lambda n, o: names.append(n)
                               if isinstance(o, h5py.Dataset) and o.size > 16 else None)
    theta = [n for n in names if n.endswith("theta")]
    return "arrays/" + (theta or names)[0]


# ----------------------------------------------------------------------------- files
def test_snapshots_and_generations_are_kept(ref: Path) -> None:
    assert sorted(checkpoint.snapshots(ref)) == [16, 24, 32]  # the stage starts
    assert checkpoint.read(ref).episodes_done == 36
    with h5py.File(checkpoint.previous_path(ref), "r") as f:
        assert int(f.attrs["episodes_done"]) == 32 and int(f.attrs["format"]) == checkpoint.FORMAT
    assert not checkpoint.tmp_path(ref).exists()
    for ep, path in checkpoint.snapshots(ref).items():
        c = checkpoint.read_snapshot(ref, ep)
        assert c.episodes_done == ep and c.path == path and not c.notice
        assert [str(t) for t in np.unique(c.tables["episodes"]["task"])]


def test_unversioned_checkpoint_of_an_older_release_resumes(ref: Path, tmp_path: Path) -> None:
    """Format 0: a checkpoint written by this code with its version and checksums stripped,
    as the first release wrote them: it resumes, says it could not be verified, and the run
    ends bit-identical to the uninterrupted one."""
    out = start_from(ref, 32, tmp_path / "old.h5")
    with h5py.File(checkpoint.checkpoint_path(out), "r+") as f:
        del f.attrs["format"], f.attrs["digests"]
    res = lsf(*MAZE, "--out", out, "--resume")
    assert res.returncode == 0, res.stderr
    assert "format 0" in res.stdout and "could not be verified" in res.stdout
    assert "at episode 32/36" in res.stdout
    assert_same_run(out, ref)


def test_format_1_checkpoint_with_poses_of_every_link_resumes(ref: Path, tmp_path: Path) -> None:
    """Format 1 kept recorded poses as every link's pose (n, links, 7); format 2 keeps the
    torso's pose and the hinge angles. A format-1 checkpoint holding such poses (made from this
    code's, version set back, checksums recomputed) resumes: the run ends identical to the
    uninterrupted one, its old poses read back unchanged and its new ones in the new layout."""
    out = start_from(ref, 32, tmp_path / "v1.h5")
    frames = link_poses(HUMANOID, np.array([[0.1, 0.2, 0.03, 1.0, 0.0, 0.0, 0.0, *[0.1] * 17]]
                                           * 3)).astype(np.float32)
    with h5py.File(checkpoint.checkpoint_path(out), "r+") as f:
        ds = f.require_group("poses").create_dataset("ep20", data=frames)
        ds.attrs["dt"] = 0.1
        ds.attrs["walls"] = "[]"
        f.attrs["format"] = 1
        f.attrs["digests"] = json.dumps(digests(f), sort_keys=True)
    res = lsf(*MAZE, "--out", out, "--resume")
    assert res.returncode == 0, res.stderr
    assert "at episode 32/36" in res.stdout
    assert_same_run(out, ref)
    old = read_poses(out, 20)
    assert old is not None and np.array_equal(old.frames, frames)
    new, want = read_poses(out, 35), read_poses(ref, 35)
    assert new is not None and want is not None and np.array_equal(new.frames, want.frames)
    with h5py.File(out, "r") as f:
        assert f["poses/ep20"].attrs["layout"] == "links"
        assert f["poses/ep35"].attrs["layout"] == "base_angles"
        assert f["poses/ep35"].shape == (len(new.frames), 7 + len(HUMANOID.joints))


def test_checkpoint_of_a_newer_release_is_refused_by_version(ref: Path, tmp_path: Path) -> None:
    out = start_from(ref, 24, tmp_path / "new.h5")
    with h5py.File(checkpoint.checkpoint_path(out), "r+") as f:
        f.attrs["format"] = 99
    before = out.read_bytes()
    one_line_error(lsf(*MAZE, "--out", out, "--resume"), "newer lsf", "format 99", "update")
    assert out.read_bytes() == before


def test_flipped_byte_in_a_module_array_falls_back_to_the_previous_generation(
        ref: Path, tmp_path: Path) -> None:
    out = tmp_path / "flip.h5"
    shutil.copyfile(ref, out)
    shutil.copyfile(checkpoint.checkpoint_path(ref), checkpoint.checkpoint_path(out))  # 36
    shutil.copyfile(checkpoint.snapshot_path(ref, 32), checkpoint.previous_path(out))
    name = module_array(checkpoint.checkpoint_path(out))
    flip_byte_in(checkpoint.checkpoint_path(out), name)
    with pytest.raises(checkpoint.CheckpointError, match="checksum mismatch"):
        checkpoint._read_file(checkpoint.checkpoint_path(out))
    res = lsf(*MAZE, "--out", out, "--resume")
    assert res.returncode == 0, res.stderr
    assert "checksum mismatch in " + name in res.stdout
    assert "previous generation" in res.stdout and "at episode 32/36" in res.stdout
    assert_same_run(out, ref)


def test_damaged_metadata_without_a_fallback_is_refused_by_name(ref: Path,
                                                                tmp_path: Path) -> None:
    out = start_from(ref, 24, tmp_path / "meta.h5")
    path = checkpoint.checkpoint_path(out)
    with h5py.File(path, "r+") as f:
        meta = json.loads(f.attrs["meta"])
        meta["rng"]["state"]["state"] += 1  # one changed number in the RNG state
        f.attrs["meta"] = json.dumps(meta, sort_keys=True)
    before = out.read_bytes()
    one_line_error(lsf(*MAZE, "--out", out, "--resume"), "checksum mismatch in attrs/meta",
                   "--force")
    assert out.read_bytes() == before


def test_show_tells_a_running_run_from_an_interrupted_one(ref: Path, tmp_path: Path) -> None:
    """A run file a writer holds open (HDF5's lock: `lsf run` or a reproduce worker) is
    "running"; the same file released is "interrupted", with what to do."""
    from experiments.run.status import run_status

    path = start_from(ref, 24, tmp_path / "live.h5")
    with h5py.File(path, "r+") as f:
        f["episodes"].resize((24,))
    assert run_status(path).startswith("interrupted at episode 24/36")
    holder = subprocess.Popen(
        [sys.executable, "-c", "import h5py, sys, time; f = h5py.File(sys.argv[1], 'r+'); "
         "print('open', flush=True); time.sleep(60)", str(path)],
        stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "open"
        assert run_status(path) == "running: episode 24/36 (last checkpoint at episode 24)"
    finally:
        holder.kill()
        holder.wait()
    assert run_status(path).startswith("interrupted at episode 24/36")


# ----------------------------------------------------------------------------- branching
def test_branches_copy_the_source_and_repeat_bit_for_bit(ref: Path, tmp_path: Path) -> None:
    a, b = (tmp_path / f"{n}.h5" for n in "ab")
    for out, seed in ((a, 5), (b, 5)):
        res = lsf(*MAZE[:4], "--branch", ref, "--from-episode", 32, "--seed", seed,
                  "--out", out)
        assert res.returncode == 0, res.stderr
        assert "branching" in res.stdout
    source, got = read_table(ref), read_table(a)
    assert_same_rows(got[:32], source[:32], "first 32 episodes")
    assert_same_run(b, a)  # same source, episode and seed: identical
    assert not all(np.array_equal(got[k][32:], source[k][32:])
                   for k in ("displacement", "turn"))  # its own stream after episode 32
    with open_run(a) as f:
        provenance = json.loads(f.attrs["branch"])
    assert provenance["source"] == str(ref) and provenance["from_episode"] == 32
    assert provenance["seed"] == 5 and provenance["source_seed"] == 0
    assert read_config(a)["seed"] == 5
    # every module made in the first 32 episodes, as the source made it
    mine, theirs = read_table(a, "modules"), read_table(ref, "modules")
    before = theirs[theirs["created"] < 32]
    assert len(before) >= 8 and len(set(before["task"])) == 3  # crawl's and the turns'
    copied = mine[mine["created"] < 32]
    assert len(copied) == len(before)
    for col in before.dtype.names:
        if col != "removed":
            assert np.array_equal(copied[col], before[col]), col
    gone = (before["removed"] >= 0) & (before["removed"] < 32)
    assert np.array_equal(copied["removed"][gone], before["removed"][gone])
    assert np.all((copied["removed"][~gone] < 0) | (copied["removed"][~gone] >= 32))
    # the poses: the same in both branches, bit for bit, and the branch's own
    with open_run(a) as f, open_run(b) as g, open_run(ref) as h:
        assert sorted(f["poses"]) == sorted(g["poses"]) == sorted(h["poses"]) == ["ep35"]
        assert np.array_equal(f["poses/ep35"][...], g["poses/ep35"][...])
        assert dict(f["poses/ep35"].attrs) == dict(g["poses/ep35"].attrs)
        assert not np.array_equal(f["poses/ep35"][...], h["poses/ep35"][...])


#: A process that arms tests/lsf_killed_in_checkpoint.py, then runs a config (JSON) in
#: experiments.run.runner.run, branched from a run's snapshot, a checkpoint after every episode.
KILLED_BRANCH = """
import json, sys
from pathlib import Path
sys.path.insert(0, {tests!r})
from lsf_killed_in_checkpoint import arm
arm(sys.argv[1])
from experiments.config import config_from_dict
from experiments.run.runner import Branch, run
config = config_from_dict(json.loads(sys.argv[2]))
run(config, Path(sys.argv[3]), branch=Branch(Path(sys.argv[4]), int(sys.argv[5])),
    checkpoint_every=1, command="pytest")
"""


def test_a_run_killed_inside_its_maze_stage_resumes_bit_for_bit(ref: Path,
                                                                 tmp_path: Path) -> None:
    """The maze stage of the smoke preset learns nothing a lost state would change (θ starts
    at 0 and no goal is reached: Q(λ) stays 0), so it is branched at the maze's start (32) with
    θ starting at 10, as the paper's maze does (experiments.config.MAZE_DYNA), and 2 maze
    episodes: the planning module then learns. SIGKILLed in its checkpoint at 34, the branch
    resumes from the one at 33, inside the maze stage, and ends as the uninterrupted branch:
    every table, the last maze episode's poses and every module array, bit for bit."""
    smoke = preset("smoke", task="maze", seed=5, episodes=34)
    assert smoke.stages[-1] == ("maze", 2)
    config = dataclasses.replace(smoke, dyna=dataclasses.replace(smoke.dyna, theta_init=10.0))
    want = run(config, tmp_path / "want.h5", branch=Branch(ref, 32), checkpoint_every=34,
               command="pytest")
    out = tmp_path / "k.h5"
    script = KILLED_BRANCH.format(tests=str(Path(__file__).parent))
    res = subprocess.run([sys.executable, "-c", script, "3", json.dumps(config.to_dict()),
                          str(out), str(ref), "32"], capture_output=True, text=True, env=ENV,
                         timeout=300, check=False)  # writes at 32, 33, then 34: killed
    assert res.returncode == -signal.SIGKILL, res.stderr
    ckpt = checkpoint.read(out)
    assert ckpt.episodes_done == 33 and len(read_table(out)) == 34
    assert ckpt.tables["episodes"]["task"][32] == b"maze"
    planning = [k for k in ckpt.arrays if k.endswith("dyna/qlambda/approx/theta")]
    assert planning and not np.all(ckpt.arrays[planning[0]] == 10.0)  # it has learned
    notes: list[str] = []
    run(config, out, resume=True, checkpoint_every=1, notify=notes.append, command="pytest")
    assert any("at episode 33/34" in n for n in notes), notes
    assert_same_run(out, want)
    with open_run(out) as f, open_run(want) as g:
        assert sorted(f["poses"]) == sorted(g["poses"]) == ["ep33"]
        assert np.array_equal(f["poses/ep33"][...], g["poses/ep33"][...])
    # and the state it ends with (every module's arrays, the Dyna models included, and the RNG)
    a, b = checkpoint.read(out), checkpoint.read(want)
    assert a.episodes_done == b.episodes_done == 34 and sorted(a.arrays) == sorted(b.arrays)
    for key, value in b.arrays.items():
        assert a.arrays[key].tobytes() == value.tobytes(), key
    assert a.meta["rng"] == b.meta["rng"]


def test_branch_refusals(ref: Path, tmp_path: Path) -> None:
    out = tmp_path / "x.h5"
    one_line_error(lsf(*MAZE[:4], "--branch", ref, "--from-episode", 30, "--out", out),
                   "no snapshot at episode 30", "16, 24, 32")
    one_line_error(lsf(*MAZE[:4], "--branch", ref, "--from-episode", 32,
                       "--step-function", "quick", "--out", out),
                   "physics.step_function", "first 32 episodes")
    one_line_error(lsf(*MAZE[:4], "--branch", ref, "--out", out), "--from-episode")
    assert not out.exists() and not checkpoint.exists(out)


def test_resume_refuses_a_branch_copied_without_its_checkpoint(ref: Path,
                                                               tmp_path: Path) -> None:
    """Without its checkpoint a branch could only start again from episode 0, as a run of its
    own (not its source's first episodes): refused, naming the branch to make again."""
    branch = run(preset("smoke", task="maze", seed=3), tmp_path / "b.h5",
                 branch=Branch(ref, 32), command="pytest")
    out = tmp_path / "copy.h5"
    shutil.copyfile(branch, out)
    with h5py.File(out, "r+") as f:
        f["episodes"].resize((34,))
    before = out.read_bytes()
    one_line_error(lsf(*MAZE[:4], "--seed", 3, "--out", out, "--resume"),
                   "its 34 episodes have no checkpoint", f"--branch {ref} --from-episode 32")
    assert out.read_bytes() == before and not checkpoint.exists(out)


def test_a_branch_may_change_what_only_later_stages_use(ref: Path, tmp_path: Path) -> None:
    """Maze options may differ for a branch taken at or before the maze's start; options
    that shaped the first episodes may not."""
    maze = MazeConfig(max_time=1.5, subtask_durations=(
        ("crawl", 0.3), ("turn-left", 0.3), ("turn-right", 0.3)))
    config = preset("smoke", task="maze", seed=3, maze=maze)
    out = run(config, tmp_path / "m.h5", branch=Branch(ref, 32), command="pytest")
    assert read_config(out)["maze"]["max_time"] == 1.5
    assert_same_rows(read_table(out)[:32], read_table(ref)[:32])
    other = preset("smoke", task="maze", seed=3, tasks=TaskConfig(max_time=0.4))
    with pytest.raises(ValueError, match="tasks.max_time"):
        run(other, tmp_path / "t.h5", branch=Branch(ref, 24), command="pytest")


def test_a_branch_keeps_the_sources_maze_and_dyna_settings() -> None:
    """A branch compares what its options say and nothing else: the maze-only sections come
    from the source (legacy values for fields it lacks), not from today's defaults."""
    from experiments.run.resume import with_source_sections

    source = preset("smoke", task="maze", seed=0, maze=MazeConfig(
        max_time=1.5, primitives="frozen", eval_start_radius=0.02)).to_dict()
    request = preset("smoke", task="maze", seed=7)
    got = with_source_sections(request, json.loads(json.dumps(source)))
    assert got.maze == MazeConfig(max_time=1.5, primitives="frozen", eval_start_radius=0.02)
    assert (got.seed, got.dyna) == (7, request.dyna)
    old = json.loads(json.dumps(source))
    for k in ("eval_start_radius", "eval_start_heading", "final_evaluations", "success_fraction"):
        del old["maze"][k]  # a source made before the evaluations sampled
    legacy = with_source_sections(request, old).maze
    assert (legacy.eval_start_radius, legacy.eval_start_heading, legacy.final_evaluations) == (
        0.0, 0.0, 3)


def test_a_branch_may_set_the_maze_primitives(ref: Path, tmp_path: Path) -> None:
    out = tmp_path / "r.h5"
    res = lsf(*MAZE[:4], "--branch", ref, "--from-episode", 32, "--seed", 4, "--out", out,
              "--maze-primitives", "reselect")
    assert res.returncode == 0, res.stderr
    got, source = read_config(out)["maze"], read_config(ref)["maze"]
    assert got == {**source, "primitives": "reselect"}
    subtasks = read_table(out, "subtasks")
    assert len(subtasks) and not subtasks["learning"].any()


def test_a_branch_may_set_the_duration_range(ref: Path, tmp_path: Path) -> None:
    """--duration-range clamps the durations calibrated when the branch's maze builds H (the
    test of the calibration's 1 s lower clamp, docs/results.md); nothing else of the maze
    changes; a range that is not 0 < LO <= HI is refused in one line, nothing written."""
    out = tmp_path / "d.h5"
    res = lsf(*MAZE[:4], "--branch", ref, "--from-episode", 32, "--seed", 4, "--out", out,
              "--duration-range", "0.05,0.1")
    assert res.returncode == 0, res.stderr
    got, source = read_config(out)["maze"], read_config(ref)["maze"]
    assert source["calibration"]["duration_range"] == [0.2, 0.4]
    assert got == {**source, "calibration": {**source["calibration"],
                                             "duration_range": [0.05, 0.1]}}
    with h5py.File(out, "r") as f:
        durations = [c["duration"] for c in json.loads(f.attrs["calibration"])]
    assert len(durations) == 3 and all(0.05 <= d <= 0.1 for d in durations), durations
    for bad in ("0,8", "2,1", "1", "a,b", "1,inf"):
        res = lsf(*MAZE[:4], "--branch", ref, "--from-episode", 32, "--out", tmp_path / "x.h5",
                  "--duration-range", bad)
        one_line_error(res, "--duration-range", "e.g. 0.2,8")
        assert not (tmp_path / "x.h5").exists()


# ----------------------------------------------------------------------------- configs
def test_every_field_added_since_format_0_has_a_legacy_value() -> None:
    now = set(leaf_paths(json.loads(json.dumps(RunConfig().to_dict()))))
    added = now - FIELDS_V0
    assert added <= set(LEGACY_VALUES), sorted(added - set(LEGACY_VALUES))
    assert not FIELDS_V0 - now, "a format-0 field disappeared: old runs would not resume"
    assert config_from_dict(json.loads(json.dumps(RunConfig().to_dict()))) == RunConfig()


def _strip_to(d: dict[str, Any], keep: frozenset[str], prefix: str = "") -> dict[str, Any]:
    """``d`` with only the dotted leaf paths in ``keep`` (empty sections dropped)."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        path = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            sub = _strip_to(v, keep, path)
            if sub:
                out[k] = sub
        elif path in keep:
            out[k] = v
    return out


def test_a_format_0_config_takes_every_legacy_value_not_the_default() -> None:
    """A config with only the fields of format 0 (FIELDS_V0): every field added since is filled
    with its LEGACY_VALUES entry, the format-0 fields keep the saved values, and the RunConfig
    built from it has the legacy values where the defaults differ now."""
    now = json.loads(json.dumps(RunConfig().to_dict()))
    old = _strip_to(now, FIELDS_V0)
    assert set(leaf_paths(old)) == FIELDS_V0 & set(leaf_paths(now))
    old["seed"], old["learner"]["gamma"] = 7, 0.5  # saved values, not defaults
    missing = set(LEGACY_VALUES) - set(leaf_paths(old))
    assert missing == set(LEGACY_VALUES)  # every legacy path is one to fill
    filled = leaf_paths(with_legacy_values(old))
    for path in sorted(missing):
        assert filled[path] == json.loads(json.dumps(LEGACY_VALUES[path])), path
    assert filled["seed"] == 7 and filled["learner.gamma"] == 0.5
    got = leaf_paths(json.loads(json.dumps(config_from_dict(old).to_dict())))
    differ = [p for p in sorted(missing) if leaf_paths(now)[p] != filled[p]]
    assert differ  # some defaults have moved on since format 0: those must not be taken
    for path in differ:
        assert got[path] == filled[path] != leaf_paths(now)[path], path
    assert got["seed"] == 7 and got["learner.gamma"] == 0.5


def test_resume_keeps_the_runs_own_values(tmp_path: Path) -> None:
    """A run made with a non-default value resumes with it, whatever the request says, and
    ends as the uninterrupted run with that value."""
    mine = TaskConfig(max_time=0.4)
    full = preset("smoke", task="crawl", episodes=4, tasks=mine)
    ref = run(full, tmp_path / "ref.h5", command="pytest")
    out = run(preset("smoke", task="crawl", episodes=2, tasks=mine), tmp_path / "o.h5",
              command="pytest")
    notes: list[str] = []
    run(preset("smoke", task="crawl", episodes=4), out, resume=True, notify=notes.append,
        command="pytest")
    assert any("keeping the run's own values" in n and "tasks.max_time 0.4" in n for n in notes)
    assert read_config(out)["tasks"]["max_time"] == 0.4
    assert_same_run(out, ref)


# ----------------------------------------------------------------------------- faults
def _limit_file_size(limit: int) -> None:
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))


def test_a_failed_write_stops_the_run_cleanly_and_resume_recovers(ref: Path,
                                                                   tmp_path: Path) -> None:
    """RLIMIT_FSIZE (no privileges needed) below the size of the next checkpoint: one line,
    exit 2, no temporary file, the last complete checkpoint kept; resume completes the run
    bit-identically."""
    out = start_from(ref, 32, tmp_path / "full.h5")
    limit = os.path.getsize(checkpoint.checkpoint_path(out))  # the one at 36 is larger
    res = subprocess.run([LSF, *MAZE, "--out", str(out), "--resume"], capture_output=True,
                         text=True, env=ENV, timeout=900, check=False,
                         preexec_fn=lambda: _limit_file_size(limit))
    one_line_error(res, "cannot write the checkpoint", "File too large", "--resume")
    assert not checkpoint.tmp_path(out).exists()
    assert checkpoint.read(out).episodes_done == 32
    show = lsf("show", out)
    assert show.returncode == 0 and "interrupted" in show.stdout, show.stdout
    res = lsf(*MAZE, "--out", out, "--resume")
    assert res.returncode == 0, res.stderr
    assert_same_run(out, ref)


def _mount_tmpfs(where: Path, size: str) -> str:
    """'' if a tmpfs of ``size`` is mounted at ``where``, else why not."""
    if os.geteuid() != 0:
        return "mounting a tmpfs needs root"
    where.mkdir(parents=True, exist_ok=True)
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)],
                         capture_output=True, text=True, check=False)
    return "" if res.returncode == 0 else f"mount -t tmpfs failed: {res.stderr.strip()}"


def test_a_full_disk_stops_the_run_cleanly_and_resume_recovers(ref: Path,
                                                                tmp_path: Path) -> None:
    """A real full file system (a tmpfs with room for the run and its checkpoint at episode
    32, not for the next, as root): one line, exit 2, no .ckpt.tmp left, `lsf show` reports
    the interruption; after space is freed, resume is bit-identical."""
    disk = tmp_path / "disk"
    room = os.path.getsize(ref) + os.path.getsize(checkpoint.snapshot_path(ref, 32)) + (2 << 20)
    why = _mount_tmpfs(disk, f"{room // 1024}k")
    if why:
        pytest.skip(why)
    try:
        out = start_from(ref, 32, disk / "d.h5")
        one_line_error(lsf(*MAZE, "--out", out, "--resume"), "cannot write",
                       "No space left on device")
        assert not checkpoint.tmp_path(out).exists() and not out.with_name("d.h5.tmp").exists()
        show = lsf("show", out)
        assert show.returncode == 0 and ("interrupted" in show.stdout
                                         or "inconsistent" in show.stdout), show.stdout
        subprocess.run(["mount", "-o", "remount,size=400m", str(disk)], check=True)
        res = lsf(*MAZE, "--out", out, "--resume")
        assert res.returncode == 0, res.stderr
        assert_same_run(out, ref)
    finally:
        subprocess.run(["umount", "-l", str(disk)], check=False)


def test_sigterm_checkpoints_and_exits_143(ref: Path, tmp_path: Path) -> None:
    out = tmp_path / "term.h5"
    proc = subprocess.Popen([LSF, *MAZE, "--out", str(out)], env=ENV, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        time.sleep(0.3)
        assert proc.poll() is None, proc.communicate()
        try:
            if len(read_table(out)) >= 3:
                break
        except RecordError:  # not there yet, or caught mid-flush (open_run's one line)
            continue
        except (OSError, KeyError):  # a table read while the writer replaces the file
            continue
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err
    assert "Traceback" not in err and "SIGTERM" in err
    done = checkpoint.read(out).episodes_done
    assert done == len(read_table(out)) >= 3
    res = lsf(*MAZE, "--out", out, "--resume")
    assert res.returncode == 0, res.stderr
    assert_same_run(out, ref)


def test_interrupted_is_picklable_with_its_signal() -> None:
    import pickle

    e = pickle.loads(pickle.dumps(Interrupted(Path("r.h5"), 3, 8, signal.SIGTERM)))
    assert (e.episodes_done, e.total, e.exit_code) == (3, 8, 143)


def test_a_branch_may_change_a_field_of_tasks_that_start_later(ref: Path, tmp_path: Path) -> None:
    """The turns' abbreviation scale shaped none of the crawl's episodes: a branch at the
    start of turn-left (16) may change it, one at 24 (after it) may not. Planned only."""
    from experiments.run.resume import RunError, plan

    smoke = preset("smoke", task="maze", seed=2)
    other = dataclasses.replace(smoke, tasks=dataclasses.replace(smoke.tasks,
                                                                 turn_abbreviation_scale=1.0))
    start = plan(other, tmp_path / "t.h5", False, False, Branch(ref, 16))
    assert start.ckpt is not None and start.ckpt.episodes_done == 16
    with pytest.raises(RunError, match="tasks.turn_abbreviation_scale"):
        plan(other, tmp_path / "u.h5", False, False, Branch(ref, 24))
