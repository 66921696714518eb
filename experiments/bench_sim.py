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
import json
import os
import platform
import shlex
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from robot.kinematics import forward_kinematics, rot_to_quat
from robot.model import HUMANOID, Model, export_text
from robot.sim import SimConfig, Simulator

REPO = Path(__file__).resolve().parents[1]
C_SOURCE = REPO / "bench" / "sim_c.c"
C_BINARY = REPO / "bench" / "build" / "sim_c"
CFLAGS = ("-O2", "-ffp-contract=off")
DEFAULT_OUT = REPO / "bench" / "results" / "sim.json"

SCENARIOS = ("lying", "flailing", "crawling")
STEP_FUNCTIONS = ("step", "quick")
#: The bar: the simulator (compiled loop) / C, on every scenario and both step functions.
MAX_STEP_RATIO = 1.10

FLAIL_PERIOD = 0.1  # s between random targets
FLAIL_SHRINK = 0.2  # targets uniform within the joint limits shrunk by 20 %
FLAIL_UNLIMITED = 1.0  # rad: range of the unlimited ankles
CRAWL_HOLD = (0.25, 0.5)  # s per posture, uniform

# Two hand-made crawling-like postures: changes from the lying pose, {joint index: angle}.
# "tuck": arms pulled back under the shoulders, knees drawn up under the belly;
# "reach": arms stretched forward, legs stretched back.
CRAWL_TUCK = {1: 1.4, 4: 1.4, 3: 1.0, 6: 1.0, 8: 1.2, 13: 1.2, 9: -2.0, 14: -2.0, 10: 0.8, 15: 0.8}
CRAWL_REACH = {
    1: 2.8, 4: 2.8, 3: 0.1, 6: 0.1, 8: -0.3, 13: -0.3, 9: -0.2, 14: -0.2, 10: 0.1, 15: 0.1,
}


class BenchError(RuntimeError):
    """The benchmark cannot run (compiler, C driver); one line naming the problem."""


# ----------------------------------------------------------------------------- scenarios
def _lying_q(model: Model) -> np.ndarray:
    return np.array(model.pose("lying").q, dtype=float)


def cubic(q0: np.ndarray, q_trg: np.ndarray, n: int) -> np.ndarray:
    """(n, d) samples of q_trg + (q0 - q_trg)(1 - t/T)^3 at t = 0, T/n, ..., (n-1)T/n."""
    s = (1.0 - np.arange(n) / n) ** 3
    return q_trg[None, :] + (q0 - q_trg)[None, :] * s[:, None]


def _segments(
    q0: np.ndarray, goals: Sequence[np.ndarray], lengths: Sequence[int], n: int
) -> np.ndarray:
    """Cubic transitions from q0 through ``goals``, ``lengths`` control steps each; n rows."""
    rows, q = [], q0
    for goal, k in zip(goals, lengths, strict=True):
        rows.append(cubic(q, goal, k))
        q = goal
    return np.concatenate(rows)[:n]


def flail_range(model: Model) -> tuple[np.ndarray, np.ndarray]:
    """Per joint (lo, hi) of the random flailing targets."""
    lo, hi = [], []
    for j in model.joints:
        if j.lo is None:
            lo.append(-FLAIL_UNLIMITED)
            hi.append(FLAIL_UNLIMITED)
        else:
            margin = 0.5 * FLAIL_SHRINK * (j.hi - j.lo)
            lo.append(j.lo + margin)
            hi.append(j.hi - margin)
    return np.array(lo), np.array(hi)


def lying_targets(n_control: int, seed: int, model: Model = HUMANOID) -> np.ndarray:
    """PD holds the lying pose."""
    del seed
    return np.tile(_lying_q(model), (n_control, 1))


