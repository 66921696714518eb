"""Simulator benchmark: µs per physics step of robot.sim against a pure-C driver of the same model.

Three scenarios of per-control-step PD targets (pure functions of a seed), both step functions.
The C driver (bench/sim_c.c, compiled on demand into bench/build/) reads the same model text
(:func:`robot.model.export_text`), the same link poses
(:func:`robot.kinematics.forward_kinematics`) and the same targets, and runs the same
per-physics-step order; its final state must equal the Python simulator's bit for bit, which
proves that both simulate the same model. The simulator runs with
its default, compiled loop (robot/cloop.c: ``python_us``, ``ratio``) and with the Python loop
(``python_loop_us``, ``python_loop_ratio``); the three runs of one repeat are interleaved (order
rotated) and ratios are taken within the repeat (the host is noisy); medians are reported.
"""

from __future__ import annotations

import gc
import os
import statistics
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import cast

import numpy as np

from experiments.bench.c_driver import (
    REPO,
    RunResult,
    c_command,
    compile_c,
    run_c,
    write_inputs,
)
from experiments.bench.meta import metadata
from experiments.bench.scenarios import SCENARIOS, scenario_targets
from robot.model import HUMANOID, Model
from robot.sim import SimConfig, Simulator

DEFAULT_OUT = REPO / "bench" / "results" / "sim.json"

STEP_FUNCTIONS = ("step", "quick")
#: The bar: the simulator (compiled loop) / C, on every scenario and both step functions.
MAX_STEP_RATIO = 1.10


# ----------------------------------------------------------------------------- runs
def body_state(sim: Simulator) -> list[list[float]]:
    return [
        [*b.getPosition(), *b.getQuaternion(), *b.getLinearVel(), *b.getAngularVel()]
        for b in sim.bodies
    ]


def run_python(
    targets: np.ndarray,
    step_function: str,
    warmup: int,
    quick_iterations: int = 20,
    pose: str = "lying",
    model: Model = HUMANOID,
    loop: str = "c",
) -> RunResult:
    """robot.sim.Simulator: step_control(row, 25) per target row; only rows after warm-up timed."""
    config = SimConfig(step_function=step_function, quick_iterations=quick_iterations, model=model,
                       loop=loop)
    sim = Simulator(config)
    sim.reset(pose)  # reseeds ODE's random generator, as the C driver does
    n = model.steps_per_control
    for row in targets[:warmup]:
        sim.step_control(row, n)
    contacts0 = sim.contact_points
    timed = targets[warmup:]
    gc.collect()
    t0, c0 = time.perf_counter(), time.thread_time()
    for row in timed:
        sim.step_control(row, n)
    elapsed, cpu = time.perf_counter() - t0, time.thread_time() - c0
    steps = len(timed) * n
    return RunResult(
        1e6 * elapsed / steps,
        1e6 * cpu / steps,
        (sim.contact_points - contacts0) / steps,
        steps,
        sim.contact_points,
        body_state(sim),
    )


@dataclass(frozen=True)
class Pair:
    python: RunResult  # the simulator with its compiled loop
    c: RunResult
    python_loop: RunResult | None = None  # the simulator with the Python loop

    @property
    def ratio(self) -> float:
        return self.python.us_per_step / self.c.us_per_step

    @property
    def cpu_ratio(self) -> float:
        return self.python.cpu_us_per_step / self.c.cpu_us_per_step

    @property
    def identical(self) -> bool:
        runs = [self.python] + ([self.python_loop] if self.python_loop is not None else [])
        return all(r.state == self.c.state and r.contacts == self.c.contacts for r in runs)


def run_pair(
    targets: np.ndarray, c_cmd: list[str], step_function: str, warmup: int,
    quick_iterations: int, c_first: bool, rotation: int | None = None,
) -> Pair:
    """The simulator (compiled loop), the C driver and (``rotation`` given) the simulator with
    the Python loop on the same inputs, back to back; the order alternates (C first or not) or
    rotates through the three."""
    runs: dict[str, Callable[[], RunResult]] = {
        "c": lambda: run_c(c_cmd),
        "python": lambda: run_python(targets, step_function, warmup, quick_iterations),
    }
    if rotation is not None:
        runs["python_loop"] = lambda: run_python(targets, step_function, warmup,
                                                 quick_iterations, loop="python")
    order = list(runs)
    if rotation is not None:
        order = order[rotation % 3:] + order[: rotation % 3]
    elif not c_first:
        order.reverse()
    out = {name: runs[name]() for name in order}
    return Pair(out["python"], out["c"], out.get("python_loop"))


