"""Run an experiment: episodes in sequence, one HDF5 row each, checkpoints, resume.

The agent (single-LS or fusion) is driven through a small protocol: ``episode(sim, rng)`` →
(EpisodeResult, row fields), ``modules_table()``, ``drain_events()``, ``state_dict()`` /
``load_state_dict()``.

Robustness (design.md §4):

- a checkpoint (experiments.checkpoint) is written before the first episode and every
  ``checkpoint_every`` episodes, atomically; it holds the agent, the RNG, copies of the tables
  and the recorded poses. ``resume`` rebuilds the run file from it (whatever state a SIGKILL
  left the run file in) and continues bit-identically; without a checkpoint it restarts at
  episode 0. Only ``episodes`` may differ on resume, and only grow;
- every check on the input (flags, existing files, a writable directory, a resumable run) is
  made before any work starts, and nothing is overwritten unless asked (``force``);
- SIGINT (Ctrl-C): the episode in progress finishes, is recorded and checkpointed, then
  :class:`Interrupted` is raised (the CLI exits 130); a second Ctrl-C exits at once (130): the
  episode in progress is dropped, resume continues from the last checkpoint;
- body poses (Fig. 7) of the last maze episode and of requested episodes, sampled every 0.1 s
  of simulated time by a wrapper on the simulator's ``step_control`` that exists only during
  those episodes.
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import signal
import sys
import tempfile
import threading
import time
import weakref
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import h5py
import numpy as np

from experiments import checkpoint
from experiments.config import RunConfig
from experiments.record import SCHEMA, TABLES, Recorder, git_commit, versions
from lsf.engine import Fusion
from lsf.single_ls import SingleLS
from robot.sim import Simulator
from tasks import make_task
from tasks.maze import wall_segments
from tasks.schedule import Schedule

POSE_DT = 0.1  # [s] of simulated time between recorded body poses (Fig. 7)
HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"


class RunError(ValueError):
    """Bad input for a run (flags, files, a run that cannot be resumed): one line."""


class RunExists(FileExistsError):
    """The output file exists and neither --resume nor --force was given."""


class Interrupted(Exception):  # noqa: N818  (not an error: the user asked to stop)
    """The run stopped on SIGINT after ``episodes_done`` episodes, all checkpointed. The
    runner's SIGINT handler stays installed: a further Ctrl-C exits at once (130)."""

    def __init__(self, out: Path, episodes_done: int, total: int) -> None:
        self.out, self.episodes_done, self.total = out, episodes_done, total
        super().__init__(
            f"interrupted after episode {episodes_done}/{total}: checkpointed to "
            f"{checkpoint.checkpoint_path(out)}; continue with the same command and --resume")

    def __reduce__(self) -> tuple[Any, ...]:  # picklable, for process pools
        return (type(self), (self.out, self.episodes_done, self.total))


# ----------------------------------------------------------------------------- progress
def _hms(seconds: float) -> str:
    s = int(round(max(seconds, 0.0)))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


@dataclass
class Progress:
    """Per episode: on a terminal, one live line rewritten in place ('\\r'); otherwise (or with
    ``write``) one plain line per episode. The ETA is the mean wall time per episode so far."""

    total: int
    start_episode: int = 0  # kept for callers; the ETA counts the episodes this process ran
    write: Callable[[str], None] | None = None
    stream: IO[str] | None = None

    def __post_init__(self) -> None:
        self.t0 = time.perf_counter()
        self.count = 0
        self._width = 0  # length of the live line on screen (0: none)
        out = self.stream if self.stream is not None else sys.stdout
        self.stream = out
        isatty = getattr(out, "isatty", None)
        self.live = self.write is None and bool(isatty and isatty())

    def eta(self, ep: int) -> float:
        per = (time.perf_counter() - self.t0) / max(self.count, 1)
        return per * (self.total - ep - 1)

    def __call__(self, ep: int, row: dict[str, Any]) -> None:
        self.count += 1
        eta = _hms(self.eta(ep))
        if self.live:
            line = (f"ep {ep + 1}/{self.total}  {row['task']}  module {row['module']} "
                    f"({row['ls']}, {row['dof']})  R {row['R']:+.4f}  ETA {eta}")
            cols = shutil.get_terminal_size((100, 24)).columns - 1
            line = line[:cols]
            pad = " " * max(self._width - len(line), 0)
            self.stream.write("\r" + line + pad)
            self.stream.flush()
            self._width = len(line)
            return
        text = (f"ep {ep + 1}/{self.total} {row['task']} module {row['module']} ({row['ls']}, "
                f"{row['dof']}) return {row['return']:+.3f} R {row['R']:+.4f} "
                f"T {row['duration']:.1f}s disp {row['displacement']:+.3f}m "
                f"wall {row['wall_s']:.1f}s ETA {eta}")
        if self.write is not None:
            self.write(text)
        else:
            print(text, file=self.stream, flush=True)

    def close(self) -> None:
        """End the live line (so that what follows starts on a new line)."""
        if self.live and self._width:
            self.stream.write("\n")
            self.stream.flush()
            self._width = 0


