"""The cost of a paper run, from measurements: run files and checkpoints.

:func:`run_cost` reads run files (their ``episodes`` rows: simulated duration, wall time and
time inside the world step per episode), groups them by task and step function, and
extrapolates the CPU-hours of one 4000-episode HumanoidMaze run and of ``make
reproduce-10-runs`` (10 runs) from wall seconds per simulated second and each stage's typical
episode length, saying which stages were measured and which were not. :func:`checkpoint_cost`
measures the size and write time of a real checkpoint, re-written by
:func:`experiments.run.checkpoint.save` and with HDF5 compression.
"""

from __future__ import annotations

import json
import os
import statistics
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from tasks.base import TaskConfig
from tasks.maze import MazeConfig
from tasks.schedule import PAPER_SEQUENCE

#: The time-outs [s] of the config (paper §4.1: 20 s for the primitive tasks; the maze's [D])
TIME_OUTS = {"crawl": TaskConfig().max_time, "turn-left": TaskConfig().max_time,
             "turn-right": TaskConfig().max_time, "maze": MazeConfig().max_time}
RUNS_OF_REPRODUCE = 10  # make reproduce-10-runs: seeds 0-9
#: Episodes at the end of a task's rows taken as its "typical" episode length (learned stage).
TAIL = 100


class CostError(ValueError):
    """A run file cannot be used: one line."""


def _episodes(path: Path) -> tuple[np.ndarray, str, str]:
    """A run file's episode rows (read without HDF5's lock: also while it is being written),
    its step function and its agent (fusion or scratch)."""
    try:
        with h5py.File(path, "r", locking=False) as f:
            if "episodes" not in f:
                raise CostError(f"{path}: not an lsf run file (no episodes table)")
            rows = f["episodes"][()]
            config = json.loads(f.attrs.get("config", "{}"))
            step = f.attrs.get("step_function") or config.get("physics", {}).get("step_function")
    except (OSError, ValueError) as e:
        raise CostError(f"{path}: cannot read it as an lsf run file ({e})") from None
    if isinstance(step, bytes):
        step = step.decode()
    return rows, str(step or "step"), str(config.get("ls", "fusion"))


Key = tuple[str, str, str]  # task, step function, agent


def measure(paths: Sequence[Path]) -> dict[Key, dict[str, Any]]:
    """Per (task, step function, agent): episodes, simulated, wall and world-step seconds,
    wall s per simulated s over all of them and of the median episode."""
    acc: dict[Key, dict[str, Any]] = {}
    for path in paths:
        rows, step, agent = _episodes(path)
        if not len(rows):
            continue
        tasks = np.char.decode(rows["task"].astype("S16"), "ascii")
        for task in dict.fromkeys(tasks.tolist()):
            mine = rows[tasks == task]
            rec = acc.setdefault((task, step, agent), {"files": [], "episodes": 0, "sim_s": 0.0,
                                                 "wall_s": 0.0, "ode_s": 0.0, "tail": [],
                                                 "rates": []})
            rec["files"].append(str(path))
            rec["episodes"] += len(mine)
            rec["sim_s"] += float(mine["duration"].sum())
            rec["wall_s"] += float(mine["wall_s"].sum())
            rec["ode_s"] += float(mine["ode_s"].sum())
            rec["tail"] += mine["duration"][-TAIL:].tolist()
            timed = mine[mine["duration"] > 0]
            rec["rates"] += (timed["wall_s"] / timed["duration"]).tolist()
    for rec in acc.values():
        rec["wall_per_sim_s"] = rec["wall_s"] / rec["sim_s"]
        # robust to the episodes that waited for a core (another job, a session's start)
        rec["median_wall_per_sim_s"] = statistics.median(rec.pop("rates"))
        rec["outside_world_step"] = 1.0 - rec["ode_s"] / rec["wall_s"]
        rec["typical_episode_s"] = statistics.mean(rec.pop("tail"))
    return acc


#: The episode of `lsf bench episode` whose CPU µs per physics step stands for each task.
PROFILE_EPISODE = {"crawl": "crawl-scratch-3dof", "turn-left": "crawl-scratch-3dof",
                   "turn-right": "crawl-scratch-3dof", "maze": "maze-planning"}
PHYSICS_STEPS_PER_S = 5000  # 0.2 ms physics step


def profile_rates(profile: dict[str, Any], step: str, loop: str = "c") -> dict[str, float]:
    """CPU µs per physics step per task from an episode profile (its world-step-only runs)."""
    by_name = {(e["name"], e["step_function"], e["loop"]): e for e in profile["episodes"]}
    out = {}
    for task, name in PROFILE_EPISODE.items():
        e = by_name.get((name, step, loop))
        if e is not None:
            out[task] = float(e.get("world_step_only", e)["cpu_us_per_physics_step"])
    return out