def flailing_targets(n_control: int, seed: int, model: Model = HUMANOID) -> np.ndarray:
    """From the lying pose, a new uniform random target every 0.1 s, reached by a cubic."""
    rng = np.random.default_rng(seed)
    k = round(FLAIL_PERIOD / model.control_step)
    n_seg = -(-n_control // k)
    lo, hi = flail_range(model)
    goals = [rng.uniform(lo, hi) for _ in range(n_seg)]
    return _segments(_lying_q(model), goals, [k] * n_seg, n_control)


def crawl_postures(model: Model = HUMANOID) -> tuple[np.ndarray, np.ndarray]:
    tuck, reach = _lying_q(model), _lying_q(model)
    for i, v in CRAWL_TUCK.items():
        tuck[i] = v
    for i, v in CRAWL_REACH.items():
        reach[i] = v
    return tuck, reach


def crawling_targets(n_control: int, seed: int, model: Model = HUMANOID) -> np.ndarray:
    """From the lying pose, tuck and reach alternately, each held 0.25-0.5 s, cubic transitions."""
    rng = np.random.default_rng(seed)
    postures = crawl_postures(model)
    goals, lengths, total = [], [], 0
    while total < n_control:
        k = max(1, round(rng.uniform(*CRAWL_HOLD) / model.control_step))
        goals.append(postures[len(goals) % 2])
        lengths.append(k)
        total += k
    return _segments(_lying_q(model), goals, lengths, n_control)


GENERATORS: dict[str, Callable[[int, int, Model], np.ndarray]] = {
    "lying": lying_targets,
    "flailing": flailing_targets,
    "crawling": crawling_targets,
}


def scenario_targets(name: str, n_control: int, seed: int, model: Model = HUMANOID) -> np.ndarray:
    """(n_control, 17) float64 PD targets of scenario ``name``."""
    if name not in GENERATORS:
        raise ValueError(f"unknown scenario {name!r}; use one of: {', '.join(SCENARIOS)}")
    return np.ascontiguousarray(GENERATORS[name](n_control, seed, model), dtype=np.float64)


# ----------------------------------------------------------------------------- runs
@dataclass(frozen=True)
class RunResult:
    us_per_step: float  # wall clock
    cpu_us_per_step: float  # this thread's CPU time: unaffected by waiting for a core
    contacts_per_step: float  # over the timed steps
    steps: int  # timed physics steps
    contacts: int  # contact points over all steps, warm-up included
    state: list[list[float]]  # per body: position (3), quaternion (4), lin. vel (3), ang. vel (3)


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


def pose_text(model: Model = HUMANOID) -> str:
    """Per pose, every link's world position and quaternion exactly as Simulator.reset sets them."""
    out = []
    for pose in model.poses:
        out.append(f"pose {pose.name} {len(model.links)}")
        for p, r in forward_kinematics(model, pose):
            vals = [float(c) for c in p] + list(rot_to_quat(r))
            out.append(" ".join(map(repr, vals)))
    return "\n".join(out) + "\n"


@dataclass(frozen=True)
class Inputs:
    """The files the C driver reads."""

    model_txt: Path
    poses_txt: Path
    targets: dict[str, Path]


def write_inputs(
    directory: Path, scenarios: dict[str, np.ndarray], model: Model = HUMANOID
) -> Inputs:
    model_txt, poses_txt = directory / "model.txt", directory / "poses.txt"
    model_txt.write_text(export_text(model))
    poses_txt.write_text(pose_text(model))
    paths = {}
    for name, targets in scenarios.items():
        paths[name] = directory / f"{name}.f64"
        targets.astype(np.float64).tofile(paths[name])
    return Inputs(model_txt, poses_txt, paths)


def c_command(
    binary: Path, inputs: Inputs, scenario: str, step_function: str, warmup: int,
    quick_iterations: int = 20, pose: str = "lying", model: Model = HUMANOID,
) -> list[str]:
    return [
        str(binary), str(inputs.model_txt), str(inputs.poses_txt), str(inputs.targets[scenario]),
        pose, step_function, str(quick_iterations), str(warmup), str(model.steps_per_control),
    ]


def run_c(command: list[str]) -> RunResult:
    proc = subprocess.run(command, capture_output=True, text=True)
    if proc.returncode != 0:
        detail = (proc.stderr.strip().splitlines() or [f"exit code {proc.returncode}"])[-1]
        raise BenchError(f"C driver failed: {detail}")
    out = json.loads(proc.stdout)
    state = [b["pos"] + b["quat"] + b["vel"] + b["avel"] for b in out["bodies"]]
    return RunResult(
        out["us_per_step"], out["cpu_us_per_step"], out["contacts_per_step"], out["steps"],
        out["contacts"], state,
    )


# ----------------------------------------------------------------------------- compiling
def _pkg_config(flag: str) -> list[str] | None:
    if shutil.which("pkg-config") is None:
        return None
    proc = subprocess.run(["pkg-config", flag, "ode"], capture_output=True, text=True)
    return shlex.split(proc.stdout) if proc.returncode == 0 else None


def compile_command(output: Path, source: Path = C_SOURCE) -> list[str]:
    cflags = _pkg_config("--cflags") or []
    libs = _pkg_config("--libs") or ["-lode"]
    return ["gcc", *CFLAGS, *cflags, str(source), "-o", str(output), *libs, "-lm"]


def compile_c(binary: Path = C_BINARY, source: Path = C_SOURCE, force: bool = False) -> Path:
    """Compile the C driver if missing or older than its source; return the binary's path."""
    if not force and binary.exists() and binary.stat().st_mtime >= source.stat().st_mtime:
        return binary
    if shutil.which("gcc") is None:
        raise BenchError("gcc not found; install it (make system) to build bench/sim_c.c")
    binary.parent.mkdir(parents=True, exist_ok=True)
    tmp = binary.with_name(f".{binary.name}.{os.getpid()}")
    proc = subprocess.run(compile_command(tmp, source), capture_output=True, text=True)
    if proc.returncode != 0:
        first = (proc.stderr.strip().splitlines() or ["unknown error"])[0]
        raise BenchError(f"cannot compile {source.name} (is libode-dev installed?): {first}")
    os.replace(tmp, binary)  # atomic: concurrent runs never see a half-written binary
    return binary


# ----------------------------------------------------------------------------- benchmark
def _cmd_output(cmd: list[str]) -> str | None:
    if shutil.which(cmd[0]) is None:
        return None
    env = {**os.environ, "GIT_OPTIONAL_LOCKS": "0"}  # read-only: no index refresh
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, env=env)
    return proc.stdout.strip() if proc.returncode == 0 else None