# ----------------------------------------------------------------------------- agents
def make_agent(config: RunConfig) -> SingleLS | Fusion:
    if config.ls == "fusion":
        return Fusion(config, lambda name: make_task(name, config.tasks, config.maze))
    return SingleLS(config, make_task(config.task, config.tasks))


def load_agent_state(agent: SingleLS | Fusion, arrays: dict[str, np.ndarray]) -> None:
    """``agent.load_state_dict(arrays)``; tasks the saved run had not reached yet (the maze
    sequence grown with --episodes) keep their fresh state."""
    if isinstance(agent, Fusion):
        fresh = agent.state_dict()
        arrays = {**{k: v for k, v in fresh.items()
                     if k.startswith("tasks/") and k not in arrays}, **arrays}
    agent.load_state_dict(arrays)


def record_events(rec: Recorder, events: list[tuple[str, dict[str, Any]]]) -> None:
    """Module creations, removals and selection events, as the agent reports them."""
    for table, row in events:
        if table == "removed":
            rec.set_module_removed(row["id"], row["episode"])
        else:
            rec.append(table, row)


# ----------------------------------------------------------------------------- configs
#: Fields that may change when a run is continued (--episodes may grow).
GROWABLE = ("episodes", "stages")


def _leaf_differences(saved: Any, now: Any, prefix: str) -> list[str]:
    """Differing values; keys present on one side only (config fields added later) are not
    compared."""
    if isinstance(saved, dict) and isinstance(now, dict):
        out: list[str] = []
        for k in sorted(set(saved) & set(now)):
            out += _leaf_differences(saved[k], now[k], f"{prefix}.{k}" if prefix else k)
        return out
    return [] if saved == now else [f"{prefix} (run {saved!r}, now {now!r})"]


def _stages_prefix(saved: list[Any], now: list[Any]) -> bool:
    """Whether the saved task sequence is the start of the new one (its last stage may grow)."""
    done = [(str(t), int(n)) for t, n in saved]
    grown = [(str(t), int(n)) for t, n in now]
    if not done:
        return True
    if len(grown) < len(done) or grown[: len(done) - 1] != done[:-1]:
        return False
    task, n = grown[len(done) - 1]
    return task == done[-1][0] and n >= done[-1][1]


def config_differences(saved: dict[str, Any], config: RunConfig) -> list[str]:
    """Why ``config`` does not continue the run saved with ``saved`` ([] if it does): it must
    be equal except ``episodes``, which may only grow (and the stages that follow from it).
    Fields absent from ``saved`` (added to the config after the run started) are not compared."""
    now = json.loads(json.dumps(config.to_dict()))
    diffs = _leaf_differences({k: v for k, v in saved.items() if k not in GROWABLE},
                              {k: v for k, v in now.items() if k not in GROWABLE}, "")
    if diffs:
        return diffs
    if "episodes" in saved and now["episodes"] < saved["episodes"]:
        return [f"episodes (run {saved['episodes']}, now {now['episodes']})"]
    if "stages" in saved and not _stages_prefix(saved["stages"], now["stages"]):
        return [f"stages (run {saved['stages']}, now {now['stages']})"]
    return []


