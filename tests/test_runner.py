"""The experiment runner: run-file schema, checkpoints, resume after SIGKILL/SIGINT, refusals.

The kill tests drive the real `lsf` command in subprocesses (smoke presets: a crawl run of 8
short episodes, a few seconds) and compare every table with an uninterrupted run's, bit for
bit (np.array_equal on every column but the timings wall_s and ode_s).
"""

from __future__ import annotations

import io
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from experiments.analysis.plots import write_fig7
from experiments.config import preset
from experiments.run import checkpoint
from experiments.run.runfile import (
    SCHEMA,
    TABLES,
    Recorder,
    open_run,
    read_config,
    read_poses,
    read_table,
)
from experiments.run.runner import POSE_DT, Progress, config_differences
from lsf_cli.main import cli
from tasks.maze import wall_segments

LSF = str(Path(sys.executable).with_name("lsf"))
TIMING = ("wall_s", "ode_s")
#: 8 episodes, a checkpoint every 2 (and the initial one), the poses of episode 5 recorded
SMOKE = ["run", "crawl", "--preset", "smoke", "--seed", "0", "--checkpoint-every", "2",
         "--record-poses", "5"]
KILL_SEED = int(os.environ.get("LSF_TEST_KILL_SEED", "20261214"))
ENV = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1",
       "MKL_NUM_THREADS": "1"}
KILLED_IN_CHECKPOINT = str(Path(__file__).with_name("lsf_killed_in_checkpoint.py"))


def lsf(*args: object, env: dict[str, str] | None = None, timeout: float = 180,
        kill_in_checkpoint: int | str = 0) -> subprocess.CompletedProcess[str]:
    """`lsf ARGS`; ``kill_in_checkpoint=N``: SIGKILLed in the middle of its N-th checkpoint;
    ``"Nr"``: between the two renames of the N-th (tests/lsf_killed_in_checkpoint.py)."""
    cmd = [sys.executable, KILLED_IN_CHECKPOINT, str(kill_in_checkpoint)] \
        if kill_in_checkpoint else [LSF]
    return subprocess.run([*cmd, *map(str, args)], capture_output=True, text=True,
                          env={**ENV, **(env or {})}, timeout=timeout, check=False)


def start(*args: object, **kw: object) -> subprocess.Popen[str]:
    return subprocess.Popen([LSF, *map(str, args)], env=ENV, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, **kw)


def tables(path: Path) -> dict[str, np.ndarray]:
    with open_run(path) as f:
        return {name: f[name][...] for name in TABLES}


def assert_same_run(path: Path, reference: Path) -> None:
    """Equal tables (but the timings) and recorded poses, bit for bit."""
    got, want = tables(path), tables(reference)
    for name in TABLES:
        a, b = got[name], want[name]
        assert a.dtype == b.dtype and len(a) == len(b), (name, len(a), len(b))
        for col in a.dtype.names:
            if col not in TIMING:
                assert np.array_equal(a[col], b[col]), (name, col)
    assert len(got["episodes"]) == read_config(reference)["episodes"]
    with open_run(path) as f, open_run(reference) as g:
        assert sorted(f.get("poses", {})) == sorted(g.get("poses", {}))
        for name in g.get("poses", {}):
            a, b = f["poses"][name], g["poses"][name]
            assert np.array_equal(a[...], b[...]), name
            assert dict(a.attrs) == dict(b.attrs)


def one_line_error(res: subprocess.CompletedProcess[str] | object, *needles: str) -> str:
    """The single line of stderr, exit code 2, no traceback."""
    err = res.stderr
    code = res.returncode if hasattr(res, "returncode") else res.exit_code
    assert code == 2, (code, res.stdout, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("Error: ") and "Traceback" not in err
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


def copy_run(src: Path, dst: Path, with_checkpoint: bool = True) -> Path:
    shutil.copyfile(src, dst)
    if with_checkpoint:
        shutil.copyfile(checkpoint.checkpoint_path(src), checkpoint.checkpoint_path(dst))
    return dst


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, float]:
    """An uninterrupted smoke crawl run, and how long it took."""
    path = tmp_path_factory.mktemp("reference") / "ref.h5"
    t0 = time.perf_counter()
    res = lsf(*SMOKE, "--out", path)
    assert res.returncode == 0, res.stderr
    return path, time.perf_counter() - t0


