"""The arithmetic fingerprint of a process, recorded in every run file (attribute ``arithmetic``,
JSON) at its start, and in every resume (``resumes``) and branch (``branch``): what the CPU is,
what the libraries actually run, and whether lsf pinned it (lsf.arithmetic).

Fields: ``cpu`` (model, machine, avx2, fma, avx512f), ``blas`` (per OpenBLAS library loaded,
``numpy`` and ``scipy``: the core name it runs and its thread count, asked through ctypes, and its
build line with its version), ``numpy_dispatch`` (numpy.lib.introspect.opt_func_info's current
target of the float64 loops of :data:`UFUNCS`), ``versions`` (Python, numpy, scipy, glibc, gcc,
ODE, PyODE), ``pinned`` and ``pinning`` (how, or why not).

:data:`DECIDING` are the fields that decide the bits: the core names and BLAS builds, the
dispatch targets, the versions, the pinning, and avx2 and fma (glibc's libm picks its FMA code
of exp, log, sin, ... by them). The CPU's name does not, nor avx512f (what it changes shows in
the core names and dispatch targets). A run made before lsf recorded this reads "unknown".
"""

from __future__ import annotations

import ctypes
import functools
import json
import platform
import shutil
import subprocess
from collections.abc import Mapping
from importlib import metadata
from pathlib import Path
from typing import Any

from lsf import arithmetic

UNKNOWN = "unknown"
FORMAT = 1
#: The float64 loops the learners use (numpy's dispatch decides their SIMD code).
UFUNCS = ("add", "subtract", "multiply", "divide", "square", "sqrt", "exp", "log", "power",
          "tanh", "maximum", "minimum", "absolute", "argmax")
DECIDING = ("blas", "numpy_dispatch", "versions", "pinned", "cpu.avx2", "cpu.fma")
CORENAME_SYMBOLS = ("scipy_openblas_get_corename64_", "scipy_openblas_get_corename",
                    "openblas_get_corename64_", "openblas_get_corename")
CONFIG_SYMBOLS = ("scipy_openblas_get_config64_", "scipy_openblas_get_config",
                  "openblas_get_config64_", "openblas_get_config")
THREADS_SYMBOLS = ("scipy_openblas_get_num_threads64_", "scipy_openblas_get_num_threads",
                   "openblas_get_num_threads64_", "openblas_get_num_threads")


def _cpu() -> dict[str, Any]:
    """The CPU's model and the flags that matter here."""
    model = UNKNOWN
    try:
        for line in Path(arithmetic.CPUINFO).read_text(errors="replace").splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    flags = arithmetic.cpu_flags()
    return {"model": model, "machine": platform.machine(),
            **{f: f in flags for f in ("avx2", "fma", "avx512f")}}


def _loaded_openblas() -> list[Path]:
    """The OpenBLAS libraries mapped into this process (from /proc/self/maps)."""
    try:
        lines = Path("/proc/self/maps").read_text().splitlines()
    except OSError:
        return []
    paths = {line.split(maxsplit=5)[-1] for line in lines if "openblas" in line.lower()}
    return sorted(Path(p) for p in paths if p.startswith("/") and ".so" in p)


def _ask(lib: ctypes.CDLL, symbols: tuple[str, ...], restype: Any = ctypes.c_char_p) -> str:
    """What the first of ``symbols`` the library has returns, as text."""
    for name in symbols:
        fn = getattr(lib, name, None)
        if fn is not None:
            fn.restype = restype
            fn.argtypes = []
            value = fn()
            return (value or b"").decode(errors="replace").strip() if isinstance(
                value, bytes | None) else str(value)
    return UNKNOWN


def blas() -> dict[str, dict[str, str]]:
    """Per OpenBLAS library loaded (keyed by the package holding it): core name and build."""
    import numpy  # noqa: F401  (numpy's OpenBLAS)
    import scipy.linalg.blas  # noqa: F401  (scipy's: the learners' daxpy)

    out: dict[str, dict[str, str]] = {}
    for path in _loaded_openblas():
        folder = path.parent.name  # numpy.libs, scipy.libs: the wheel that carries it
        owner = folder.removesuffix(".libs") if folder.endswith(".libs") else path.name
        try:
            lib = ctypes.CDLL(str(path))
        except OSError:
            continue
        out[owner] = {"corename": _ask(lib, CORENAME_SYMBOLS),
                      "config": " ".join(_ask(lib, CONFIG_SYMBOLS).split()),
                      "threads": _ask(lib, THREADS_SYMBOLS, ctypes.c_int)}
    return out


