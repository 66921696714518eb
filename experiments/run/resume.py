"""Where a run starts, decided before any work: a new run, a resumed one, or a branch.

Resume compatibility: a resumed run continues with its *own* saved config. A field the saved
config lacks (added to lsf later) takes its ``LEGACY_VALUES`` entry, the value that reproduces
the old behaviour, never the new default. Only the options that name the run (task, LS, DoF,
seed, preset, step function) must match the request, and ``episodes`` may only grow.

A branch (``--branch FROM --from-episode N``) starts a new run from FROM's stage snapshot at N:
its first N episodes are FROM's, and the request may differ from FROM's config only in what
shaped none of them: the seed, the episode count, the stages after N, the maze-only sections
when the maze starts at or after N, and the fields of TASK_SCOPED_FIELDS when their tasks start at
or after N.

A run file without its checkpoint (a copy: a committed result, an archive; a live run writes its
checkpoint before its run file) cannot be continued: ``--resume`` leaves a complete one as it
is ("nothing to run") and refuses one with episodes to run, rather than run it again from
episode 0 over the copy (``--force`` does that, on request).

A change of machine: a resume (a branch) whose arithmetic (experiments.run.runfile.arithmetic)
differs in a deciding field from the run's start (from what computed the snapshot) goes on, with a
notice that the continuation will not be bit-identical to what the first machine computed.
"""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from experiments.config import (
    IDENTITY_FIELDS,
    MAZE_ONLY_SECTIONS,
    SOURCE_SECTIONS,
    TASK_SCOPED_FIELDS,
    RunConfig,
    config_from_dict,
    leaf_paths,
    truncate_stages,
    with_legacy_values,
)
from experiments.run import checkpoint
from experiments.run.runfile import attr_json, held_by_writer, inspect_run_file, open_run
from experiments.run.runfile.arithmetic import computed, continuation_notice
from lsf import arithmetic
from tasks.schedule import Schedule

#: Fields that may change when a run is continued (--episodes may grow).
GROWABLE = ("episodes", "stages")


class RunError(ValueError):
    """Bad input for a run (flags, files, a run that cannot be resumed): one line."""


class RunExists(FileExistsError):
    """The output file exists and neither --resume nor --force was given."""


class AlreadyComplete(Exception):  # noqa: N818  (not an error: there is nothing to do)
    """--resume of a complete run file without its checkpoint (a copy): it is left as it is."""


# ----------------------------------------------------------------------------- configs
def _as_json(config: RunConfig) -> dict[str, Any]:
    return json.loads(json.dumps(config.to_dict()))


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
    """Why ``config`` does not continue the run saved with ``saved`` ([] if it does): the
    options that name the run must be equal, ``episodes`` may only grow (and the stages with
    it). Every other field is the run's own (see :func:`resumed_config`)."""
    full, now = leaf_paths(with_legacy_values(saved)), leaf_paths(_as_json(config))
    diffs = [f"{k} (run {full.get(k)!r}, now {now.get(k)!r})"
             for k in IDENTITY_FIELDS if k in full and full.get(k) != now.get(k)]
    if diffs:
        return diffs
    if "episodes" in full and now["episodes"] < full["episodes"]:
        return [f"episodes (run {full['episodes']}, now {now['episodes']})"]
    if "stages" in full and not _stages_prefix(full["stages"], now["stages"]):
        return [f"stages (run {full['stages']}, now {now['stages']})"]
    return []


def same_run(saved: dict[str, Any], config: RunConfig) -> bool:
    """Whether ``config`` continues the run saved with ``saved`` (see config_differences)."""
    return not config_differences(saved, config)


def resumed_config(saved: dict[str, Any], config: RunConfig) -> tuple[RunConfig, str]:
    """The config a resumed run continues with: its own saved one (LEGACY_VALUES for fields it
    lacks) with the requested episodes and stages; and a note naming the saved values that
    differ from the request's ('' if none)."""
    full = with_legacy_values(saved)
    now = _as_json(config)
    mine, asked = leaf_paths(full), leaf_paths(now)
    kept = [f"{k} {mine[k]!r} (now {asked[k]!r})" for k in sorted(mine)
            if k not in GROWABLE and k in asked and mine[k] != asked[k]]
    try:
        resumed = config_from_dict({**full, "episodes": now["episodes"], "stages": now["stages"]})
    except (TypeError, ValueError) as e:
        raise RunError(f"the saved config cannot be used: {e}") from None
    note = (f"keeping the run's own values of {len(kept)} option(s) whose defaults differ "
            f"now: {'; '.join(kept[:3])}{' ...' if len(kept) > 3 else ''}") if kept else ""
    return resumed, note