# ----------------------------------------------------------------------------- schema
def test_schema_round_trip(tmp_path: Path) -> None:
    config = preset("smoke", task="crawl").to_dict()
    path = tmp_path / "r.h5"
    rng = np.random.default_rng(1)
    rows = {name: np.zeros(5, dtype=dtype) for name, dtype in TABLES.items()}
    for arr in rows.values():
        for col in arr.dtype.names:
            kind = arr.dtype[col].kind
            if kind == "S":
                arr[col] = [f"{col[:3]}{i}".encode() for i in range(5)]
            elif kind == "b":
                arr[col] = rng.random(5) < 0.5
            elif kind in "iu":
                arr[col] = rng.integers(-1, 100, 5)
            else:
                arr[col] = rng.normal(size=5)
    with Recorder.create(path, config, command="lsf run crawl --test") as rec:
        for name, arr in rows.items():
            for r in arr:
                rec.append(name, {c: (r[c].decode() if isinstance(r[c], bytes) else r[c])
                                  for c in arr.dtype.names})
            rec.flush()
        rec.add_poses(3, np.ones((4, 18, 7)), 0.1, [((0, 0), (1, 0))])
    for name, arr in rows.items():
        got = read_table(path, name)
        assert got.dtype == TABLES[name]
        assert np.array_equal(got, arr), name
    with open_run(path) as f:
        attrs = dict(f.attrs)
    for key in ("config", "versions", "git_commit", "command", "step_function", "schema"):
        assert key in attrs, key
    assert attrs["schema"] == SCHEMA and attrs["command"] == "lsf run crawl --test"
    assert attrs["step_function"] == "step"
    assert json.loads(attrs["config"]) == json.loads(json.dumps(config))
    assert {"python", "numpy", "h5py"} <= set(json.loads(attrs["versions"]))
    assert read_config(path)["seed"] == 0
    poses = read_poses(path)
    assert poses.episode == 3 and poses.frames.shape == (4, 18, 7) and poses.dt == 0.1
    assert poses.walls == [((0.0, 0.0), (1.0, 0.0))]


def test_open_run_reads_a_file_being_written(tmp_path: Path) -> None:
    """Readers skip HDF5's file lock: `lsf show` works while `lsf run` writes."""
    path = tmp_path / "w.h5"
    with Recorder.create(path, {"episodes": 1}) as rec:
        rec.append("episodes", {"episode": 0, "task": "crawl", "R": 1.5})
        rec.flush()
        code = (f"from experiments.run.runfile import read_table; "
                f"print(read_table({str(path)!r})['R'][0])")
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                             env=ENV, timeout=60, check=False)
        assert out.returncode == 0 and out.stdout.strip() == "1.5", out.stderr


def test_config_differences() -> None:
    base = preset("smoke", task="maze")
    saved = json.loads(json.dumps(preset("smoke", task="maze", episodes=20).to_dict()))
    assert config_differences(saved, base) == []  # the sequence may grow
    assert config_differences({**saved, "added_later": 1}, base) == []
    assert "seed" in config_differences(saved, preset("smoke", task="maze", seed=2))[0]
    grown = json.loads(json.dumps(base.to_dict()))
    assert "episodes (run 36, now 20)" in config_differences(
        grown, preset("smoke", task="maze", episodes=20))[0]
    other = json.loads(json.dumps(preset("smoke", task="turn-left").to_dict()))
    assert config_differences(other, preset("smoke", task="crawl"))


# ----------------------------------------------------------------------------- progress
class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


ROW = {"task": "crawl", "module": 3, "ls": "accel", "dof": "4dof", "return": -1.0, "R": -0.5,
       "duration": 2.0, "displacement": 0.1, "wall_s": 0.2}