def _cpu_model() -> str | None:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None


def metadata(command: str | None) -> dict:
    gcc = _cmd_output(["gcc", "--version"])
    status = _cmd_output(["git", "status", "--porcelain", "--untracked-files=no"])
    return {
        "command": command if command is not None else shlex.join(sys.argv),
        "date": datetime.now(UTC).isoformat(timespec="seconds"),
        "git_commit": _cmd_output(["git", "rev-parse", "HEAD"]),
        "git_dirty": None if status is None else bool(status),
        "ode_version": _cmd_output(["pkg-config", "--modversion", "ode"]),
        "pyode_version": _cmd_output(["dpkg-query", "-W", "-f=${Version}", "python3-pyode"]),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "gcc": gcc.splitlines()[0] if gcc else None,
        "c_compile": shlex.join(compile_command(C_BINARY)),
        "nproc": os.cpu_count(),
        "cpu_affinity": len(os.sched_getaffinity(0)),
        "cpu_model": _cpu_model(),
        "machine": platform.machine(),
        "loadavg_start": list(os.getloadavg()),
    }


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
    loops = [p for p in pairs if p.python_loop is not None]
    if loops:
        out.update(
            python_loop_us=med(p.python_loop.us_per_step for p in loops),
            python_loop_ratio=med(p.python_loop.us_per_step / p.c.us_per_step for p in loops),
            python_loop_cpu_us=med(p.python_loop.cpu_us_per_step for p in loops),
            python_loop_ratio_cpu=med(p.python_loop.cpu_us_per_step / p.c.cpu_us_per_step
                                      for p in loops),
            python_loop_ratio_min=(min(p.python_loop.us_per_step for p in loops)
                                   / min(p.c.us_per_step for p in loops)),
        )
        for rec, p in zip(out["pairs"], pairs, strict=True):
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
