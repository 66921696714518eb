"""The repository stays lean: no tracked file over 5 MB (checkpoints and other large outputs
live outside git, e.g. under ~/lsf-runs/)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MAX_BYTES = 5 * 1024 * 1024


def tracked_files(root: Path) -> list[Path]:
    if shutil.which("git") is None:
        pytest.skip("git is not installed: cannot list the tracked files")
    res = subprocess.run(["git", "-C", str(root), "ls-files", "-z"], capture_output=True)
    if res.returncode != 0:
        pytest.skip(f"{root} is not a git checkout: {res.stderr.decode().strip()}")
    return [root / name for name in res.stdout.decode().split("\0") if name]


def test_no_tracked_file_is_over_5_mb() -> None:
    files = [p for p in tracked_files(ROOT) if p.is_file()]
    assert files, "git lists no tracked files"
    big = {str(p.relative_to(ROOT)): p.stat().st_size for p in files
           if p.stat().st_size > MAX_BYTES}
    assert big == {}, f"tracked files over {MAX_BYTES} bytes (keep them outside git): {big}"


def test_an_archived_run_file_holds_the_same_run(smoke_maze, tmp_path: Path) -> None:
    """collect.sh commits run files through archive_copy: every group, dataset (values, dtype,
    shape) and attribute of the run is there, compressed, and `lsf bench maze` reads the same."""
    import h5py
    import numpy as np

    from experiments.bench.maze import summarize
    from experiments.run.runfile.archive import archive_copy

    out = tmp_path / "archived.h5"
    archive_copy(smoke_maze.path, out)
    seen: list[str] = []
    with h5py.File(smoke_maze.path, "r", locking=False) as a, h5py.File(out, "r") as b:
        assert dict(a.attrs) == dict(b.attrs)

        def same(name: str, obj: object) -> None:
            seen.append(name)
            other = b[name]
            assert ({k: str(v) for k, v in other.attrs.items()}
                    == {k: str(v) for k, v in obj.attrs.items()})  # type: ignore[attr-defined]
            if isinstance(obj, h5py.Dataset):
                assert other.dtype == obj.dtype and other.shape == obj.shape
                assert np.array_equal(other[()], obj[()])
                assert obj.chunks is None or other.compression == "gzip"

        a.visititems(same)
        assert sorted(seen) == sorted(_names(b)) and "episodes" in seen
    drop = ("run_file", "summarized", "status")
    assert ({k: v for k, v in summarize(out).items() if k not in drop}
            == {k: v for k, v in summarize(smoke_maze.path).items() if k not in drop})
    with pytest.raises(FileExistsError):
        archive_copy(smoke_maze.path, out)


def _names(f: object) -> list[str]:
    names: list[str] = []
    f.visit(names.append)  # type: ignore[attr-defined]
    return names