def test_progress_is_a_live_line_on_a_terminal() -> None:
    tty = _Tty()
    p = Progress(10, stream=tty)
    p(0, ROW)
    p(1, {**ROW, "module": 12})
    text = tty.getvalue()
    assert text.count("\r") == 2 and "\n" not in text
    assert "ep 2/10" in text and "module 12 (accel, 4dof)" in text and "R -0.5000" in text
    assert "ETA" in text
    p.close()
    assert tty.getvalue().endswith("\n")
    plain = io.StringIO()
    q = Progress(10, stream=plain)
    q(0, ROW)
    q(1, ROW)
    assert plain.getvalue().count("\n") == 2 and "\r" not in plain.getvalue()


# ----------------------------------------------------------------------------- SIGKILL
def test_sigkill_at_random_moments_then_resume_equals_an_uninterrupted_run(
        reference: tuple[Path, float], tmp_path: Path) -> None:
    ref, seconds = reference
    rng = random.Random(KILL_SEED)
    out = tmp_path / "k.h5"
    delays = []
    for i in range(3):
        delay = rng.uniform(0.2, (0.9 if i == 0 else 1.1) * seconds)
        proc = start(*SMOKE, "--out", out, "--resume")
        try:
            proc.wait(timeout=delay)
        except subprocess.TimeoutExpired:
            proc.kill()
            delays.append(round(delay, 2))
        proc.communicate()
    assert delays  # at least one kill
    res = lsf(*SMOKE, "--out", out, "--resume")
    assert res.returncode == 0, (delays, res.stderr)
    assert_same_run(out, ref)


@pytest.mark.parametrize("nth", [1, 3])
def test_sigkill_while_writing_a_checkpoint(reference: tuple[Path, float], tmp_path: Path,
                                            nth: int) -> None:
    """Killed in the middle of the nth checkpoint (1: the initial one, at episode 0; 3: the
    one at episode 4): the half-written .tmp is never taken for the checkpoint."""
    ref, _ = reference
    out = tmp_path / "c.h5"
    res = lsf(*SMOKE, "--out", out, kill_in_checkpoint=nth)
    assert res.returncode == -signal.SIGKILL
    assert checkpoint.tmp_path(out).exists()
    if nth == 1:
        assert not checkpoint.checkpoint_path(out).exists() and not out.exists()
    else:
        assert checkpoint.read(out).episodes_done == 2
        assert len(read_table(out)) == 4  # rows past the checkpoint, dropped on resume
    res = lsf(*SMOKE, "--out", out, "--resume")
    assert res.returncode == 0, res.stderr
    if nth == 3:
        assert "resuming" in res.stdout and "at episode 2/8" in res.stdout
    assert not checkpoint.tmp_path(out).exists()
    assert_same_run(out, ref)


#: SMOKE on QuickStep, as the paper-sized runs go (docs/results.md: the short runs)
QUICK = [*SMOKE, "--step-function", "quick"]