def numpy_dispatch() -> dict[str, str]:
    """The SIMD target numpy runs for each float64 loop of UFUNCS ("exp.dd": "X86_V3")."""
    from numpy.lib.introspect import opt_func_info

    info = opt_func_info(func_name=f"^({'|'.join(UFUNCS)})$")
    return {f"{name}.{sig}": str(target.get("current", UNKNOWN))
            for name, sigs in sorted(info.items()) for sig, target in sorted(sigs.items())
            if set(sig) == {"d"}}


def _command(cmd: list[str]) -> str:
    """A command's first output line ("absent" without the command, else "unknown" on failure)."""
    if shutil.which(cmd[0]) is None:
        return "absent"
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=10, check=False)
    except (OSError, subprocess.SubprocessError):
        return UNKNOWN
    lines = res.stdout.strip().splitlines()
    return lines[0] if res.returncode == 0 and lines else UNKNOWN


def _dist(name: str) -> str:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return "absent"


def toolchain_versions() -> dict[str, str]:
    """Python, numpy, scipy, glibc, gcc (the compiled loop), ODE and PyODE."""
    libc, libc_version = platform.libc_ver()
    return {"python": platform.python_version(), "numpy": _dist("numpy"),
            "scipy": _dist("scipy"), "glibc": libc_version if libc == "glibc" else UNKNOWN,
            "gcc": _command(["gcc", "-dumpfullversion"]),
            "ode": _command(["pkg-config", "--modversion", "ode"]), "pyode": _dist("Py3ODE")}


def effective_pinning(libs: dict[str, dict[str, str]], dispatch: dict[str, str]) -> tuple[
        bool, str]:
    """Whether the pinning asked for (lsf.arithmetic) took effect, and how or why not."""
    asked = arithmetic.state()
    if not asked.pinned:
        return False, asked.why
    cores = {k: v["corename"] for k, v in libs.items()}
    if not cores or any(c.lower() != arithmetic.CORETYPE.lower() for c in cores.values()):
        return False, f"asked for {asked.why}, but OpenBLAS runs {cores or 'nothing found'}"
    threads = {k: v.get("threads") for k, v in libs.items()}
    if any(t != "1" for t in threads.values()):
        return False, f"asked for {asked.why}, but OpenBLAS runs {threads} threads"
    wide = sorted(k for k, v in dispatch.items() if any(t in v for t in arithmetic.NPY_DISABLED))
    if wide:
        return False, f"asked for {asked.why}, but numpy dispatches {', '.join(wide)} wider"
    return True, asked.why


@functools.cache
def _fingerprint() -> str:
    """This process's arithmetic as JSON (asked once: it does not change while it runs)."""
    libs, dispatch = blas(), numpy_dispatch()
    pinned, how = effective_pinning(libs, dispatch)
    return json.dumps({"format": FORMAT, "cpu": _cpu(), "blas": libs,
                       "numpy_dispatch": dispatch, "versions": toolchain_versions(),
                       "pinned": pinned, "pinning": how})


def fingerprint() -> dict[str, Any]:
    """This process's arithmetic fingerprint (a fresh copy)."""
    return dict(json.loads(_fingerprint()))


def _field(fp: dict[str, Any], key: str) -> Any:
    for part in key.split("."):
        fp = fp.get(part) if isinstance(fp, dict) else None  # type: ignore[assignment]
    return fp


def _recorded_differ(before: Any, now: Any) -> bool:
    """Whether ``now`` differs from ``before`` in what ``before`` recorded (a key an earlier
    lsf did not record, e.g. OpenBLAS's thread count, is not compared)."""
    if isinstance(before, dict) and isinstance(now, dict):
        return any(_recorded_differ(v, now.get(k)) for k, v in before.items())
    return before != now