def summarize(pairs: list[Pair]) -> dict:
    """The issue's per-step-function record: medians over pairs, ratio taken pair by pair."""
    med = statistics.median
    out = {
        "python_us": med(p.python.us_per_step for p in pairs),
        "c_us": med(p.c.us_per_step for p in pairs),
        "ratio": med(p.ratio for p in pairs),
        "contacts": med(p.python.contacts_per_step for p in pairs),
        "identical": all(p.identical for p in pairs),
        # the same from thread CPU time (robust to waiting for a core on a loaded host)
        "python_cpu_us": med(p.python.cpu_us_per_step for p in pairs),
        "c_cpu_us": med(p.c.cpu_us_per_step for p in pairs),
        "ratio_cpu": med(p.cpu_ratio for p in pairs),
        # the fastest run of each over the repeats: the least disturbed by a loaded host
        "python_min_us": min(p.python.us_per_step for p in pairs),
        "c_min_us": min(p.c.us_per_step for p in pairs),
        "ratio_min": min(p.python.us_per_step for p in pairs) / min(p.c.us_per_step for p in pairs),
        "ratio_cpu_min": (min(p.python.cpu_us_per_step for p in pairs)
                          / min(p.c.cpu_us_per_step for p in pairs)),
        "pairs": [
            {"python_us": p.python.us_per_step, "c_us": p.c.us_per_step, "ratio": p.ratio,
             "python_cpu_us": p.python.cpu_us_per_step, "c_cpu_us": p.c.cpu_us_per_step,
             "ratio_cpu": p.cpu_ratio}
            for p in pairs
        ],
    }
    loops = [(p.python_loop, p.c) for p in pairs if p.python_loop is not None]
    if loops:
        out.update(
            python_loop_us=med(py.us_per_step for py, _ in loops),
            python_loop_ratio=med(py.us_per_step / c.us_per_step for py, c in loops),
            python_loop_cpu_us=med(py.cpu_us_per_step for py, _ in loops),
            python_loop_ratio_cpu=med(py.cpu_us_per_step / c.cpu_us_per_step for py, c in loops),
            python_loop_ratio_min=(min(py.us_per_step for py, _ in loops)
                                   / min(c.us_per_step for _, c in loops)),
        )
        for rec, p in zip(cast(list, out["pairs"]), pairs, strict=True):
            if p.python_loop is not None:
                rec.update(python_loop_us=p.python_loop.us_per_step,
                           python_loop_cpu_us=p.python_loop.cpu_us_per_step)
    if not out["identical"]:
        out["c_contacts"] = med(p.c.contacts_per_step for p in pairs)
    return out


def default_loop() -> str:
    """The loop a default simulator runs here: "c", or "python" if the library is missing."""
    sim = Simulator(SimConfig())
    sim.reset("lying")
    return sim.loop


def step_over_quick(record: dict) -> dict | None:
    if "step" not in record or "quick" not in record:
        return None
    s, q = record["step"], record["quick"]
    return {
        "python": s["python_us"] / q["python_us"], "c": s["c_us"] / q["c_us"],
        "python_cpu": s["python_cpu_us"] / q["python_cpu_us"],
        "c_cpu": s["c_cpu_us"] / q["c_cpu_us"],
    }


def run_benchmark(
    seconds: float = 10.0,
    repeats: int = 3,
    scenarios: Sequence[str] = SCENARIOS,
    step_functions: Sequence[str] = STEP_FUNCTIONS,
    quick_iterations: int = 20,
    warmup_seconds: float = 0.2,
    seed: int = 0,
    command: str | None = None,
    progress: Callable[[str], None] | None = None,
    python_loop: bool = True,
) -> dict:
    """Interleaved simulator/C runs per scenario and step function (and the simulator with its
    Python loop, if ``python_loop``); JSON-ready results."""
    if not seconds > 0 or repeats < 1 or warmup_seconds < 0:
        raise ValueError("seconds must be > 0, repeats >= 1 and warmup_seconds >= 0")
    model = HUMANOID
    wall0 = time.perf_counter()
    meta = metadata(command)
    binary = compile_c()
    warmup = round(warmup_seconds / model.control_step)
    n_control = warmup + max(1, round(seconds / model.control_step))
    targets = {s: scenario_targets(s, n_control, seed, model) for s in scenarios}
    keys = [(s, f) for s in scenarios for f in step_functions]
    pairs: dict[tuple[str, str], list[Pair]] = {k: [] for k in keys}
    with tempfile.TemporaryDirectory(prefix="lsf-bench-") as tmp:
        inputs = write_inputs(Path(tmp), targets, model)
        for r in range(repeats):
            for i, (s, f) in enumerate(pairs):
                cmd = c_command(binary, inputs, s, f, warmup, quick_iterations)
                pair = run_pair(targets[s], cmd, f, warmup, quick_iterations, (r + i) % 2 == 1,
                                rotation=r + i if python_loop else None)
                pairs[s, f].append(pair)
                if progress is not None:
                    extra = "" if pair.python_loop is None else (
                        f"  (Python loop {pair.python_loop.us_per_step:7.1f} µs, ratio "
                        f"{pair.python_loop.us_per_step / pair.c.us_per_step:.3f})")
                    progress(
                        f"{s:<9} {f:<5} #{r + 1}: python {pair.python.us_per_step:7.1f} µs  "
                        f"C {pair.c.us_per_step:7.1f} µs  ratio {pair.ratio:.3f} "
                        f"(CPU time {pair.cpu_ratio:.3f}){extra}  "
                        f"{'identical' if pair.identical else 'DIFFERENT'}"
                    )
    results: dict[str, dict] = {}
    for s in scenarios:
        rec = {f: summarize(pairs[s, f]) for f in step_functions}
        soq = step_over_quick(rec)
        if soq is not None:
            rec["step_over_quick"] = soq
        results[s] = rec
    every = [results[s][f] for s in scenarios for f in step_functions]
    meta.update(
        seconds=seconds, repeats=repeats, warmup_seconds=warmup_seconds, seed=seed,
        quick_iterations=quick_iterations, physics_step_s=model.time_step,
        control_step_s=model.control_step, loadavg_end=list(os.getloadavg()),
        wall_s=time.perf_counter() - wall0,
        loop=default_loop(),
        bar={
            "max_step_ratio": MAX_STEP_RATIO,
            "step_functions": list(step_functions),
            "met": bool(every) and max(r["ratio"] for r in every) <= MAX_STEP_RATIO,
            "met_cpu": bool(every) and max(r["ratio_cpu"] for r in every) <= MAX_STEP_RATIO,
            "met_min": bool(every) and max(r["ratio_min"] for r in every) <= MAX_STEP_RATIO,
        },
    )
    return {"scenarios": results, "meta": meta}
