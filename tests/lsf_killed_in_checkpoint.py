"""`lsf` that SIGKILLs itself in its N-th checkpoint write (1-based, the initial one at episode 0
included): how the tests kill a run exactly while it writes a checkpoint, without a hook in the
product.

- ``N``: in the middle of the write, after part of the ``.tmp`` file is written and flushed;
- ``Nr``: between the two renames of the N-th write (experiments.run.checkpoint.save): the complete
  ``.tmp`` is written and the newest checkpoint has become the previous generation, but the
  ``.tmp`` is not yet the newest (N >= 2: the first write has no newest one to move).

Usage: python tests/lsf_killed_in_checkpoint.py N|Nr run crawl ...; or, in a script that runs
experiments.run.runner.run itself, ``arm("N")`` first.
"""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import h5py
import numpy as np

from experiments.run import checkpoint


class _OsBetweenTheRenames(ModuleType):
    """``os`` as experiments.run.checkpoint sees it: ``replace(F.ckpt, F.ckpt.1)`` during the armed
    write renames, then SIGKILLs the process; everything else is the real ``os``."""

    armed = False

    def __getattr__(self, name: str) -> Any:
        return getattr(os, name)

    def replace(self, src: Any, dst: Any) -> None:
        os.replace(src, dst)
        src, dst = Path(src), Path(dst)
        if self.armed and src.name.endswith(".ckpt") and dst.name == src.name + \
                checkpoint.GENERATION_SUFFIX:
            os.kill(os.getpid(), signal.SIGKILL)


def arm(arg: str) -> None:
    """Make this process SIGKILL itself in its checkpoint write ``arg`` (``N`` or ``Nr``, as
    the module docstring says)."""
    between_renames = arg.endswith("r")
    nth = int(arg.rstrip("r"))
    write = checkpoint._write
    calls = 0
    fake_os = _OsBetweenTheRenames("os")

    def killed(tmp: Path, episodes_done: int, arrays: Any, *rest: Any) -> None:
        nonlocal calls
        calls += 1
        if calls != nth or between_renames:
            write(tmp, episodes_done, arrays, *rest)
            fake_os.armed = calls == nth
            return
        with h5py.File(tmp, "w") as f:  # a checkpoint cut off half-way
            f.attrs["format"] = checkpoint.FORMAT
            f.attrs["episodes_done"] = episodes_done
            g = f.create_group("arrays")
            for i, (key, value) in enumerate(arrays.items()):
                if i > len(arrays) // 2:
                    break
                g.create_dataset(key, data=np.asarray(value))
            f.flush()
            os.kill(os.getpid(), signal.SIGKILL)

    checkpoint._write = killed  # type: ignore[assignment]
    checkpoint.os = fake_os  # type: ignore[assignment]


def main() -> None:
    arm(sys.argv[1])
    sys.argv = ["lsf", *sys.argv[2:]]
    from lsf_cli.main import main as lsf_main

    lsf_main()


if __name__ == "__main__":
    main()