def same_run(saved: dict[str, Any], config: RunConfig) -> bool:
    """Whether ``config`` continues the run saved with ``saved`` (see config_differences)."""
    return not config_differences(saved, config)


# ----------------------------------------------------------------------------- files
def check_writable(out: Path) -> None:
    """RunError unless a run file can be written at ``out`` (tried with a probe file)."""
    if out.is_dir():
        raise RunError(f"--out {out} is a directory; give a file name, e.g. {out / 'run.h5'}")
    parent = out.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise RunError(f"--out {out}: cannot create the directory {parent} "
                       f"({e.strerror or e})") from None
    try:
        fd, probe = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".probe", dir=parent)
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise RunError(f"--out {out}: cannot write files in {parent} "
                       f"({e.strerror or e})") from None
    for path in (out, checkpoint.checkpoint_path(out)):
        if path.exists() and not os.access(path, os.W_OK):
            raise RunError(f"--out {out}: {path} is not writable")


def check_not_in_use(path: Path) -> None:
    """RunError if another process holds ``path`` open with HDF5's file lock (a writer)."""
    if not path.is_file():
        return
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError as e:
        raise RunError(f"{path}: cannot open it ({e.strerror or e})") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        raise RunError(f"{path} is open in another process (is another `lsf run` writing "
                       "it?); wait for it or stop it first") from None
    except OSError:
        pass  # no flock on this file system: HDF5 cannot lock either
    finally:
        os.close(fd)  # releases the probe lock


@dataclass(frozen=True)
class RunFileState:
    """What is at ``--out``: "missing", "ok" (an lsf run; ``config`` its config), "damaged"
    (an HDF5 file that cannot be read, or an lsf run lacking parts: truncated by a kill), or
    "foreign" (not an lsf run)."""

    kind: str
    detail: str = ""
    config: dict[str, Any] | None = None


def inspect_run_file(path: Path) -> RunFileState:
    if not path.exists():
        return RunFileState("missing")
    try:
        with open(path, "rb") as fh:
            head = fh.read(len(HDF5_SIGNATURE))
    except OSError as e:
        return RunFileState("foreign", e.strerror or str(e))
    try:
        f = h5py.File(path, "r", locking=False)
    except OSError:
        if HDF5_SIGNATURE.startswith(head):  # an HDF5 file cut short, or empty
            return RunFileState("damaged", "not a readable HDF5 file: truncated?")
        return RunFileState("foreign", "not an HDF5 file")
    with f:
        try:
            schema = f.attrs.get("schema")
            if isinstance(schema, bytes):
                schema = schema.decode(errors="replace")
            if schema != SCHEMA:
                return RunFileState("foreign", f"an HDF5 file without the {SCHEMA} schema")
            config = json.loads(f.attrs["config"])
            missing = [t for t in TABLES if t not in f]
            if missing:
                return RunFileState("damaged", f"lacks the tables {missing}", config)
            for t in TABLES:
                f[t][...]
        except (OSError, KeyError, ValueError, TypeError) as e:
            return RunFileState("damaged", f"unreadable ({e.__class__.__name__})")
    return RunFileState("ok", config=config)


def saved_config(out: Path) -> dict[str, Any] | None:
    """The config of the run at ``out`` (its checkpoint's, else its file's), None if none."""
    out = Path(out)
    try:
        return checkpoint.read_meta(out)[1]["config"]
    except (FileNotFoundError, checkpoint.CheckpointError, KeyError):
        pass
    state = inspect_run_file(out)
    return state.config if state.kind == "ok" else None


def _tables_of(rec: Recorder) -> dict[str, np.ndarray]:
    return {name: rec.f[name][...] for name in TABLES}


