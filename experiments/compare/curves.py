"""Reading `lsf compare`'s run files: each agent's R curves, refusing a mix of runs.

:func:`load_curves` reads the run files, refusing a mix as `lsf plot` does
(experiments.analysis.runsets.check_comparable) and runs whose configs differ in anything but the
agent and the seed (e.g. the budget), or a run that is not finished.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from experiments.compare.agents import AGENT_KEYS, CompareError
from experiments.run.runfile import RecordError, read_config, read_table


@dataclass(frozen=True)
class Curves:
    """R per episode of one agent's runs: ``R[s, e]`` for seed ``seeds[s]``, episode e."""

    agent: str
    seeds: tuple[int, ...]
    R: np.ndarray


def comparable(config: dict[str, Any]) -> dict[str, Any]:
    """A run's config but for the keys its agent and seed set (AGENT_KEYS)."""
    return {k: v for k, v in config.items() if k not in AGENT_KEYS}


def _first_difference(a: Any, b: Any, prefix: str = "") -> str:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            d = _first_difference(a.get(k), b.get(k), f"{prefix}.{k}" if prefix else k)
            if d:
                return d
        return ""
    return "" if a == b else f"{prefix} ({a!r} vs {b!r})"


def load_curves(paths: Mapping[str, Sequence[Path]]) -> tuple[list[Curves], dict[str, Any]]:
    """Each agent's R curves and the configuration the runs share; CompareError (one line) for
    an unreadable file, a run that is not finished, or runs that differ in anything but the
    agent and the seed (step function, preset, task, budget, any parameter)."""
    from experiments.analysis.runsets import MixedRuns, check_comparable

    try:  # other step functions, presets or tasks, or one run twice: as `lsf plot` refuses
        check_comparable([p for files in paths.values() for p in files])
    except MixedRuns as e:
        raise CompareError(f"mixed runs: {e}".replace(", or add --allow-mixed", "")) from None
    except (OSError, ValueError):
        pass  # an unreadable file: its one-line error below
    shared: dict[str, Any] | None = None
    first: Path | None = None
    curves = []
    for agent, files in paths.items():
        rows, seeds = [], []
        for path in files:
            try:
                config = read_config(path)
                table = read_table(path)
            except (RecordError, OSError, KeyError, ValueError) as e:
                raise CompareError(str(e).splitlines()[0] if str(e) else f"{path}: unreadable"
                                   ) from None
            if shared is None:
                shared, first = comparable(config), path
            else:
                diff = _first_difference(shared, comparable(config))
                if diff:
                    raise CompareError(f"mixed runs: {path} and {first} differ in {diff}; "
                                       "compare runs made with the same options only")
            n = int(config.get("episodes", 0))
            if len(table) != n:
                raise CompareError(f"{path}: {len(table)} of {n} episodes done; finish it "
                                   "first (rerun `lsf compare` with the same options)")
            rows.append(np.asarray(table["R"], dtype=float))
            seeds.append(int(config.get("seed", -1)))
        curves.append(Curves(agent, tuple(seeds), np.vstack(rows)))
    return curves, shared or {}