def run_cost(paths: Sequence[Path], sequence: Sequence[tuple[str, int]] = PAPER_SEQUENCE,
             step_functions: Sequence[str] = ("step", "quick"),
             profile: dict[str, Any] | None = None) -> dict[str, Any]:
    """CPU-hours of one LS-fusion run of ``sequence`` and of 10, per step function, with the
    assumptions: a stage measured in the files (LS-fusion files first, else single-LS ones)
    uses its wall s per simulated s and its typical (last 100 episodes) episode length; a stage
    not measured borrows the wall s per simulated s of a measured task with the same step
    function (crawl first) and assumes episodes as long as its time-out (an upper bound). Wall
    time on a shared host includes waiting for a core: an upper bound on CPU time; the same
    stages at the median episode's wall s per simulated s (``typical``) are not inflated by
    the episodes that waited."""
    measured = measure(paths)
    out: dict[str, Any] = {"measured": [
        {"task": t, "step_function": s, "agent": a, **rec}
        for (t, s, a), rec in sorted(measured.items())]}
    for step in step_functions:
        mine: dict[str, dict[str, Any]] = {}
        for agent in ("scratch", "fusion"):  # fusion overrides
            mine.update({t: {**rec, "agent": a} for (t, s, a), rec in measured.items()
                         if s == step and a == agent})
        if not mine:
            continue
        stages, total_s, typical_s = [], 0.0, 0.0
        fallback = mine.get("crawl") or next(iter(mine.values()))
        for task, n in sequence:
            rec = mine.get(task)
            src = rec if rec is not None else fallback
            median = src["median_wall_per_sim_s"]
            if rec is not None:
                rate, length = rec["wall_per_sim_s"], rec["typical_episode_s"]
                basis = (f"measured: {rec['episodes']} {task} episodes ({rec['agent']}), "
                         f"{rate:.3f} wall s per simulated s, typical episode {length:.1f} s")
            else:
                name = next(t for t, r in mine.items() if r is fallback)
                rate, length = fallback["wall_per_sim_s"], TIME_OUTS.get(task, 20.0)
                basis = (f"NOT measured: {name}'s {rate:.3f} wall s per simulated s, episodes "
                         f"at the {length:g} s time-out (upper bound)")
            seconds = n * length * rate
            total_s += seconds
            typical_s += n * length * median
            stages.append({"task": task, "episodes": n, "measured": rec is not None,
                           "wall_per_sim_s": rate, "episode_s": length,
                           "cpu_hours": seconds / 3600, "basis": basis,
                           "median_wall_per_sim_s": median,
                           "typical_cpu_hours": n * length * median / 3600})
        out[step] = {"stages": stages, "one_run_cpu_hours": total_s / 3600,
                     "ten_runs_cpu_hours": RUNS_OF_REPRODUCE * total_s / 3600,
                     "typical": {"one_run_cpu_hours": typical_s / 3600,
                                 "ten_runs_cpu_hours": RUNS_OF_REPRODUCE * typical_s / 3600}}
        rates = profile_rates(profile, step) if profile is not None else {}
        if rates:  # the same episode lengths, at the profile's CPU cost per physics step
            est, cpu_s = [], 0.0
            for stage in stages:
                us = rates.get(stage["task"])
                if us is None:
                    continue
                sec = (stage["episodes"] * stage["episode_s"] * PHYSICS_STEPS_PER_S * us * 1e-6)
                cpu_s += sec
                est.append({"task": stage["task"], "cpu_us_per_physics_step": us,
                            "episode_s": stage["episode_s"], "cpu_hours": sec / 3600,
                            "profile_episode": PROFILE_EPISODE[stage["task"]]})
            out[step]["profile"] = {"stages": est, "one_run_cpu_hours": cpu_s / 3600,
                                    "ten_runs_cpu_hours": RUNS_OF_REPRODUCE * cpu_s / 3600}
    return out


