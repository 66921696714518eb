"""The compiled physics loop (robot/cloop.c): building, loading and calling it through ctypes.

``make setup`` compiles ``robot/cloop.c`` into ``robot/build/libcloop.so``; :func:`library`
loads it (compiling it first if it is missing or older than its source) and returns None, after
a one-line warning, where it cannot be built or loaded: the simulator then runs the Python
loop, which gives the same results bit for bit (tests/test_cloop.py).
"""

from __future__ import annotations

import ctypes
import os
import shlex
import shutil
import subprocess
import sys
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

ROBOT = Path(__file__).resolve().parent
SOURCE = ROBOT / "cloop.c"
LIBRARY = ROBOT / "build" / "libcloop.so"
#: No fused multiply-add: the Python expressions have none, and results must be bit-identical.
CFLAGS = ("-O2", "-ffp-contract=off", "-fPIC", "-shared", "-std=c11", "-Wall")

#: Per-step reward kinds of the C loop: tasks/crawl.py ("cr2", "cr"), tasks/turn.py ("tn2").
REWARD_KINDS = {"none": 0, "cr2": 1, "cr": 2, "tn2": 3}
#: lsf_loop_run's return codes.
OK, NOT_FINITE, JOINT_RATE, BASE_SPEED = 0, 1, 2, 3
#: Profile slots filled by lsf_loop_run when given a timers array (thread CPU seconds).
PROFILE_SLOTS = ("collide", "pd", "world_step", "empty", "reward")
#: CPython 3.10-3.11 and 3.12+ compute math.hypot differently; the C loop copies the running one.
HYPOT_311 = int(sys.version_info < (3, 12))

_P = ctypes.c_void_p
_SIGNATURES = {
    "lsf_loop_new": (_P, [_P, _P, _P, ctypes.c_int, _P, _P, ctypes.c_int, _P, _P]),
    "lsf_loop_free": (None, [_P]),
    "lsf_loop_contacts": (ctypes.c_long, [_P]),
    "lsf_loop_angles": (None, [_P, _P]),
    "lsf_loop_run": (ctypes.c_int, [_P, _P, ctypes.c_int, ctypes.c_int, ctypes.c_double,
                                    _P, _P, _P, _P, _P, ctypes.c_int, _P]),
    "lsf_loop_run_rows": (ctypes.c_int, [_P, _P, ctypes.c_int, ctypes.c_int, ctypes.c_int,
                                         ctypes.c_double, _P, _P, _P, _P, _P, ctypes.c_int, _P,
                                         _P]),
    "lsf_py_hypot": (ctypes.c_double, [ctypes.c_double, ctypes.c_double, ctypes.c_int]),
    "lsf_contact_filter": (None, [_P, _P, _P, ctypes.c_long, ctypes.c_int, _P, ctypes.c_double,
                                  _P, _P]),
}


class CLoopError(RuntimeError):
    """The compiled loop cannot be built or loaded; one line naming the problem."""


def _pkg_config(flag: str) -> list[str]:
    if shutil.which("pkg-config") is None:
        return []
    proc = subprocess.run(["pkg-config", flag, "ode"], capture_output=True, text=True)
    return shlex.split(proc.stdout) if proc.returncode == 0 else []


def compile_command(output: Path = LIBRARY, source: Path = SOURCE) -> list[str]:
    libs = _pkg_config("--libs") or ["-lode"]
    return ["gcc", *CFLAGS, *_pkg_config("--cflags"), str(source), "-o", str(output), *libs, "-lm"]


def build(output: Path = LIBRARY, source: Path = SOURCE, force: bool = False) -> Path:
    """Compile the library if missing or older than its source or this loader (which holds
    its signatures), atomically; return its path."""
    newest = max(source.stat().st_mtime, Path(__file__).stat().st_mtime)
    if not force and output.exists() and output.stat().st_mtime >= newest:
        return output
    return compile_atomically(lambda tmp: compile_command(tmp, source), source, output,
                              CLoopError)


def compile_atomically(command: Callable[[Path], list[str]], source: Path, output: Path,
                       error: type[Exception]) -> Path:
    """Run gcc's ``command(tmp)`` and move ``tmp`` onto ``output`` atomically, so that
    concurrent builds never see a half-written file; ``error`` (one line) if it fails."""
    if shutil.which("gcc") is None:
        raise error(f"gcc not found; install it (make system) to build {source.name}")
    output.parent.mkdir(parents=True, exist_ok=True)
    tmp = output.with_name(f".{output.name}.{os.getpid()}")
    proc = subprocess.run(command(tmp), capture_output=True, text=True)
    if proc.returncode != 0:
        tmp.unlink(missing_ok=True)
        first = (proc.stderr.strip().splitlines() or ["unknown error"])[0]
        raise error(f"cannot compile {source.name} (is libode-dev installed?): {first}")
    os.replace(tmp, output)
    return output


def load(path: Path) -> ctypes.CDLL:
    lib = ctypes.CDLL(str(path))
    for name, (restype, argtypes) in _SIGNATURES.items():
        fn = getattr(lib, name)
        fn.restype, fn.argtypes = restype, argtypes
    return lib


_CACHE: dict[str, ctypes.CDLL | None] = {}


def library() -> ctypes.CDLL | None:
    """The loaded library, built if needed; None (warned once per process) if impossible."""
    if "lib" not in _CACHE:
        try:
            _CACHE["lib"] = load(build())
        except (CLoopError, OSError) as e:
            # one line (no source line): "robot/cloop.c:0: RuntimeWarning: ..."
            warnings.warn_explicit(
                f"compiled physics loop unavailable, using the Python loop: {e}",
                RuntimeWarning, "robot/cloop.c", 0)
            _CACHE["lib"] = None
    return _CACHE["lib"]


