"""The pinned arithmetic (lsf/arithmetic.py) and its fingerprint in run files
(experiments/run/runfile/arithmetic.py): the same bits as the shared reference machine's, a
fingerprint that reads what the libraries run, and the line a resume on other arithmetic prints.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import h5py
import pytest
from click.testing import CliRunner

from experiments.run import checkpoint
from experiments.run.digest import digests
from experiments.run.runfile import read_table
from experiments.run.runfile.arithmetic import UNKNOWN, fingerprint, span_lines
from lsf import arithmetic
from lsf_cli.main import cli

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT / "tests" / "data" / "portable-arithmetic.json"
LSF = str(Path(sys.executable).with_name("lsf"))
EPISODES = 12  # of the reference's 20: the runs part ways by episode 6 (step) and 9 (quick)
STEP_FUNCTIONS = ("step", "quick")
#: What the environment may set about the arithmetic: cleared to see lsf pin it by itself.
ARITHMETIC_VARS = (*arithmetic.PINNED, arithmetic.NPY_ENABLE, arithmetic.SWITCH)
FINGERPRINT = ("import json, sys; {first}"
               "from experiments.run.runfile.arithmetic import fingerprint; "
               "print(json.dumps(fingerprint()))")


def clean_env(**extra: str) -> dict[str, str]:
    """This process's environment without the arithmetic variables, plus ``extra``."""
    env = {k: v for k, v in os.environ.items() if k not in ARITHMETIC_VARS}
    return {**env, **extra}


def can_pin() -> str:
    """Why this machine cannot pin ('' if it can)."""
    missing = arithmetic.missing_features()
    return f"this machine lacks {' and '.join(missing)}" if missing else ""


# ----------------------------------------------------------------------------- the decision
def cpuinfo(tmp_path: Path, flags: str) -> str:
    path = tmp_path / "cpuinfo"
    path.write_text(f"processor\t: 0\nmodel name\t: Test CPU\nflags\t\t: {flags}\n")
    return str(path)


@pytest.fixture
def x86(tmp_path: Path) -> str:
    if reason := arithmetic.missing_features(cpuinfo(tmp_path, "sse2 avx2 fma")):
        pytest.skip(f"not an x86-64 machine: {reason}")
    return cpuinfo(tmp_path, "fpu sse2 avx avx2 fma bmi2")


def test_a_clean_environment_is_pinned(x86: str) -> None:
    env: dict[str, str] = {}
    got = arithmetic.decide(env, numpy_loaded=False, cpuinfo=x86)
    assert got.pinned and env == arithmetic.PINNED
    assert env["NPY_DISABLE_CPU_FEATURES"] == "X86_V4 AVX512_ICL AVX512_SPR"


@pytest.mark.parametrize("env, numpy_loaded, why", [
    ({"LSF_ARITHMETIC": "native"}, False, "LSF_ARITHMETIC=native"),
    ({"OPENBLAS_CORETYPE": "SkylakeX"}, False, "OPENBLAS_CORETYPE=SkylakeX (kept)"),
    ({"NPY_ENABLE_CPU_FEATURES": "X86_V3"}, False, "NPY_ENABLE_CPU_FEATURES=X86_V3 (kept)"),
    ({"OPENBLAS_NUM_THREADS": "2"}, False, "OPENBLAS_NUM_THREADS=2 (kept)"),
    ({}, True, "numpy was loaded before"),
])
def test_what_leaves_it_unpinned_is_kept_and_named(x86: str, env: dict[str, str],
                                                   numpy_loaded: bool, why: str) -> None:
    before = dict(env)
    got = arithmetic.decide(env, numpy_loaded, cpuinfo=x86)
    assert not got.pinned and why in got.why and not got.bad_switch
    assert env == before


def test_numpy_loaded_under_the_pinned_environment_is_pinned(x86: str) -> None:
    env = dict(arithmetic.PINNED)
    assert arithmetic.decide(env, numpy_loaded=True, cpuinfo=x86).pinned


