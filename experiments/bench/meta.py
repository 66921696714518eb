"""What a benchmark's JSON records about its host and build: command, commit, versions, CPU,
and the arithmetic it measured (the BLAS kernels and SIMD paths: pinned or native)."""

from __future__ import annotations

import os
import platform
import shlex
import shutil
import subprocess
import sys
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from experiments.bench.c_driver import C_BINARY, compile_command
from experiments.run.runfile.arithmetic import fingerprint

REPO = Path(__file__).resolve().parents[2]  # the checkout (experiments/bench/ is two below)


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
        "arithmetic": fingerprint(),  # lsf/arithmetic.py: what the timings ran on
    }