def _write_run_file(out: Path, config: RunConfig, command: str,
                    tables: dict[str, np.ndarray],
                    poses: dict[int, checkpoint.Poses],
                    resumes: list[dict[str, Any]] | None = None) -> Recorder:
    """Build the run file from tables and poses next to ``out``, move it onto ``out``
    atomically, and open it for appending. ``resumes``: every resume's command, episode and
    commit (attribute ``resumes``, JSON), so the file names every command that wrote it."""
    tmp = out.with_name(out.name + ".tmp")
    with Recorder.create(tmp, config.to_dict(), command) as rec:
        rec.f.attrs["resumes"] = json.dumps(resumes or [])
        for name in TABLES:
            if name in tables:
                rec.write_table(name, tables[name])
        for ep in sorted(poses):
            rec.add_poses(ep, *poses[ep])
    os.replace(tmp, out)
    return Recorder.open(out)


# ----------------------------------------------------------------------------- poses
@contextmanager
def sample_poses(sim: Simulator, dt: float = POSE_DT) -> Iterator[list[np.ndarray]]:
    """Collect ``sim.body_poses()`` at the first control step (the episode's start state) and
    then every ``dt`` s of simulated time, by wrapping ``sim.step_control`` on the instance
    for the duration of the block (no cost elsewhere). The wrapper holds the simulator
    weakly: no reference cycle through ODE objects."""
    frames: list[np.ndarray] = []
    ref = weakref.ref(sim)
    step = type(sim).step_control
    clock = {"t0": None, "k": 1}

    def step_control(q_target: Any, n_steps: int, on_step: Any = None) -> None:
        s = ref()
        assert s is not None
        if clock["t0"] is None:
            clock["t0"] = s.time
            frames.append(s.body_poses())
        step(s, q_target, n_steps, on_step)
        while s.time - clock["t0"] >= clock["k"] * dt - 1e-9:
            frames.append(s.body_poses())
            clock["k"] += 1

    sim.step_control = step_control  # type: ignore[method-assign]
    try:
        yield frames
    finally:
        if "step_control" in vars(sim):
            del sim.step_control


def pose_episodes(config: RunConfig, requested: Iterable[int] = ()) -> set[int]:
    """The episodes whose poses are recorded: the last maze episode, and ``requested``."""
    wanted = set()
    schedule = Schedule.of(config.stages)
    n = 0
    for task, k in schedule.stages:
        n += k
        if task == "maze":
            wanted = {n - 1}
    for ep in requested:
        if not 0 <= ep < config.episodes:
            raise RunError(f"--record-poses {ep}: the run has episodes 0 to "
                           f"{config.episodes - 1}")
        wanted.add(int(ep))
    return wanted


def _walls(config: RunConfig, task: str) -> list[Any]:
    return list(wall_segments(config.maze)) if task == "maze" else []


# ----------------------------------------------------------------------------- SIGINT
@dataclass
class _StopRequest:
    """SIGINT handler: the first asks to stop at the next episode boundary; the second exits
    at once (130). Never raises: an exception raised inside an ODE callback would be lost."""

    count: int = 0
    previous: Any = None
    installed: bool = False
    notes: list[str] = field(default_factory=list)

    def __call__(self, signum: int, frame: Any) -> None:
        self.count += 1
        lead = "\n" if sys.stdout.isatty() else ""
        if self.count == 1:
            msg = (f"{lead}lsf run: Ctrl-C: stopping after the episode in progress (it is kept "
                   "and checkpointed); Ctrl-C again to stop now and drop it\n")
            os.write(2, msg.encode())
            return
        os.write(2, f"{lead}lsf run: stopped now; the episode in progress is dropped; --resume "
                    "continues from the last checkpoint\n".encode())
        os._exit(130)  # the run file is flushed after every episode, as after a SIGKILL

    @property
    def requested(self) -> bool:
        return self.count > 0

    def install(self) -> None:
        if threading.current_thread() is threading.main_thread():
            self.previous = signal.signal(signal.SIGINT, self)
            self.installed = True

    def restore(self) -> None:
        if self.installed:
            signal.signal(signal.SIGINT, self.previous)
            self.installed = False


# ----------------------------------------------------------------------------- the run
@dataclass
class _Start:
    """Where the run starts: a checkpoint to continue, or episode 0."""

    ckpt: checkpoint.Checkpoint | None
    notice: str = ""