class Loop:
    """One world's compiled loop. Holds no Python reference to PyODE objects, only their ids:
    the caller keeps the world alive while it runs the loop (Simulator does)."""

    def __init__(self, lib: ctypes.CDLL, space_id: int, floor_id: int, geom_ids: list[int],
                 joints: list[tuple[int, int]], params: list[float], ints: list[int]) -> None:
        self._lib = lib
        self._keep = (
            (ctypes.c_void_p * len(geom_ids))(*geom_ids),
            (ctypes.c_int * len(joints))(*(p for p, _ in joints)),
            (ctypes.c_int * len(joints))(*(c for _, c in joints)),
            (ctypes.c_double * len(params))(*params),
            (ctypes.c_int * len(ints))(*ints),
        )
        geoms, parents, children, dparams, iparams = self._keep
        self._ptr = lib.lsf_loop_new(space_id, floor_id, geoms, len(geom_ids), parents,
                                     children, len(joints), dparams, iparams)
        if not self._ptr:
            raise CLoopError("lsf_loop_new failed: a link has no body or a joint no hinge")
        self.n_joints = len(joints)
        self.target = np.zeros(self.n_joints)
        self.taus = np.zeros(self.n_joints)
        self.scalars = np.zeros(4)  # acc, ode seconds, worst joint rate, base speed
        self._rows_done = np.zeros(1, dtype=np.intc)
        self._addr = (self.target.ctypes.data, self.taus.ctypes.data, self.scalars.ctypes.data)
        self._run = lib.lsf_loop_run
        self._run_rows = lib.lsf_loop_run_rows

    def run(self, target: Sequence[float] | np.ndarray, n_steps: int, kind: int, k: float,
            acc: float, touch: np.ndarray, offset: int,
            timers: np.ndarray | None, all_phases: bool = True) -> tuple[int, float, float]:
        """n_steps physics steps; masks written to touch[offset:offset + n_steps]; ``timers``
        (PROFILE_SLOTS) get every phase's CPU seconds, or only the world step's. Returns
        (code, the new reward sum, wall seconds inside the world step)."""
        self.target[:] = target
        s = self.scalars
        s[0], s[1] = acc, 0.0
        t_addr, tau_addr, s_addr = self._addr
        timers_addr = None if timers is None else timers.ctypes.data
        code = self._run(self._ptr, t_addr, n_steps, kind, k, s_addr, tau_addr,
                         touch.ctypes.data + 8 * offset, s_addr + 8, timers_addr,
                         int(all_phases), s_addr + 16)
        return code, float(s[0]), float(s[1])

    def run_rows(self, targets: np.ndarray, n_steps: int, kind: int, k: float, acc: float,
                 touch: np.ndarray, offset: int, timers: np.ndarray | None,
                 all_phases: bool = True) -> tuple[int, float, float, int]:
        """:meth:`run` on each row of ``targets`` (C-contiguous float64, (rows, n_joints)) in
        turn, in one call, stopping after the first row that does not return OK. Masks go to
        touch[offset:offset + rows_done * n_steps]. Returns (code, the new reward sum, wall
        seconds inside the world step, rows_done)."""
        assert targets.dtype == np.float64 and targets.flags.c_contiguous
        assert targets.ndim == 2 and targets.shape[1] == self.n_joints
        s = self.scalars
        s[0], s[1] = acc, 0.0
        _, tau_addr, s_addr = self._addr
        timers_addr = None if timers is None else timers.ctypes.data
        code = self._run_rows(self._ptr, targets.ctypes.data, targets.shape[0], n_steps, kind,
                              k, s_addr, tau_addr, touch.ctypes.data + 8 * offset, s_addr + 8,
                              timers_addr, int(all_phases), s_addr + 16,
                              self._rows_done.ctypes.data)
        return code, float(s[0]), float(s[1]), int(self._rows_done[0])

    def contact_filter(self, b: np.ndarray, a: np.ndarray, masks: np.ndarray, zi: np.ndarray,
                       threshold: float, level: np.ndarray, touched: np.ndarray) -> np.ndarray:
        """scipy.signal.lfilter(b, a, bits, axis=0, zi=zi) on each link's floor-touch bits of
        ``masks`` (b, a divided by a[0]); ``zi`` (2, n_links) updated in place, ``touched``
        (bool, n_links) or-ed with "an output exceeded threshold"; returns the last outputs
        (``level`` where there are no masks)."""
        n_links = len(level)
        out = np.array(level, dtype=np.float64)
        b, a = np.ascontiguousarray(b, np.float64), np.ascontiguousarray(a, np.float64)
        masks = np.ascontiguousarray(masks, np.int64)
        assert zi.shape == (2, n_links) and zi.dtype == np.float64 and zi.flags.c_contiguous
        assert touched.dtype == np.bool_ and touched.shape == (n_links,)
        self._lib.lsf_contact_filter(b.ctypes.data, a.ctypes.data, masks.ctypes.data,
                                     len(masks), n_links, zi.ctypes.data, threshold,
                                     out.ctypes.data, touched.view(np.uint8).ctypes.data)
        return out

    @property
    def contacts(self) -> int:
        return int(self._lib.lsf_loop_contacts(self._ptr))

    def angles(self) -> np.ndarray:
        out = np.zeros(self.n_joints)
        self._lib.lsf_loop_angles(self._ptr, out.ctypes.data)
        return out

    def close(self) -> None:
        if self._ptr:
            self._lib.lsf_loop_free(self._ptr)
            self._ptr = None

    def __del__(self) -> None:
        self.close()