def test_a_cpu_without_fma_is_not_pinned(tmp_path: Path, x86: str) -> None:
    env: dict[str, str] = {}
    got = arithmetic.decide(env, False, cpuinfo=cpuinfo(tmp_path, "sse2 avx avx2"))
    assert not got.pinned and got.why == "this CPU lacks fma" and env == {}


def test_an_unknown_switch_value_is_refused_in_one_line(x86: str) -> None:
    got = arithmetic.decide({"LSF_ARITHMETIC": "fast"}, False, cpuinfo=x86)
    assert got.bad_switch and not got.pinned and "'fast'" in got.why and "native" in got.why
    res = subprocess.run([LSF, "run", "crawl", "--preset", "smoke", "--episodes", "1",
                          "--out", "never.h5"], capture_output=True, text=True, timeout=120,
                         env=clean_env(LSF_ARITHMETIC="fast"), cwd=Path(x86).parent)
    assert res.returncode == 2 and res.stderr.count("\n") == 1, res.stderr
    assert "LSF_ARITHMETIC='fast'" in res.stderr and not (Path(x86).parent / "never.h5").exists()


def test_lsf_reproduce_native_says_so_once_and_its_runs_record_it(tmp_path: Path) -> None:
    """`lsf reproduce` under LSF_ARITHMETIC=native says once that it is not pinned, and its
    workers' run files and logs say the same; an unknown value is one line, exit 2, no run."""
    args = [LSF, "reproduce", "--seeds", "0", "--preset", "smoke", "--episodes", "1", "--jobs",
            "1", "--out", str(tmp_path / "r"), "--figures", str(tmp_path / "f")]
    res = subprocess.run(args, capture_output=True, text=True, timeout=300,
                         env=clean_env(LSF_ARITHMETIC="native"))
    assert res.returncode == 0, res.stderr
    assert (res.stdout + res.stderr).count("arithmetic not pinned (LSF_ARITHMETIC=native)") == 1
    with h5py.File(tmp_path / "r" / "maze-s0.h5", "r") as f:
        fp = json.loads(f.attrs["arithmetic"])
    assert not fp["pinned"] and fp["pinning"] == "LSF_ARITHMETIC=native"
    log = (tmp_path / "r" / "maze-s0.log").read_text()  # the run's own notices
    assert "\n# arithmetic not pinned (LSF_ARITHMETIC=native)" in log
    bad = subprocess.run(args[:-4] + ["--out", str(tmp_path / "b"), "--figures",
                                      str(tmp_path / "g")], capture_output=True, text=True,
                         timeout=120, env=clean_env(LSF_ARITHMETIC="fast"))
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1, bad.stderr
    assert "LSF_ARITHMETIC='fast'" in bad.stderr and not list(tmp_path.glob("b/*.h5"))


# ----------------------------------------------------------------------------- in effect
NATIVE = "native"  # the OpenBLAS core an unpinned process picks on this machine


def child_fingerprint(env: dict[str, str], first: str = "import lsf_cli; ") -> dict[str, Any]:
    """The fingerprint of a fresh Python that imports ``first`` (ImportWarnings are errors:
    numpy warns so of a CPU feature name it does not know)."""
    code = FINGERPRINT.format(first=first)
    res = subprocess.run([sys.executable, "-W", "error::ImportWarning", "-c", code], env=env,
                         capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout)


def test_the_pinning_takes_effect_in_both_openblas_libraries_and_numpy() -> None:
    """In a fresh process that imports lsf first: both OpenBLAS libraries (numpy's and
    scipy's) run the Haswell kernels, numpy dispatches nothing to AVX-512 code."""
    if reason := can_pin():
        pytest.skip(f"pinning is impossible here: {reason}")
    fp = child_fingerprint(clean_env())
    assert fp["pinned"], fp["pinning"]
    assert {k: v["corename"] for k, v in fp["blas"].items()} == {"numpy": "Haswell",
                                                                 "scipy": "Haswell"}
    assert {v["threads"] for v in fp["blas"].values()} == {"1"}
    assert fp["numpy_dispatch"]["exp.dd"] in ("X86_V3", "baseline(X86_V2)")
    assert not [k for k, v in fp["numpy_dispatch"].items() if "X86_V4" in v or "AVX512" in v]