def _plan(config: RunConfig, out: Path, resume: bool, force: bool) -> _Start:
    """Check that the run can start as asked, before any work; nothing is written."""
    ckpt = checkpoint.checkpoint_path(out)
    state = inspect_run_file(out)
    if not resume:
        if state.kind != "missing" or ckpt.exists():
            if not force:
                what = out if state.kind != "missing" else ckpt
                raise RunExists(f"{what} exists: add --resume to continue the run or --force "
                                "to overwrite it")
            check_not_in_use(out)
            return _Start(None, f"--force: overwriting {out}" if state.kind != "missing" else "")
        return _Start(None)
    if state.kind == "foreign":
        raise RunError(f"--resume {out}: not an lsf run file ({state.detail}); refusing to "
                       "overwrite it: choose another --out")
    check_not_in_use(out)
    if ckpt.exists():
        c = checkpoint.read(out)  # CheckpointError: one line
        diffs = config_differences(c.meta.get("config", {}), config)
        if diffs:
            raise RunError(f"--resume {out}: the run was made with other options: "
                           f"{'; '.join(diffs[:3])}; resume it with the same ones (only "
                           "--episodes may grow), or use --force to start over")
        rebuilt = state.kind if state.kind in ("missing", "damaged") else ""
        where = (f"resuming {out} at episode {c.episodes_done}/{config.episodes}"
                 if c.episodes_done < config.episodes else
                 f"{out} is complete ({c.episodes_done} episodes): nothing to run")
        note = (where
                + (f" (the run file was {rebuilt}: rebuilt from {ckpt.name})" if rebuilt else ""))
        return _Start(c, note)
    if state.kind == "missing":
        return _Start(None)  # nothing to resume: a new run (`make run` resumes or starts)
    if state.kind == "damaged":
        raise RunError(f"--resume {out}: {state.detail} and there is no checkpoint "
                       f"({ckpt.name}) to rebuild it from; use --force to start over")
    diffs = config_differences(state.config or {}, config)
    if diffs:
        raise RunError(f"--resume {out}: the run was made with other options: "
                       f"{'; '.join(diffs[:3])}; resume it with the same ones (only "
                       "--episodes may grow), or use --force to start over")
    return _Start(None, f"{out} has no checkpoint yet: restarting it from episode 0")


def run(
    config: RunConfig,
    out: Path,
    resume: bool = False,
    force: bool = False,
    checkpoint_every: int = 10,
    command: str | None = None,
    progress: Callable[[int, dict[str, Any]], None] | None = None,
    record_poses: Iterable[int] = (),
    notify: Callable[[str], None] | None = None,
    handle_sigint: bool = True,
) -> Path:
    """Run ``config`` into ``out``; returns the run file's path.

    Raises RunExists / RunError (bad input, before any work), Interrupted (SIGINT, after the
    checkpoint of the last completed episode)."""
    out = Path(out)
    if resume and force:
        raise RunError("--resume and --force conflict: resume continues a run, force restarts it")
    if checkpoint_every < 1:
        raise RunError(f"--checkpoint-every {checkpoint_every} must be at least 1")
    ckpt_path = checkpoint.checkpoint_path(out)
    if not (resume or force) and (out.exists() or ckpt_path.exists()):
        what = out if out.exists() else ckpt_path
        raise RunExists(f"{what} exists: add --resume to continue the run or --force to "
                        "overwrite it")
    check_writable(out)
    start_at = _plan(config, out, resume, force)
    posed = pose_episodes(config, record_poses)
    if start_at.notice and notify is not None:
        notify(start_at.notice)

    # ---- work starts here
    stop = _StopRequest()
    if handle_sigint:
        stop.install()
    live: _Live | None = None
    done = 0
    try:
        live = _begin(config, out, start_at.ckpt,
                      command if command is not None else " ".join(sys.argv))
        done = _episodes(config, out, live, checkpoint_every, posed, progress, stop)
    finally:
        if done >= config.episodes or not stop.requested:
            stop.restore()  # else it stays: another Ctrl-C, while the caller exits, exits 130
        if live is not None:
            live.rec.close()
        close = getattr(progress, "close", None)
        if close is not None:
            close()
    live = None  # free the simulator now, not from a traceback at interpreter exit
    if done < config.episodes:
        raise Interrupted(out, done, config.episodes)
    return out