def differences(before: Any, now: dict[str, Any]) -> list[str]:
    """The deciding fields that differ (names), [] if none or ``before`` is unknown."""
    if not isinstance(before, dict):
        return []
    return [k for k in DECIDING if _recorded_differ(_field(before, k), _field(now, k))]


def summary(fp: Any) -> str:
    """One line: pinned or not, the BLAS cores, numpy's targets, the CPU."""
    if not isinstance(fp, dict):
        return f"{UNKNOWN} (not recorded: lsf before issue 17)"
    cores = "/".join(f"{k} {v.get('corename', '?')}" for k, v in sorted(fp.get("blas", {}).items()))
    targets = sorted(set(fp.get("numpy_dispatch", {}).values()))
    cpu = fp.get("cpu", {})
    flags = " ".join(f for f in ("avx2", "fma", "avx512f") if cpu.get(f))
    how = "pinned" if fp.get("pinned") else f"not pinned ({fp.get('pinning', '?')})"
    return (f"{how}; OpenBLAS {cores or 'none found'}; numpy {', '.join(targets) or '?'}; "
            f"{cpu.get('model', '?')} ({flags or 'no avx2/fma'})")


def parse(raw: Any) -> Any:
    """A recorded fingerprint (JSON text or dict), or "unknown"."""
    if isinstance(raw, bytes):
        raw = raw.decode(errors="replace")
    if isinstance(raw, str):
        try:
            raw = json.loads(raw)
        except ValueError:
            return UNKNOWN
    return raw if isinstance(raw, dict) else UNKNOWN


def spans(attrs: Any) -> list[tuple[int, Any]]:
    """(first episode, fingerprint) of the start and of each resume of a run file's attrs."""
    out = [(0, parse(attrs.get("arithmetic")))]
    branch = parse(attrs.get("branch"))
    if isinstance(branch, dict) and "source_arithmetic" in branch:
        out = [(0, parse(branch["source_arithmetic"])),
               (int(branch.get("from_episode", 0)), out[0][1])]
    try:
        resumes = json.loads(attrs.get("resumes") or "[]")
    except (TypeError, ValueError):
        resumes = []
    for r in resumes if isinstance(resumes, list) else []:
        if isinstance(r, dict):
            out.append((int(r.get("episode", 0)), parse(r.get("arithmetic"))))
    return out


def computed(meta: Mapping[str, Any], episode: int) -> Any:
    """The fingerprint that computed ``episode`` of the run whose checkpoint meta is ``meta``."""
    fp = parse(meta.get("arithmetic"))
    branch = meta.get("branch")
    if isinstance(branch, dict) and episode < int(branch.get("from_episode", 0)):
        fp = parse(branch.get("source_arithmetic"))
    for r in meta.get("resumes") or []:
        if isinstance(r, dict) and int(r.get("episode", 0)) <= episode:
            fp = parse(r.get("arithmetic"))
    return fp


def continuation_notice(before: Any, what: str) -> str:
    """The one line a resume or branch prints when this process's deciding fields differ from
    ``before`` ('' otherwise, and for an unknown ``before``)."""
    diffs = differences(before, fingerprint())
    if not diffs:
        return ""
    return (f"{what}: this machine's arithmetic differs from the first machine's "
            f"({', '.join(diffs)}): the continuation will not be bit-identical to what the "
            "first machine computed")


def _same(a: Any, b: Any) -> bool:
    """Whether two recorded fingerprints compute the same bits (or are both unknown)."""
    return a == b or (isinstance(a, dict) and isinstance(b, dict) and not differences(a, b))


def span_lines(attrs: Any) -> list[str]:
    """`lsf show`'s lines: the fingerprints a run spans, from the episode each took over (one
    line if it spans one; a resume on the same arithmetic is no new span)."""
    merged: list[tuple[int, Any]] = []
    for episode, fp in spans(attrs):
        if not merged or not _same(merged[-1][1], fp):
            merged.append((episode, fp))
    if len(merged) == 1:
        return [summary(merged[0][1])]
    first = merged[0][1]
    lines = []
    for episode, fp in merged:
        diffs = differences(first, fp) if fp is not first else []
        note = f" ({', '.join(diffs)} differ from the first)" if diffs else ""
        lines.append(f"from episode {episode}: {summary(fp)}{note}")
    return lines
