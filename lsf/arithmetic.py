"""The arithmetic of a process, fixed before numpy loads: one BLAS thread, and by default the
same BLAS kernels and numpy SIMD paths on every x86-64 machine with AVX2 and FMA (issue 17).

numpy's and scipy's OpenBLAS (two libraries, DYNAMIC_ARCH) pick their kernels by CPU, and numpy
dispatches float64 ``exp``/``log`` and others to AVX-512 code where it can: a dot product summed
in another order changes the last bit, and an episode turns that into another trajectory. So,
before numpy loads (stdlib only here), :func:`set_up` sets

- one thread: ``OPENBLAS_NUM_THREADS``, ``OMP_NUM_THREADS``, ``MKL_NUM_THREADS`` = 1 (unless set);
- :data:`PINNED`: ``OPENBLAS_CORETYPE=Haswell`` (reaches both OpenBLAS libraries) and
  ``NPY_DISABLE_CPU_FEATURES`` with numpy 2.4's AVX-512 targets, on x86-64 CPUs whose
  ``/proc/cpuinfo`` shows avx2 and fma (OpenBLAS does not check a forced core type: a kernel
  the CPU lacks crashes).

The process is left unpinned, and says so once (:func:`notice_once`), with
``LSF_ARITHMETIC=native``, when the CPU lacks avx2/fma, when the environment set one of those
variables (or ``OPENBLAS_NUM_THREADS``) to another value (kept: some machines set
``OPENBLAS_CORETYPE`` on purpose) or set ``NPY_ENABLE_CPU_FEATURES`` (numpy refuses both), and
when numpy was loaded first (too late).
The CLI, the pool's workers, Ray's tasks (:func:`worker_env`), ``lsf.envs`` and the tests call
:func:`set_up`; what took effect is read back into each run file
(experiments.run.runfile.arithmetic).
"""

from __future__ import annotations

import os
import platform
import sys
from collections.abc import MutableMapping
from dataclasses import dataclass

#: One BLAS thread per process (a threaded OpenBLAS spins against the physics on a loaded
#: machine: a daxpy of 10^4 values measured 35x slower); runs go parallel by process.
THREADS = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
BLAS_THREADS = "OPENBLAS_NUM_THREADS"
CORETYPE = "Haswell"  # OpenBLAS's AVX2+FMA kernels
#: numpy 2.4's dispatch targets above AVX2 (other names only raise a hidden ImportWarning).
NPY_DISABLED = ("X86_V4", "AVX512_ICL", "AVX512_SPR")
PINNED = {"OPENBLAS_CORETYPE": CORETYPE, "NPY_DISABLE_CPU_FEATURES": " ".join(NPY_DISABLED)}
NPY_ENABLE = "NPY_ENABLE_CPU_FEATURES"
SWITCH = "LSF_ARITHMETIC"  # "native": leave the arithmetic unpinned
SWITCH_VALUES = ("", "pinned", "native")
NEEDED_FLAGS = ("avx2", "fma")
CPUINFO = "/proc/cpuinfo"


@dataclass(frozen=True)
class Pinning:
    """Whether this process's arithmetic is pinned, and one line saying how or why not."""

    pinned: bool
    why: str
    bad_switch: bool = False  # LSF_ARITHMETIC holds a value it does not know


_state: Pinning | None = None
_said = False


def cpu_flags(cpuinfo: str = CPUINFO) -> frozenset[str]:
    """The first CPU's flags in ``/proc/cpuinfo`` (empty if it cannot be read)."""
    try:
        with open(cpuinfo, encoding="utf-8", errors="replace") as fh:
            for line in fh:
                if line.startswith("flags"):
                    return frozenset(line.split(":", 1)[1].split())
    except OSError:
        pass
    return frozenset()


def missing_features(cpuinfo: str = CPUINFO) -> list[str]:
    """What this machine lacks for the pinned kernels ([] if nothing)."""
    if platform.machine() not in ("x86_64", "AMD64"):
        return [f"x86-64 (it is {platform.machine() or 'unknown'})"]
    flags = cpu_flags(cpuinfo)
    return [f for f in NEEDED_FLAGS if f not in flags]


def decide(env: MutableMapping[str, str], numpy_loaded: bool,
           cpuinfo: str = CPUINFO) -> Pinning:
    """Pin ``env`` if this machine and environment allow it; the outcome."""
    mode = env.get(SWITCH, "")
    if mode not in SWITCH_VALUES:
        return Pinning(False, f"{SWITCH}={mode!r} is not a known value: unset it (pinned) or "
                              f"set it to native (unpinned)", bad_switch=True)
    if mode == "native":
        return Pinning(False, f"{SWITCH}=native")
    missing = missing_features(cpuinfo)
    if missing:
        return Pinning(False, f"this CPU lacks {' and '.join(missing)}")
    kept = [f"{k}={env[k]}" for k in (*PINNED, NPY_ENABLE)
            if k in env and env[k] != PINNED.get(k)]
    if env.get(BLAS_THREADS, "1") != "1":  # OpenBLAS reads it before OMP_NUM_THREADS
        kept.append(f"{BLAS_THREADS}={env[BLAS_THREADS]}")
    if kept:
        return Pinning(False, f"the environment set {', '.join(kept)} (kept)")
    if all(env.get(k) == v for k, v in PINNED.items()):
        return Pinning(True, pinned_line())
    if numpy_loaded:
        return Pinning(False, "numpy was loaded before lsf could pin its arithmetic: import "
                              "lsf.arithmetic, lsf.envs or lsf_cli first")
    env.update(PINNED)
    return Pinning(True, pinned_line())


def pinned_line() -> str:
    """The pinning variables as one line."""
    return " ".join(f"{k}={v}" for k, v in PINNED.items())


def set_up() -> Pinning:
    """One BLAS thread, and the pinning where possible (decided once per process)."""
    global _state
    for var, value in THREADS.items():
        os.environ.setdefault(var, value)
    if _state is None:
        _state = decide(os.environ, "numpy" in sys.modules)
    return _state


def state() -> Pinning:
    """This process's pinning (set_up, if nothing called it yet)."""
    return _state if _state is not None else set_up()


def unpinned_notice(why: str) -> str:
    """What an unpinned process says once."""
    return (f"arithmetic not pinned ({why}): results are portable only to machines like this "
            "one (same BLAS kernels, SIMD paths and libraries)")


def notice_once() -> str:
    """The unpinned notice the first time it is asked for in this process, else ''."""
    global _said
    s = state()
    if s.pinned or _said:
        return ""
    _said = True
    return unpinned_notice(s.why)


def worker_env() -> dict[str, str]:
    """What a worker process or Ray task gets before its numpy loads: this process's thread
    counts (one, unless the environment said otherwise) and pinning variables."""
    state()
    passed = (*THREADS, *PINNED, NPY_ENABLE, SWITCH)
    return {k: os.environ[k] for k in passed if k in os.environ}
