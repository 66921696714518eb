"""`lsf compare crawl --fusion-from GLOB`: the fusion agent's rows from existing runs' crawl stages.

The crawl stage of `lsf run maze --seed s` is the LS-fusion crawl run of seed s (the same
generator, per-task counters, modules from the crawl task's own pool; tests/test_compare.py
shows it bit for bit on the smoke preset). So the first N episodes of a maze or crawl run file,
complete or not, are the fusion agent's N-episode crawl run if that file made them with the same
step function and crawl settings. :func:`reused_fusion` takes one such file per seed from a glob
and refuses, with one line naming the file and the difference, a file of another step function,
of other crawl settings, or with too few crawl episodes (configured or done). The files are only
read (experiments.run.runfile.open_run: read-only, without HDF5's file lock, so that a run that
`lsf run` is still appending to can be read too); they are never resumed or written.
"""

from __future__ import annotations

import dataclasses
import glob
import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from experiments.compare.agents import Agent, CompareError, agent_config
from experiments.compare.curves import Curves, comparable
from experiments.config import RunConfig, with_legacy_values
from experiments.run.runfile import RecordError, episodes_consistent

FUSION = Agent("fusion")


def matched_files(pattern: str) -> list[Path]:
    """The files ``pattern`` (a glob, ``~`` expanded) matches, sorted; CompareError if none."""
    files = sorted(Path(p) for p in glob.glob(os.path.expanduser(pattern)) if Path(p).is_file())
    if not files:
        raise CompareError(f"--fusion-from {pattern!r} matches no file")
    return files


def crawl_stage(stages: Sequence[Sequence[Any]]) -> int:
    """Episodes of the crawl stage a task sequence starts with (0 if it starts otherwise)."""
    return int(stages[0][1]) if stages and stages[0][0] == "crawl" else 0


def setting_differences(saved: dict[str, Any], wanted: RunConfig) -> list[str]:
    """What differs between the saved run and ``wanted`` in anything that shaped the saved
    run's first ``wanted.episodes`` episodes: the differences of a branch there
    (experiments.run.resume.branch_differences) into ``wanted`` one episode longer, under the
    saved run's own task name (a maze run's maze settings and stage lengths are its own)."""
    from experiments.run.resume import branch_differences

    n = wanted.episodes
    try:
        probe = dataclasses.replace(wanted, task=str(saved.get("task")), episodes=n + 1,
                                    stages=(("crawl", n + 1),))
    except ValueError as e:
        return [str(e)]
    diffs = branch_differences(saved, probe, n)
    return sorted(diffs, key=lambda d: not d.startswith("preset "))  # the preset first


def refusal(path: Path, saved: dict[str, Any], episodes: np.ndarray, wanted: RunConfig) -> str:
    """Why the first ``wanted.episodes`` episodes of the run file at ``path`` (its saved config,
    its episode rows) are not the fusion run ``wanted`` ('' if they are): one line."""
    n, step = wanted.episodes, wanted.physics.step_function
    full = with_legacy_values(saved)
    theirs = full.get("physics", {}).get("step_function")
    if theirs != step:
        return f"{path}: other step function ({theirs}, the comparison's is {step})"
    stages = full.get("stages") or []
    if crawl_stage(stages) < n:
        sequence = ", ".join(f"{t} {k}" for t, k in stages)
        return (f"{path}: too few episodes: its sequence ({sequence}) starts with "
                f"{crawl_stage(stages)} crawl episodes, the comparison has {n}")
    if len(episodes) < n:
        return f"{path}: too few episodes: {len(episodes)} of the {n} crawl episodes done"
    broken = episodes_consistent(episodes[:n])
    if broken:
        return f"{path}: {broken}; if `lsf run` is writing it, retry"
    diffs = setting_differences(saved, wanted)
    if diffs:
        more = f" (and {len(diffs) - 3} more)" if len(diffs) > 3 else ""
        return f"{path}: other crawl settings: {'; '.join(diffs[:3])}{more}"
    return ""


