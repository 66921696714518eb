"""The pure-C driver of the simulator benchmark (bench/sim_c.c): its inputs, compiling, running.

The driver reads the same model text (:func:`robot.model.export_text`), the same link poses
(:func:`robot.kinematics.forward_kinematics`) and the same targets as the Python simulator, and
runs the same per-physics-step order (experiments/bench/sim.py compares the two).
"""

from __future__ import annotations

import json
import shlex
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robot.cloop import compile_atomically
from robot.kinematics import forward_kinematics, rot_to_quat
from robot.model import HUMANOID, Model, export_text

REPO = Path(__file__).resolve().parents[2]  # the checkout (experiments/bench/ is two below)
C_SOURCE = REPO / "bench" / "sim_c.c"
C_BINARY = REPO / "bench" / "build" / "sim_c"
CFLAGS = ("-O2", "-ffp-contract=off")


class BenchError(RuntimeError):
    """The benchmark cannot run (compiler, C driver); one line naming the problem."""


@dataclass(frozen=True)
class RunResult:
    us_per_step: float  # wall clock
    cpu_us_per_step: float  # this thread's CPU time: unaffected by waiting for a core
    contacts_per_step: float  # over the timed steps
    steps: int  # timed physics steps
    contacts: int  # contact points over all steps, warm-up included
    state: list[list[float]]  # per body: position (3), quaternion (4), lin. vel (3), ang. vel (3)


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
    return compile_atomically(lambda tmp: compile_command(tmp, source), source, binary,
                              BenchError)