@pytest.mark.parametrize("env, first, cores, exp, why", [
    ({"OPENBLAS_CORETYPE": "Sandybridge"}, "import lsf_cli; ", "Sandybridge", None,
     "OPENBLAS_CORETYPE=Sandybridge (kept)"),
    ({"NPY_DISABLE_CPU_FEATURES": "X86_V3"}, "import lsf_cli; ", NATIVE, "baseline(X86_V2)",
     "NPY_DISABLE_CPU_FEATURES=X86_V3 (kept)"),
    ({"LSF_ARITHMETIC": "native"}, "import lsf_cli; ", None, None, "LSF_ARITHMETIC=native"),
    ({"OPENBLAS_NUM_THREADS": "2"}, "import lsf_cli; ", NATIVE, None,
     "OPENBLAS_NUM_THREADS=2 (kept)"),
    ({}, "import numpy, lsf_cli; ", None, None, "numpy was loaded before"),
])
def test_the_fingerprint_reads_what_the_libraries_run(env: dict[str, str], first: str,
                                                      cores: str | None, exp: str | None,
                                                      why: str) -> None:
    """Unpinned processes say why, and their fingerprint shows the core each OpenBLAS really
    runs and numpy's real dispatch (a forced Sandybridge, numpy held to its baseline; a kept
    variable leaves OpenBLAS the core it picks here itself: SkylakeX on an AVX-512 machine)."""
    if reason := can_pin():
        pytest.skip(f"pinning is impossible here: {reason}")
    fp = child_fingerprint(clean_env(**env), first)
    assert not fp["pinned"] and why in fp["pinning"]
    if cores == NATIVE:
        cores = child_fingerprint(clean_env(LSF_ARITHMETIC="native"))["blas"]["numpy"]["corename"]
    if cores is not None:
        assert {v["corename"] for v in fp["blas"].values()} == {cores}
    if exp is not None:
        assert fp["numpy_dispatch"]["exp.dd"] == exp