def rows_seed(path: Path, saved: dict[str, Any], branch: Any, n: int) -> Any:
    """The seed that made the run's first ``n`` episodes: its own, or for a run branched
    (``lsf run --branch``) at episode ``n`` or later its source's; CompareError if they are
    of both (a branch of another seed taken before episode ``n``)."""
    seed = saved.get("seed")
    if not isinstance(branch, dict) or branch.get("source_seed", seed) == seed:
        return seed
    if int(branch.get("from_episode", 0)) >= n:
        return branch["source_seed"]
    raise CompareError(f"{path}: its first {n} episodes are of two seeds (a branch of seed "
                       f"{seed} from a run of seed {branch['source_seed']} at episode "
                       f"{branch.get('from_episode')})")


def _read(path: Path, n: int) -> tuple[Any, dict[str, Any], np.ndarray]:
    """The seed of a run file's first ``n`` episodes, its saved config and its episode rows;
    CompareError (one line) if unreadable."""
    from experiments.analysis.plots import load_run

    try:
        run = load_run(path)
    except RecordError as e:
        raise CompareError(str(e)) from None
    branch = json.loads(run.attrs["branch"]) if "branch" in run.attrs else None
    return rows_seed(path, run.config, branch, n), run.config, run.episodes


@dataclass(frozen=True)
class Reused:
    """The fusion agent's curves read from the files ``pattern`` matched (``files``, one per
    seed, in the order of the seeds)."""

    pattern: str
    curves: Curves
    files: tuple[Path, ...]
    shared: dict[str, Any]  # the fusion agent's configuration but for AGENT_KEYS

    def merged(self, agents: Sequence[Agent], curves: Sequence[Curves], shared: dict[str, Any]
               ) -> tuple[list[Curves], dict[str, Any]]:
        """The run agents' curves with these in the order of ``agents``, and the configuration
        the runs share (the fusion agent's, if no agent ran)."""
        by_name = {c.agent: c for c in [*curves, self.curves]}
        return [by_name[a.name] for a in agents], shared or self.shared

    def describe(self) -> list[str]:
        """Per seed, the file its rows come from: "fusion s0: the first 1000 crawl episodes of
        F"."""
        n = self.curves.R.shape[1]
        return [f"fusion s{seed}: the first {n} crawl episodes of {path}"
                for seed, path in zip(self.curves.seeds, self.files, strict=True)]

    def summary(self) -> dict[str, Any]:
        """Its keys of the comparison's JSON: the pattern, the files and their episodes."""
        return {"fusion_from": {"pattern": self.pattern, "files": [str(p) for p in self.files],
                                "episodes": int(self.curves.R.shape[1])}}


def reused_fusion(pattern: str, task: str, agents: Sequence[Agent], seeds: Sequence[int],
                  preset_name: str, episodes: int | None, step_function: str) -> Reused:
    """The fusion agent's crawl curves over ``seeds`` from the first episodes of the run files
    ``pattern`` matches (one per seed; files of other seeds are ignored); CompareError (one
    line) for a comparison without it, or a file that cannot serve."""
    if task != "crawl" or FUSION not in agents:
        raise CompareError("--fusion-from reads crawl stages: give TASK crawl and the fusion "
                           "agent in --agents")
    wanted = {s: agent_config(FUSION, s, preset_name, "crawl", episodes, step_function)
              for s in seeds}
    chosen: dict[int, tuple[Path, np.ndarray]] = {}
    n = wanted[seeds[0]].episodes
    for path in matched_files(pattern):
        seed, saved, rows = _read(path, n)
        if seed not in wanted:
            continue
        if seed in chosen:
            raise CompareError(f"{chosen[seed][0]} and {path} are both runs of seed {seed}: "
                               "give --fusion-from a pattern that matches one run per seed")
        why = refusal(path, saved, rows, wanted[seed])
        if why:
            raise CompareError(why)
        chosen[seed] = path, np.asarray(rows["R"][:n], dtype=float)
    missing = [s for s in seeds if s not in chosen]
    if missing:
        raise CompareError(f"--fusion-from {pattern!r} matches no run of seed {missing[0]}")
    curves = Curves(FUSION.name, tuple(seeds), np.vstack([chosen[s][1] for s in seeds]))
    shared = comparable(json.loads(json.dumps(wanted[seeds[0]].to_dict())))
    return Reused(pattern, curves, tuple(chosen[s][0] for s in seeds), shared)
