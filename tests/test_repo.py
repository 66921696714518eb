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