def test_lsf_envs_after_numpy_warns_once() -> None:
    code = ("import warnings, numpy; warnings.simplefilter('always'); import lsf.envs; "
            "from lsf.arithmetic import notice_once, state; "
            "print(state().pinned, repr(notice_once()))")
    res = subprocess.run([sys.executable, "-c", code], env=clean_env(), capture_output=True,
                         text=True, timeout=120, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "False ''"
    assert res.stderr.count("arithmetic not pinned (numpy was loaded before") == 1, res.stderr
    assert "portable only to machines like this one" in res.stderr


# ----------------------------------------------------------------------------- across machines
_runs: dict[str, tuple[Path, subprocess.Popen[str]]] = {}


def start_background_runs() -> None:
    """Start the first EPISODES episodes of `lsf run crawl --seed 0` with each step function,
    one `lsf` process each (conftest starts them as the session starts: ~70 s on two free
    cores)."""
    if _runs or not arithmetic.state().pinned:
        return
    out = Path(tempfile.mkdtemp(prefix="lsf-portable-"))
    for sf in STEP_FUNCTIONS:
        path = out / f"crawl-{sf}.h5"
        cmd = [LSF, "run", "crawl", "--episodes", str(EPISODES), "--seed", "0",
               "--step-function", sf, "--out", str(path)]
        _runs[sf] = (path, subprocess.Popen(cmd, stdout=subprocess.DEVNULL,
                                            stderr=subprocess.PIPE, text=True))


def stop_background_runs() -> None:
    """Kill those runs if still going, and remove their files."""
    for _, proc in _runs.values():
        if proc.poll() is None:
            proc.kill()
        proc.communicate()
    if _runs:
        shutil.rmtree(next(iter(_runs.values()))[0].parent, ignore_errors=True)
    _runs.clear()


@pytest.fixture(scope="session")
def portable_runs() -> dict[str, Path]:
    """Those runs' files, once both are done."""
    if not arithmetic.state().pinned:
        pytest.skip(f"the arithmetic is not pinned here: {arithmetic.state().why}")
    start_background_runs()  # if the session did not
    for sf, (_, proc) in _runs.items():
        _, err = proc.communicate(timeout=900)
        assert proc.returncode == 0, (sf, err)
    return {sf: path for sf, (path, _) in _runs.items()}


@pytest.mark.integration
@pytest.mark.parametrize("step_function", STEP_FUNCTIONS)
def test_the_same_bits_as_the_reference_machine(portable_runs: dict[str, Path],
                                                step_function: str) -> None:
    """Returns, physics steps and modules of the first 12 episodes, bit for bit, against the
    reference machine's (tests/data/README.md); the run file says it was pinned."""
    want = json.loads(REFERENCE.read_text())["runs"][step_function]
    path = portable_runs[step_function]
    rows = read_table(path)
    assert [float(r) for r in rows["return"]] == want["return"][:EPISODES]
    assert [int(s) for s in rows["steps"]] == want["steps"][:EPISODES]
    assert [int(m) for m in rows["module"]] == want["module"][:EPISODES]
    with h5py.File(path, "r") as f:
        fp = json.loads(f.attrs["arithmetic"])
    assert fp["pinned"] and {v["corename"] for v in fp["blas"].values()} == {"Haswell"}


# ----------------------------------------------------------------------------- resumes
def set_corename(fp: dict[str, Any]) -> None:
    fp["blas"]["numpy"]["corename"] = "SkylakeX"


def set_numpy_version(fp: dict[str, Any]) -> None:
    fp["versions"]["numpy"] = "1.26.4"


def edit_checkpoint(path: Path, edit: Callable[[dict[str, Any]], None]) -> None:
    """Edit the start's fingerprint a checkpoint file records (checksums recomputed)."""
    with h5py.File(path, "r+") as f:
        meta = json.loads(f.attrs["meta"])
        edit(meta["arithmetic"])
        f.attrs["meta"] = json.dumps(meta, sort_keys=True)
        f.attrs["digests"] = json.dumps(digests(f), sort_keys=True)


def edit_run(path: Path, edit: Callable[[dict[str, Any]], None]) -> None:
    """Edit the start's fingerprint of a run: its run file's and its checkpoint's."""
    edit_checkpoint(checkpoint.checkpoint_path(path), edit)
    with h5py.File(path, "r+") as f:
        fp = json.loads(f.attrs["arithmetic"])
        edit(fp)
        f.attrs["arithmetic"] = json.dumps(fp, sort_keys=True)


def lsf_cli(*args: object) -> str:
    """`lsf ARGS` in this process (exit 0 asserted); its output."""
    res = CliRunner().invoke(cli, [str(a) for a in args])
    assert res.exit_code == 0, res.output
    return res.output


def attrs_of(path: Path) -> dict[str, Any]:
    with h5py.File(path, "r") as f:
        return {k: f.attrs[k] for k in f.attrs}


CRAWL = ("run", "crawl", "--preset", "smoke")


def test_a_resume_on_other_arithmetic_says_so_in_one_line(tmp_path: Path) -> None:
    """A resume whose deciding fields differ from the run's start goes on and prints one line;
    the run file then spans two fingerprints, which `lsf show` prints. The same resume on the
    same arithmetic prints nothing of the kind and spans one."""
    moved, same = tmp_path / "moved.h5", tmp_path / "same.h5"
    lsf_cli(*CRAWL, "--episodes", 2, "--out", moved)
    for path in (moved, *checkpoint.all_files(moved)):
        shutil.copyfile(path, tmp_path / path.name.replace("moved", "same"))
    edit_run(moved, set_corename)
    assert "arithmetic     pinned; OpenBLAS numpy SkylakeX/scipy Haswell" in lsf_cli("show", moved)
    out = lsf_cli(*CRAWL, "--episodes", 3, "--out", moved, "--resume")
    assert [line for line in out.splitlines() if "bit-identical" in line] == [
        f"resuming {moved}: this machine's arithmetic differs from the first machine's (blas): "
        "the continuation will not be bit-identical to what the first machine computed"]
    assert "bit-identical" not in lsf_cli(*CRAWL, "--episodes", 3, "--out", same, "--resume")
    attrs = attrs_of(moved)
    resume = json.loads(attrs["resumes"])[-1]
    assert resume["episode"] == 2 and resume["arithmetic"] == fingerprint()
    assert json.loads(attrs["arithmetic"])["blas"]["numpy"]["corename"] == "SkylakeX"
    shown = lsf_cli("show", moved).splitlines()
    at = next(i for i, line in enumerate(shown) if line.startswith("arithmetic"))
    assert shown[at].startswith("arithmetic     from episode 0: pinned; OpenBLAS numpy SkylakeX")
    assert shown[at + 1].startswith("               from episode 2: pinned; OpenBLAS numpy "
                                    "Haswell") and shown[at + 1].endswith(
        "(blas differ from the first)")
    assert len(span_lines(attrs_of(same))) == 1


def test_a_branch_on_other_arithmetic_says_so(smoke_maze: Any, tmp_path: Path) -> None:
    """A branch from a snapshot computed on other arithmetic prints its line and records the
    source's fingerprint: the branch spans both."""
    source, out = tmp_path / "source.h5", tmp_path / "branch.h5"
    shutil.copyfile(smoke_maze.path, source)
    snapshot = checkpoint.snapshot_path(source, 16)
    shutil.copyfile(checkpoint.snapshot_path(smoke_maze.path, 16), snapshot)
    edit_checkpoint(snapshot, set_numpy_version)
    text = lsf_cli("run", "maze", "--preset", "smoke", "--branch", source, "--from-episode", 16,
                   "--episodes", 17, "--seed", 5, "--out", out)
    assert (f"branching {source}: this machine's arithmetic differs from the first machine's "
            "(versions)") in text
    attrs = attrs_of(out)
    assert json.loads(attrs["branch"])["source_arithmetic"]["versions"]["numpy"] == "1.26.4"
    assert [line.split(":")[0] for line in span_lines(attrs)] == ["from episode 0",
                                                                  "from episode 16"]


def test_a_checkpoint_made_before_the_fingerprint_resumes_as_unknown(tmp_path: Path) -> None:
    """A checkpoint without a fingerprint (lsf before issue 17) resumes without the line; the
    run then spans "unknown" and this machine's arithmetic."""
    old = tmp_path / "old.h5"
    lsf_cli(*CRAWL, "--episodes", 2, "--out", old)
    with h5py.File(checkpoint.checkpoint_path(old), "r+") as f:
        meta = json.loads(f.attrs["meta"])
        del meta["arithmetic"]
        f.attrs["meta"] = json.dumps(meta, sort_keys=True)
        f.attrs["digests"] = json.dumps(digests(f), sort_keys=True)
    out = lsf_cli(*CRAWL, "--episodes", 3, "--out", old, "--resume")
    assert "at episode 2/3" in out and "bit-identical" not in out
    lines = span_lines(attrs_of(old))
    assert lines[0] == f"from episode 0: {UNKNOWN} (not recorded: lsf before issue 17)"
    assert lines[1].startswith("from episode 2: pinned;") and len(lines) == 2


def test_runs_made_before_the_fingerprint_read_unknown() -> None:
    old = ROOT / "bench" / "results" / "runs" / "crawl-fusion-quick-s0.h5"
    with h5py.File(old, "r") as f:
        assert "arithmetic" not in f.attrs
        lines = span_lines({k: f.attrs[k] for k in f.attrs})
    assert lines == [f"{UNKNOWN} (not recorded: lsf before issue 17)"]
    assert f"arithmetic     {UNKNOWN}" in lsf_cli("show", old)


def test_a_field_the_first_machine_did_not_record_is_not_a_difference() -> None:
    """A fingerprint written by an earlier lsf (without OpenBLAS's thread counts, added later)
    does not make a resume on the same machine announce other arithmetic; a real change does."""
    from experiments.run.runfile.arithmetic import differences

    now = fingerprint()
    before = json.loads(json.dumps(now))
    for lib in before["blas"].values():
        del lib["threads"]
    assert differences(before, now) == []
    next(iter(before["blas"].values()))["corename"] = "SkylakeX"
    assert differences(before, now) == ["blas"]