@pytest.fixture(scope="module")
def quick_reference(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An uninterrupted QuickStep smoke crawl run."""
    path = tmp_path_factory.mktemp("quick") / "ref.h5"
    res = lsf(*QUICK, "--out", path)
    assert res.returncode == 0, res.stderr
    return path


def test_a_quickstep_run_killed_twice_resumes_bit_for_bit(quick_reference: Path,
                                                          tmp_path: Path) -> None:
    """SIGKILLed in the middle of its checkpoint at episode 4 (resumes at 2), then between the
    renames of the one at 6 (resumes at 4), then resumed to the end: every table, the poses of
    episode 5 and the state it ends with (every module array, the RNG) as the uninterrupted
    QuickStep run's, bit for bit."""
    out = tmp_path / "q.h5"
    res = lsf(*QUICK, "--out", out, kill_in_checkpoint=3)
    assert res.returncode == -signal.SIGKILL, res.stderr
    assert checkpoint.read(out).episodes_done == 2
    res = lsf(*QUICK, "--out", out, "--resume", kill_in_checkpoint="2r")  # writes at 4, 6
    assert res.returncode == -signal.SIGKILL, res.stderr
    assert "at episode 2/8" in res.stdout and checkpoint.read(out).episodes_done == 4
    res = lsf(*QUICK, "--out", out, "--resume")
    assert res.returncode == 0, res.stderr
    assert "at episode 4/8" in res.stdout
    assert read_config(out)["physics"]["step_function"] == "quick"
    with open_run(out) as f:
        assert sorted(f["poses"]) == ["ep5"]
    assert_same_run(out, quick_reference)
    a, b = checkpoint.read(out), checkpoint.read(quick_reference)
    assert a.episodes_done == b.episodes_done == 8 and sorted(a.arrays) == sorted(b.arrays)
    for key, value in b.arrays.items():
        assert a.arrays[key].tobytes() == value.tobytes(), key
    assert a.meta["rng"] == b.meta["rng"]


def test_sigkill_between_the_two_renames_of_a_checkpoint_write(reference: tuple[Path, float],
                                                               tmp_path: Path) -> None:
    """Killed in the 3rd write (episode 4) after ``os.replace(F.ckpt, F.ckpt.1)`` and before
    ``os.replace(F.ckpt.tmp, F.ckpt)``: no newest checkpoint, the previous generation (episode
    2) and a complete .tmp (never read) are left; resume continues from the generation and ends
    as the uninterrupted run, bit for bit; the generation damaged as well is one line, exit 2."""
    ref, _ = reference
    out = tmp_path / "r.h5"
    res = lsf(*SMOKE, "--out", out, kill_in_checkpoint="3r")
    assert res.returncode == -signal.SIGKILL, res.stderr
    assert not checkpoint.checkpoint_path(out).exists()
    assert checkpoint.previous_path(out).exists() and checkpoint.tmp_path(out).exists()
    assert checkpoint._read_file(checkpoint.tmp_path(out)).episodes_done == 4  # complete
    assert checkpoint.read(out).episodes_done == 2
    damaged = tmp_path / "d.h5"
    for p in (out, checkpoint.previous_path(out), checkpoint.tmp_path(out)):
        shutil.copyfile(p, damaged.with_name(damaged.name + p.name[len(out.name):]))
    res = lsf(*SMOKE, "--out", out, "--resume")
    assert res.returncode == 0, res.stderr
    assert "at episode 2/8" in res.stdout
    assert not checkpoint.tmp_path(out).exists()
    assert_same_run(out, ref)
    with h5py.File(checkpoint.previous_path(damaged), "r+") as f:
        f.attrs["episodes_done"] = 3  # one changed number: its digest no longer matches
    before = damaged.read_bytes()
    one_line_error(lsf(*SMOKE, "--out", damaged, "--resume"), "d.h5.ckpt.1",
                   "damaged checkpoint", "--force")
    assert damaged.read_bytes() == before


def test_both_generations_damaged_is_one_line_and_exit_2(reference: tuple[Path, float],
                                                         tmp_path: Path) -> None:
    ref, _ = reference
    out = tmp_path / "b.h5"
    shutil.copyfile(ref, out)
    for p in (checkpoint.checkpoint_path, checkpoint.previous_path):
        shutil.copyfile(p(ref), p(out))
        with h5py.File(p(out), "r+") as f:
            f.attrs["episodes_done"] = int(f.attrs["episodes_done"]) - 1
    before = {p: p.read_bytes() for p in (out, *checkpoint.generations(out))}
    line = one_line_error(lsf(*SMOKE, "--out", out, "--resume"), "b.h5.ckpt:",
                          "damaged checkpoint", "the previous generation too", "--force")
    assert "checksum mismatch" in line
    assert {p: p.read_bytes() for p in before} == before


@pytest.mark.parametrize("damage", ["truncate", "delete", "garble"])
def test_resume_rebuilds_a_damaged_or_missing_run_file(reference: tuple[Path, float],
                                                       tmp_path: Path, damage: str) -> None:
    ref, _ = reference
    out = copy_run(ref, tmp_path / "d.h5")
    if damage == "truncate":
        os.truncate(out, out.stat().st_size // 3)
    elif damage == "delete":
        out.unlink()
    else:
        with open(out, "r+b") as fh:  # an HDF5 signature, then rubbish
            fh.seek(8)
            fh.write(b"\0" * 4000)
    res = CliRunner().invoke(cli, [*SMOKE, "--out", str(out), "--resume"])
    assert res.exit_code == 0, res.output
    assert "rebuilt" in res.stdout
    assert_same_run(out, ref)


def test_resume_without_a_checkpoint_or_an_episode_restarts_from_episode_0(
        reference: tuple[Path, float], tmp_path: Path) -> None:
    """A run file with no episode and no checkpoint has nothing to lose: resume starts it, and
    the run is the reference's (a copy that holds episodes: the test above)."""
    ref, _ = reference
    out = copy_run(ref, tmp_path / "n.h5", with_checkpoint=False)
    with h5py.File(out, "r+") as f:
        f["episodes"].resize((0,))
    res = CliRunner().invoke(cli, [*SMOKE, "--out", str(out), "--resume"])
    assert res.exit_code == 0, res.output
    assert "restarting it from episode 0" in res.stdout
    assert_same_run(out, ref)


# ----------------------------------------------------------------------------- SIGINT
def _wait_for_episodes(proc: subprocess.Popen[str], n: int) -> list[str]:
    lines = []
    assert proc.stdout is not None
    while len([ln for ln in lines if ln.startswith("ep ")]) < n:
        line = proc.stdout.readline()
        assert line, "the run ended early"
        lines.append(line)
    return lines


def test_ctrl_c_checkpoints_the_last_episode_and_exits_130(reference: tuple[Path, float],
                                                           tmp_path: Path) -> None:
    ref, _ = reference
    out = tmp_path / "i.h5"
    proc = start(*SMOKE, "--out", out, "--checkpoint-every", "100")
    _wait_for_episodes(proc, 2)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "Exception ignored" not in err
    assert "interrupted after episode" in err and "--resume" in err
    done = len(read_table(out))
    assert 2 <= done < 8
    assert checkpoint.read(out).episodes_done == done  # the last completed episode
    res = lsf(*SMOKE, "--out", out, "--resume")
    assert res.returncode == 0, res.stderr
    assert f"at episode {done}/8" in res.stdout
    assert_same_run(out, ref)


def test_second_ctrl_c_stops_at_once(reference: tuple[Path, float], tmp_path: Path) -> None:
    """The second Ctrl-C exits 130 at once, the episode in progress dropped (or, had the first
    come at an episode boundary, after its checkpoint): never a traceback."""
    ref, _ = reference
    out = tmp_path / "j.h5"
    proc = start(*SMOKE, "--out", out, "--checkpoint-every", "100")
    _wait_for_episodes(proc, 3)
    time.sleep(0.08)  # inside episode 4, most likely
    proc.send_signal(signal.SIGINT)
    time.sleep(0.03)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert ("stopped now" in err or "interrupted after" in err) and "Traceback" not in err
    res = lsf(*SMOKE, "--out", out, "--resume")
    assert res.returncode == 0, res.stderr
    assert_same_run(out, ref)


# ----------------------------------------------------------------------------- refusals
def test_refuses_an_existing_file_without_resume_or_force(reference: tuple[Path, float],
                                                          tmp_path: Path) -> None:
    ref, _ = reference
    out = copy_run(ref, tmp_path / "e.h5")
    before = out.read_bytes(), checkpoint.checkpoint_path(out).read_bytes()
    res = lsf(*SMOKE, "--out", out)
    one_line_error(res, str(out), "exists", "--resume", "--force")
    res = CliRunner().invoke(cli, [*SMOKE, "--out", str(out), "--resume", "--force"])
    one_line_error(res, "--resume and --force conflict")
    assert (out.read_bytes(), checkpoint.checkpoint_path(out).read_bytes()) == before


def test_force_overwrites(reference: tuple[Path, float], tmp_path: Path) -> None:
    ref, _ = reference
    out = copy_run(ref, tmp_path / "f.h5")
    res = CliRunner().invoke(cli, ["run", "crawl", "--preset", "smoke", "--episodes", "1",
                                   "--seed", "3", "--out", str(out), "--force"])
    assert res.exit_code == 0, res.output
    assert len(read_table(out)) == 1 and read_config(out)["seed"] == 3
    assert checkpoint.read(out).meta["config"]["seed"] == 3


def _foreign(path: Path) -> Path:
    with h5py.File(path, "w") as f:
        f["data"] = np.arange(3)
    return path


BAD = {
    "unknown task": (["run", "walk"], "unknown task 'walk'"),
    "negative seed": (["--seed", "-1"], "--seed -1 must be a non-negative integer"),
    "non-integer seed": (["--seed", "1.5"], "'--seed'", "not a valid integer"),
    "resume and force": (["--resume", "--force"], "conflict"),
    "dof with fusion": (["--dof", "4"], "--dof applies to the single-LS agent"),
    "no episodes": (["--episodes", "0"], "--episodes 0"),
    "checkpoint every 0": (["--checkpoint-every", "0"], "--checkpoint-every 0"),
    "poses past the run": (["--record-poses", "8"], "--record-poses 8"),
    "unknown preset": (["--preset", "tiny"], "'--preset'"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_input_is_one_line_and_exit_2(tmp_path: Path, case: str) -> None:
    args, *needles = BAD[case]
    out = tmp_path / "b.h5"
    argv = ["run", "crawl", "--preset", "smoke", "--out", str(out)]
    if args[0] == "run":
        argv = [*args, *argv[2:]]
    else:
        argv += args
    one_line_error(CliRunner().invoke(cli, argv), *needles)
    assert not out.exists() and not checkpoint.checkpoint_path(out).exists()


def test_bad_input_from_the_real_command(tmp_path: Path) -> None:
    one_line_error(lsf("run", "crawl", "--seed", "x", "--out", tmp_path / "x.h5"),
                   "not a valid integer")
    one_line_error(lsf("run", "crawl", "--preset", "smoke", "--out", "/proc/x.h5"),
                   "/proc/x.h5", "cannot write")
    assert not list(tmp_path.iterdir())


def _skip_unless_nobody_can_run_lsf(env: dict[str, str], kw: dict[str, object]) -> None:
    """Skip, saying why, when user nobody cannot run this checkout's lsf (a clone inside a
    directory only its owner may enter, e.g. under ``mktemp -d`` or /root)."""
    why = f"user nobody cannot run {LSF}: the checkout is not reachable for other users"
    try:
        res = subprocess.run([LSF, "--help"], capture_output=True, text=True, env=env,
                             timeout=60, check=False, **kw)
    except PermissionError as e:
        pytest.skip(f"{why} ({e.strerror})")
    if res.returncode != 0:
        pytest.skip(f"{why} ({' '.join(res.stderr.split()[-8:])})")


def test_unwritable_places_are_refused_before_any_work(tmp_path: Path) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    res = CliRunner().invoke(cli, ["run", "crawl", "--preset", "smoke",
                                   "--out", str(blocker / "x.h5")])
    one_line_error(res, "cannot create the directory")
    res = CliRunner().invoke(cli, ["run", "crawl", "--preset", "smoke", "--out", str(tmp_path)])
    one_line_error(res, "directory")
    # a directory without write permission (root writes anywhere: run as nobody)
    ro = Path(tempfile.mkdtemp(prefix="lsf-ro-"))
    mpl = Path(tempfile.mkdtemp(prefix="lsf-mpl-"))  # matplotlib's cache, writable by all
    try:
        ro.chmod(0o555)
        mpl.chmod(0o777)
        kw: dict[str, object] = {}
        env = {**ENV, "HOME": str(ro), "MPLCONFIGDIR": str(mpl)}
        if os.geteuid() == 0:
            kw = {"user": 65534, "group": 65534, "extra_groups": []}
            _skip_unless_nobody_can_run_lsf(env, kw)
        t0 = time.perf_counter()
        res = subprocess.run([LSF, "run", "crawl", "--preset", "smoke", "--out",
                              str(ro / "x.h5")], capture_output=True, text=True, env=env,
                             timeout=60, check=False, **kw)
        one_line_error(res, "cannot write files in", "Permission denied")
        assert time.perf_counter() - t0 < 20 and not list(ro.iterdir())
    finally:
        ro.chmod(0o755)
        shutil.rmtree(ro)
        shutil.rmtree(mpl, ignore_errors=True)


@pytest.mark.parametrize("kind", ["foreign-hdf5", "text", "truncated-no-checkpoint"])
def test_resume_refuses_a_file_it_cannot_continue(reference: tuple[Path, float],
                                                  tmp_path: Path, kind: str) -> None:
    ref, _ = reference
    out = tmp_path / "r.h5"
    if kind == "foreign-hdf5":
        _foreign(out)
        needle = "not an lsf run file"
    elif kind == "text":
        out.write_text("hello\n")
        needle = "not an lsf run file"
    else:
        copy_run(ref, out, with_checkpoint=False)
        os.truncate(out, out.stat().st_size // 2)
        needle = "no checkpoint"
    before = out.read_bytes()
    one_line_error(CliRunner().invoke(cli, [*SMOKE, "--out", str(out), "--resume"]), needle)
    assert out.read_bytes() == before and not checkpoint.checkpoint_path(out).exists()


def test_resume_leaves_a_complete_copy_without_its_checkpoint_as_it_is(
        reference: tuple[Path, float], tmp_path: Path) -> None:
    """A run file copied without its checkpoint (a committed result, an archive) is never run
    again over itself: `lsf run --resume` and `lsf reproduce`'s worker say it is complete and
    change nothing; asked for more episodes than it holds, resume refuses in one line."""
    from experiments.parallel.jobs import Job
    from experiments.parallel.worker import run_seed
    from experiments.run.status import run_status

    ref, _ = reference
    out = copy_run(ref, tmp_path / "copy.h5", with_checkpoint=False)
    before = out.read_bytes()
    res = CliRunner().invoke(cli, [*SMOKE, "--out", str(out), "--resume"])
    assert res.exit_code == 0, res.output
    assert f"{out} is complete (8 episodes; no checkpoint beside it): nothing to run" \
        in res.output and "wrote" not in res.output
    assert run_status(out) == "complete (8 episodes; no checkpoint)"
    job = Job(seed=0, path=str(out), preset_name="smoke", task="crawl", episodes=None,
              step_function="step", checkpoint_every=2, command="pytest")
    assert run_seed(job).episodes == 8
    assert "nothing to run" in job.log.read_text()
    one_line_error(CliRunner().invoke(cli, [*SMOKE, "--episodes", "10", "--out", str(out),
                                            "--resume"]),
                   "its 8 episodes have no checkpoint", "--force runs it again")
    assert out.read_bytes() == before and not checkpoint.checkpoint_path(out).exists()


def test_resume_refuses_other_options(reference: tuple[Path, float], tmp_path: Path) -> None:
    ref, _ = reference
    out = copy_run(ref, tmp_path / "o.h5")
    before = out.read_bytes()
    args = [a if a != "0" else "1" for a in SMOKE]  # --seed 1
    one_line_error(CliRunner().invoke(cli, [*args, "--out", str(out), "--resume"]),
                   "other options", "seed (run 0, now 1)", "--force")
    one_line_error(CliRunner().invoke(cli, ["run", "turn-left", "--preset", "smoke",
                                            "--out", str(out), "--resume"]), "task")
    one_line_error(CliRunner().invoke(cli, [*SMOKE, "--episodes", "4", "--out", str(out),
                                            "--resume"]), "episodes (run 8, now 4)",
                   "only --episodes may grow")
    assert out.read_bytes() == before
    # only --episodes may grow: the finished run continues to 10 episodes
    res = CliRunner().invoke(cli, [*SMOKE, "--episodes", "10", "--out", str(out), "--resume"])
    assert res.exit_code == 0, res.output
    eps = read_table(out)
    assert len(eps) == 10 and np.array_equal(eps["return"][:8], read_table(ref)["return"])


# ----------------------------------------------------------------------------- poses
def test_maze_records_the_last_episode_and_fig7_renders(smoke_maze: Any, tmp_path: Path) -> None:
    out = smoke_maze.path  # `lsf run maze --preset smoke --seed 0`, made once (tests/conftest.py)
    eps = read_table(out)
    last = len(eps) - 1
    assert eps["task"][last] == b"maze"
    poses = read_poses(out)
    assert poses is not None and poses.episode == last
    n = int(np.floor(eps["duration"][last] / POSE_DT + 1e-6)) + 1
    assert poses.frames.shape == (n, 18, 7) and poses.dt == POSE_DT
    cfg = preset("smoke", task="maze")
    assert poses.walls == [tuple(map(tuple, s)) for s in wall_segments(cfg.maze)]
    start_xy = np.array(cfg.maze.start) * cfg.maze.L
    assert np.linalg.norm(poses.frames[0, 0, :2] - start_xy) < 0.15  # the base at the start
    assert np.allclose(np.linalg.norm(poses.frames[:, :, 3:], axis=2), 1.0)
    with open_run(out) as f:
        assert list(f["poses"]) == [f"ep{last}"]
        stored = f["poses"][f"ep{last}"]  # 24 float32 per frame: torso pose, hinge angles
        assert stored.shape == (n, 24) and stored.dtype == np.float32
        assert stored.attrs["layout"] == "base_angles"
    written = write_fig7(out, tmp_path / "figs", echo=lambda s: None)
    assert [p.name for p in written] == ["fig7.png", "fig7.pdf"]
    assert all(p.stat().st_size > 1000 for p in written)


# ----------------------------------------------------------------------------- stress (slow)
@pytest.mark.slow
@pytest.mark.parametrize("task", ["crawl", "maze"])
def test_sigkill_stress(tmp_path: Path, task: str) -> None:
    """Many kills (at random moments, start-up included, and inside random checkpoint
    writes) and resumes; then equal to an uninterrupted run. `pytest -m slow` (minutes)."""
    args = ["run", task, "--preset", "smoke", "--seed", "1", "--checkpoint-every", "3",
            "--record-poses", "4"]
    ref = tmp_path / "ref.h5"
    t0 = time.perf_counter()
    assert lsf(*args, "--out", ref).returncode == 0
    seconds = time.perf_counter() - t0
    rng = random.Random(KILL_SEED + 1)
    out = tmp_path / "s.h5"
    kills: list[str] = []

    def check_if_complete(res_code: int | None) -> None:
        if res_code == 0:  # finished: compare, then start over
            assert_same_run(out, ref)
            kills.append("=ref")
            for p in (out, *checkpoint.all_files(out)):
                p.unlink()

    for _ in range(16 if task == "crawl" else 8):
        if rng.random() < 0.3:
            nth = rng.randint(1, 4)
            res = lsf(*args, "--out", out, "--resume", kill_in_checkpoint=nth)
            kills.append(f"ckpt{nth}:{res.returncode}")
            check_if_complete(res.returncode)
            continue
        delay = rng.choice([rng.uniform(0.05, 1.5), rng.uniform(0.05, 0.7 * seconds)])
        proc = start(*args, "--out", out, "--resume")
        try:
            proc.wait(timeout=delay)
            kills.append(f"done:{proc.returncode}")
        except subprocess.TimeoutExpired:
            proc.kill()
            kills.append(f"{delay:.2f}s")
        proc.communicate()
        check_if_complete(proc.returncode)
    res = lsf(*args, "--out", out, "--resume")
    print(task, kills)
    assert res.returncode == 0, (kills, res.stderr)
    assert_same_run(out, ref)