@dataclass
class _Live:
    """A run in progress."""

    agent: SingleLS | Fusion
    sim: Simulator
    rec: Recorder
    start: int
    rng: np.random.Generator
    poses: dict[int, checkpoint.Poses]
    meta: dict[str, Any]  # the checkpoint's meta, but the RNG state

    def save(self, out: Path, done: int) -> None:
        checkpoint.save(out, done, self.agent.state_dict(),
                        {**self.meta, "rng": checkpoint.rng_state(self.rng)},
                        _tables_of(self.rec), self.poses)


def _initial_tables(agent: SingleLS | Fusion) -> dict[str, np.ndarray]:
    tables = {name: np.zeros(0, dtype=dtype) for name, dtype in TABLES.items()}
    modules = agent.modules_table()
    rows = np.zeros(len(modules), dtype=TABLES["modules"])
    for i, row in enumerate(modules):
        for k, v in row.items():
            rows[k][i] = v.encode() if isinstance(v, str) else v
    tables["modules"] = rows
    return tables


def _begin(config: RunConfig, out: Path, c: checkpoint.Checkpoint | None,
           command: str) -> _Live:
    """The agent and simulator, restored from ``c`` or new; the run file (re)built."""
    agent = make_agent(config)
    sim = Simulator(config.physics.sim_config())
    meta = {"config": config.to_dict(), "git_commit": git_commit(), "versions": versions()}
    if c is not None:
        load_agent_state(agent, c.arrays)
        rng = checkpoint.restore_rng(c.meta["rng"])
        meta["command"] = c.meta.get("command", command)
        start, tables, poses = c.episodes_done, c.tables, dict(c.poses)
        meta["resumes"] = [*c.meta.get("resumes", []), {
            "command": command, "episode": start, "git_commit": meta["git_commit"]}]
    else:
        rng = np.random.default_rng(config.seed)
        meta["command"] = command
        start, tables, poses = 0, _initial_tables(agent), {}
        # the checkpoint comes first: from here on, a kill at any moment is resumable
        checkpoint.save(out, 0, agent.state_dict(), {**meta, "rng": checkpoint.rng_state(rng)},
                        tables, poses)
    rec = _write_run_file(out, config, meta["command"], tables, poses, meta.get("resumes"))
    return _Live(agent, sim, rec, start, rng, poses, meta)


def _episodes(config: RunConfig, out: Path, live: _Live, checkpoint_every: int,
              posed: set[int], progress: Callable[[int, dict[str, Any]], None] | None,
              stop: _StopRequest) -> int:
    """The episodes from ``live.start``; returns the number done (fewer after a SIGINT)."""
    agent, sim, rec, rng = live.agent, live.sim, live.rec, live.rng
    done = saved = live.start
    for ep in range(live.start, config.episodes):
        if stop.requested:
            break
        t0 = time.perf_counter()
        frames: list[np.ndarray] | None = None
        if ep in posed:
            with sample_poses(sim) as frames:
                res, row = agent.episode(sim, rng)
        else:
            res, row = agent.episode(sim, rng)
        record_events(rec, agent.drain_events())
        row.update(
            episode=ep, **{"return": res.ret}, R=res.R, duration=res.duration,
            actions=res.actions, steps=res.steps, wall_s=time.perf_counter() - t0,
            ode_s=sim.ode_seconds, displacement=res.displacement, turn=res.turn,
            diverged=res.diverged,
        )
        rec.append("episodes", row)
        if frames:
            p = checkpoint.Poses(np.asarray(frames), POSE_DT, _walls(config, str(row["task"])))
            rec.add_poses(ep, *p)
            live.poses[ep] = p
        rec.flush()
        done = ep + 1
        if progress is not None:
            progress(ep, row)
        if done % checkpoint_every == 0 or done == config.episodes or stop.requested:
            live.save(out, done)
            saved = done
    if saved != done:  # a SIGINT came after this boundary's checkpoint decision
        live.save(out, done)
    return done