def branch_differences(source: dict[str, Any], config: RunConfig, episode: int) -> list[str]:
    """What in ``config`` differs from the ``source`` run's config in anything that shaped
    its first ``episode`` episodes ([] if nothing)."""
    full, now = leaf_paths(with_legacy_values(source)), leaf_paths(_as_json(config))
    stages_then = Schedule.of(full["stages"]).stages
    maze_start = _start_of(stages_then, "maze")
    free = {"seed", "episodes", "stages"}
    if maze_start is None or maze_start >= episode:
        free |= {k for k in set(full) | set(now) if k.split(".")[0] in MAZE_ONLY_SECTIONS}
    for k, tasks in TASK_SCOPED_FIELDS.items():
        starts = [s for s in (_start_of(stages_then, t) for t in tasks) if s is not None]
        if all(s >= episode for s in starts):  # the field, or every field of the section
            free |= {p for p in set(full) | set(now) if p == k or p.startswith(f"{k}.")}
    diffs = [f"{k} (source {full.get(k)!r}, now {now.get(k)!r})"
             for k in sorted(set(full) | set(now)) if k not in free and full.get(k) != now.get(k)]
    if truncate_stages(stages_then, episode) != truncate_stages(Schedule.of(now["stages"]).stages,
                                                               episode):
        diffs.append(f"stages before episode {episode} (source {full['stages']}, "
                     f"now {now['stages']})")
    if now["episodes"] <= episode:
        diffs.append(f"episodes {now['episodes']} (the branch starts at episode {episode})")
    return diffs


def with_source_sections(config: RunConfig, source: dict[str, Any]) -> RunConfig:
    """``config`` with the ``source`` run's SOURCE_SECTIONS (maze, dyna, schedule; LEGACY_VALUES
    for fields it lacks): a branch compares no other maze or schedule settings by accident."""
    full = with_legacy_values(source)
    mine = _as_json(config)
    mine.update({k: full[k] for k in SOURCE_SECTIONS if k in full})
    try:
        return config_from_dict(mine)
    except (TypeError, ValueError) as e:
        raise RunError(f"the source's maze settings cannot be used: {e}") from None


def _start_of(stages: tuple[tuple[str, int], ...], task: str) -> int | None:
    n = 0
    for t, k in stages:
        if t == task:
            return n
        n += k
    return None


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
    for path in (out, *checkpoint.generations(out)):
        if path.exists() and not os.access(path, os.W_OK):
            raise RunError(f"--out {out}: {path} is not writable")


def check_not_in_use(path: Path) -> None:
    """RunError if another process holds ``path`` open with HDF5's file lock (a writer)."""
    if not path.is_file():
        return
    if not os.access(path, os.R_OK):
        raise RunError(f"{path}: cannot open it (permission denied)")
    if held_by_writer(path):
        raise RunError(f"{path} is open in another process (is another `lsf run` writing "
                       "it?); wait for it or stop it first")


def saved_config(out: Path) -> dict[str, Any] | None:
    """The config of the run at ``out`` (its checkpoint's, else its file's), None if none."""
    out = Path(out)
    try:
        return checkpoint.read_meta(out)[1]["config"]
    except (FileNotFoundError, checkpoint.CheckpointError, KeyError):
        pass
    state = inspect_run_file(out)
    return state.config if state.kind == "ok" else None


# ----------------------------------------------------------------------------- the plan
@dataclass(frozen=True)
class Branch:
    """Start a new run from ``source``'s stage snapshot at ``episode``."""

    source: Path
    episode: int


@dataclass
class Start:
    """Where the run starts: a checkpoint to continue (or to branch from), or episode 0;
    ``config`` is the config it continues with."""

    config: RunConfig
    ckpt: checkpoint.Checkpoint | None = None
    notices: tuple[str, ...] = ()
    branch: dict[str, Any] | None = None  # provenance of a branch
    complete: str = ""  # a complete run file without its checkpoint: why it is left as it is


def _refuse_other_options(out: Path, diffs: list[str]) -> None:
    if diffs:
        raise RunError(f"--resume {out}: the run was made with other options: "
                       f"{'; '.join(diffs[:3])}; resume it with the same ones (only "
                       "--episodes may grow), or use --force to start over")


def plan(config: RunConfig, out: Path, resume: bool, force: bool,
         branch: Branch | None = None) -> Start:
    """Check that the run can start as asked, before any work; nothing is written. Its notices
    say, once per process, that the arithmetic is not pinned (lsf.arithmetic)."""
    if arithmetic.state().bad_switch:
        raise RunError(arithmetic.state().why)
    start = _plan(config, out, resume, force, branch)
    once = arithmetic.notice_once()
    return replace(start, notices=(*start.notices, once)) if once else start


