"""Which runs may be drawn or compared together, and how a figure says what it shows.

Runs of different step functions (dWorldStep and QuickStep give other trajectories), presets
or tasks are not comparable, and one run twice (the same file, or two files of the same run)
would count it twice: :func:`check_comparable` refuses them with one line naming the two files
and the difference; ``allow_mixed`` lets them through and returns the mix, which the figures
then write into their titles (:func:`caption`). Used by `lsf plot` and `lsf compare`.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py

#: What makes two runs comparable: (name, how to read it from a run's config and attributes).
KINDS = ("step function", "preset", "task")
STEP_NAMES = {"step": "dWorldStep", "quick": "QuickStep"}
GROWABLE = ("episodes", "stages")  # a longer run of the same config is the same run


class MixedRuns(ValueError):
    """Runs that must not be mixed (other step function, preset or task; duplicates)."""


@dataclass(frozen=True)
class RunId:
    """What a run is, as the comparisons need it."""

    path: Path
    kind: tuple[str, str, str]  # step function, preset, task
    seed: Any
    config: Mapping[str, Any]

    @property
    def same_run_key(self) -> str:
        return json.dumps({k: v for k, v in self.config.items() if k not in GROWABLE},
                          sort_keys=True)


def run_id(path: Path, config: Mapping[str, Any], attrs: Mapping[str, Any]) -> RunId:
    physics = config.get("physics")
    physics = physics if isinstance(physics, dict) else {}
    step = str(attrs.get("step_function") or physics.get("step_function") or "?")
    kind = (step, str(config.get("preset", "?")), str(config.get("task", "?")))
    return RunId(Path(path), kind, config.get("seed", "?"), config)


def read_run_id(path: Path) -> RunId:
    """A run file's identity, from its attributes only (cheap); OSError/ValueError if the file
    is no readable run file (the caller's loader gives the one-line error)."""
    with h5py.File(path, "r", locking=False) as f:
        attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
    config = json.loads(str(attrs.get("config", "{}")))
    return run_id(path, config if isinstance(config, dict) else {}, attrs)


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return Path(a).resolve() == Path(b).resolve()


def check_ids(ids: Sequence[RunId], allow_mixed: bool = False) -> list[str]:
    """[] if the runs are of one kind and none twice; else MixedRuns (one line: the first two
    files that differ and how), or with ``allow_mixed`` the mix, e.g. ["step function quick,
    step", "duplicate runs"]."""
    mix: list[str] = []
    for i, name in enumerate(KINDS):
        values = sorted({r.kind[i] for r in ids})
        if len(values) > 1:
            a = ids[0]
            b = next(r for r in ids if r.kind[i] != a.kind[i])
            if not allow_mixed:
                raise MixedRuns(f"{a.path} and {b.path} differ in {name} ({a.kind[i]} vs "
                                f"{b.kind[i]}): give runs of one {name}, or add --allow-mixed")
            mix.append(f"{name} {', '.join(values)}")
    for j, b in enumerate(ids):
        for a in ids[:j]:
            same = _same_file(a.path, b.path)
            if same or a.same_run_key == b.same_run_key:
                what = "the same file" if same else f"files of the same run (seed {a.seed})"
                if not allow_mixed:
                    raise MixedRuns(f"{a.path} and {b.path} are {what}: give each run once, "
                                    "or add --allow-mixed")
                if "duplicate runs" not in mix:
                    mix.append("duplicate runs")
    return mix


def check_comparable(paths: Sequence[Path], allow_mixed: bool = False) -> list[str]:
    """:func:`check_ids` of run files (read from their attributes)."""
    return check_ids([read_run_id(Path(p)) for p in paths], allow_mixed)


def seeds_text(seeds: Sequence[Any]) -> str:
    """[0, 1, 2, 5] → "0-2, 5" (in the given order, runs of consecutive integers joined)."""
    out: list[str] = []
    ints = [s for s in seeds if isinstance(s, int)]
    if len(ints) != len(seeds):
        return ", ".join(map(str, seeds))
    i = 0
    while i < len(ints):
        j = i
        while j + 1 < len(ints) and ints[j + 1] == ints[j] + 1:
            j += 1
        out.append(f"{ints[i]}-{ints[j]}" if j > i + 1 else ", ".join(map(str, ints[i:j + 1])))
        i = j + 1
    return ", ".join(out)


def caption(ids: Sequence[RunId], mix: Sequence[str] = ()) -> str:
    """"preset smoke, dWorldStep, 3 runs (seeds 0-2)"; a mix first, in capitals."""
    steps = sorted({STEP_NAMES.get(r.kind[0], r.kind[0]) for r in ids})
    presets = sorted({r.kind[1] for r in ids})
    n = len(ids)
    runs = (f"1 run (seed {ids[0].seed})" if n == 1
            else f"{n} runs (seeds {seeds_text([r.seed for r in ids])})")
    text = f"preset {'/'.join(presets)}, {'/'.join(steps)}, {runs}"
    return f"MIXED: {'; '.join(mix)} | {text}" if mix else text


def seed_labels(ids: Sequence[RunId]) -> list[str]:
    """A curve's label: its seed ("seed 3"); the file's name added where seeds repeat."""
    labels = [f"seed {r.seed}" for r in ids]
    return [f"{lab} ({r.path.stem})" if labels.count(lab) > 1 else lab
            for lab, r in zip(labels, ids, strict=True)]