def cost_lines(cost: dict[str, Any]) -> list[str]:
    """The command's text: what was measured, what is extrapolated, the totals."""
    lines = ["measured (run files):"]
    for m in cost["measured"]:
        lines.append(
            f"  {m['task']:<11} {m['step_function']:<5} {m['agent']:<8}{m['episodes']:>5} ep  "
            f"{m['sim_s']:9.0f} simulated s  {m['wall_s']:9.0f} wall s  "
            f"{m['wall_per_sim_s']:.3f} wall s / simulated s "
            f"(median episode {m['median_wall_per_sim_s']:.3f})  outside the world step "
            f"{100 * m['outside_world_step']:.1f} %  "
            f"typical episode {m['typical_episode_s']:.1f} s")
    for step in ("step", "quick"):
        if step not in cost:
            continue
        c = cost[step]
        name = "dWorldStep" if step == "step" else "QuickStep(20)"
        lines.append(f"{name}: one 4000-episode run {c['one_run_cpu_hours']:.1f} CPU-hours, "
                     f"10 runs {c['ten_runs_cpu_hours']:.0f} CPU-hours (wall time of the "
                     "files: an upper bound on a shared host)")
        for s in c["stages"]:
            lines.append(f"  {s['task']:<11} {s['episodes']:>5} ep  {s['cpu_hours']:6.2f} h  "
                         f"({s['basis']})")
        t = c["typical"]
        lines.append(f"  at the median episode's wall s per simulated s (not counting the "
                     f"episodes that waited for a core): one run {t['one_run_cpu_hours']:.1f} "
                     f"CPU-hours, 10 runs {t['ten_runs_cpu_hours']:.0f}")
        for s in c["stages"]:
            lines.append(f"    {s['task']:<11} {s['median_wall_per_sim_s']:.3f} wall s per "
                         f"simulated s  {s['typical_cpu_hours']:6.2f} h")
        if "profile" in c:
            p = c["profile"]
            lines.append(f"  with the compiled loop's CPU cost per physics step (episode "
                         f"profile, same episode lengths): one run {p['one_run_cpu_hours']:.1f} "
                         f"CPU-hours, 10 runs {p['ten_runs_cpu_hours']:.0f}")
            for s in p["stages"]:
                lines.append(f"    {s['task']:<11} {s['cpu_us_per_physics_step']:6.1f} µs per "
                             f"physics step ({s['profile_episode']})  {s['cpu_hours']:6.2f} h")
    return lines


# ----------------------------------------------------------------------------- checkpoints
def _read_checkpoint(path: Path) -> tuple[int, dict[str, np.ndarray], dict[str, Any],
                                         dict[str, np.ndarray]]:
    arrays: dict[str, np.ndarray] = {}
    with h5py.File(path, "r", locking=False) as f:
        def visit(name: str, obj: Any) -> None:
            if isinstance(obj, h5py.Dataset):
                arrays[name] = obj[()]

        f["arrays"].visititems(visit)
        tables = {k: v[()] for k, v in f["tables"].items()} if "tables" in f else {}
        meta = json.loads(f.attrs.get("meta", "{}"))
        done = int(f.attrs.get("episodes_done", 0))
    return done, arrays, meta, tables


def _read_dataset(_name: str, obj: Any) -> None:
    if isinstance(obj, h5py.Dataset):
        obj[()]  # noqa: B018  (reading is the point)


def _write_compressed(path: Path, arrays: dict[str, np.ndarray], compression: str | None,
                      opts: int | None, shuffle: bool) -> None:
    with h5py.File(path, "w") as f:
        g = f.create_group("arrays")
        for key, value in arrays.items():
            value = np.asarray(value)
            kw: dict[str, Any] = {}
            if compression is not None and value.ndim > 0 and value.size > 64:
                kw = {"compression": compression, "compression_opts": opts, "shuffle": shuffle}
            g.create_dataset(key, data=value, **kw)
    with open(path, "rb+") as fh:
        os.fsync(fh.fileno())


def checkpoint_cost(path: Path, repeats: int = 3) -> dict[str, Any]:
    """Size and write time of the checkpoint ``path`` re-written by checkpoint.save (the
    current format), and of its arrays written plainly and with lzf / gzip level 1 (median of
    ``repeats``, with fsync), plus the read-back time of each."""
    from experiments.run import checkpoint

    done, arrays, meta, tables = _read_checkpoint(path)
    modules = {k.split("/")[1] for k in arrays if k.startswith("modules/")}
    out: dict[str, Any] = {"source": str(path), "modules": len(modules), "arrays": len(arrays),
                           "array_bytes": int(sum(np.asarray(v).nbytes for v in arrays.values())),
                           "variants": {}}
    with tempfile.TemporaryDirectory(prefix="lsf-ckpt-") as tmp:
        run = Path(tmp) / "run.h5"
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            checkpoint.save(run, done, arrays, meta, tables)
            times.append(time.perf_counter() - t0)
        out["checkpoint_save"] = {"bytes": checkpoint.checkpoint_path(run).stat().st_size,
                                  "write_s": statistics.median(times)}
        variants = {"none": (None, None, False), "lzf": ("lzf", None, False),
                    "lzf+shuffle": ("lzf", None, True), "gzip1": ("gzip", 1, False),
                    "gzip1+shuffle": ("gzip", 1, True)}
        for name, (comp, opts, shuffle) in variants.items():
            target = Path(tmp) / f"{name}.h5"
            w, r = [], []
            for _ in range(repeats):
                t0 = time.perf_counter()
                _write_compressed(target, arrays, comp, opts, shuffle)
                w.append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                with h5py.File(target, "r") as f:
                    f["arrays"].visititems(_read_dataset)
                r.append(time.perf_counter() - t0)
            out["variants"][name] = {"bytes": target.stat().st_size,
                                     "write_s": statistics.median(w),
                                     "read_s": statistics.median(r)}
    base = out["variants"]["none"]["bytes"]
    for v in out["variants"].values():
        v["size_ratio"] = v["bytes"] / base
    return out