def _plan(config: RunConfig, out: Path, resume: bool, force: bool,
          branch: Branch | None) -> Start:
    state = inspect_run_file(out)
    has_ckpt = checkpoint.exists(out)
    if branch is not None:
        return _plan_branch(config, out, force, branch, state.kind != "missing" or has_ckpt)
    if not resume:
        if state.kind != "missing" or has_ckpt:
            if not force:
                what = out if state.kind != "missing" else checkpoint.checkpoint_path(out)
                raise RunExists(f"{what} exists: add --resume to continue the run or --force "
                                "to overwrite it")
            check_not_in_use(out)
            return Start(config, notices=(f"--force: overwriting {out}",)
                         if state.kind != "missing" else ())
        return Start(config)
    if state.kind == "foreign":
        raise RunError(f"--resume {out}: not an lsf run file ({state.detail}); refusing to "
                       "overwrite it: choose another --out")
    check_not_in_use(out)
    if has_ckpt:
        c = checkpoint.read(out)  # CheckpointError: one line
        saved = c.meta.get("config", {})
        _refuse_other_options(out, config_differences(saved, config))
        resumed, kept = resumed_config(saved, config)
        rebuilt = state.kind if state.kind in ("missing", "damaged") else ""
        where = (f"resuming {out} at episode {c.episodes_done}/{resumed.episodes}"
                 if c.episodes_done < resumed.episodes else
                 f"{out} is complete ({c.episodes_done} episodes): nothing to run")
        where += f" (the run file was {rebuilt}: rebuilt from its checkpoint)" if rebuilt else ""
        moved = continuation_notice(c.meta.get("arithmetic"), f"resuming {out}")
        return Start(resumed, c, tuple(n for n in (c.notice, where, kept, moved) if n))
    if state.kind == "missing":
        return Start(config)  # nothing to resume: a new run (`make run` resumes or starts)
    if state.kind == "damaged":
        raise RunError(f"--resume {out}: {state.detail} and there is no checkpoint "
                       f"({checkpoint.checkpoint_path(out).name}) to rebuild it from; use "
                       "--force to start over")
    _refuse_other_options(out, config_differences(state.config or {}, config))
    resumed, kept = resumed_config(state.config or {}, config)
    rows, branched = _rows_and_branch(out)
    if rows >= resumed.episodes:
        return Start(resumed, complete=f"{out} is complete ({rows} episodes; no checkpoint "
                     "beside it): nothing to run")
    if rows:
        again = (f"make the branch again with --branch {branched['source']} --from-episode "
                 f"{branched['from_episode']} --force" if branched else
                 "--force runs it again from episode 0")
        raise RunError(f"--resume {out}: its {rows} episodes have no checkpoint "
                       f"({checkpoint.checkpoint_path(out).name}) to continue from; {again}")
    return Start(resumed, notices=tuple(n for n in (
        f"{out} has no checkpoint yet: restarting it from episode 0", kept) if n))


def _rows_and_branch(out: Path) -> tuple[int, dict[str, Any] | None]:
    """The episode rows of the run file ``out`` and its branch provenance (None: not a branch)."""
    with open_run(out) as f:
        return len(f["episodes"]), attr_json(f, "branch")


def _plan_branch(config: RunConfig, out: Path, force: bool, branch: Branch,
                 exists: bool) -> Start:
    src = Path(branch.source)
    if src.resolve() == out.resolve():
        raise RunError(f"--branch {src}: the branch needs its own --out, not the source's file")
    if exists and not force:
        raise RunExists(f"{out} exists: choose another --out for the branch, or --force to "
                        "overwrite it")
    if exists:
        check_not_in_use(out)
    try:
        c = checkpoint.read_snapshot(src, branch.episode)
    except checkpoint.CheckpointError as e:
        raise RunError(f"--branch {src} --from-episode {branch.episode}: {e}") from None
    source_config = c.meta.get("config", {})
    diffs = branch_differences(source_config, config, branch.episode)
    if diffs:
        raise RunError(f"--branch {src}: it was made with options that shaped its first "
                       f"{branch.episode} episodes differently: {'; '.join(diffs[:3])}; "
                       "branch with the same ones")
    provenance = {
        "source": str(src), "from_episode": branch.episode,
        "source_seed": source_config.get("seed"), "seed": config.seed,
        "source_git_commit": c.meta.get("git_commit", "unknown"),
        "source_command": c.meta.get("command", ""),
        "snapshot": c.path.name if c.path is not None else "",
        "source_arithmetic": computed(c.meta, branch.episode - 1),
    }
    note = f"branching {src} at episode {branch.episode} into {out} with seed {config.seed}"
    moved = continuation_notice(provenance["source_arithmetic"], f"branching {src}")
    return Start(config, c, tuple(n for n in (c.notice, note, moved) if n), provenance)
