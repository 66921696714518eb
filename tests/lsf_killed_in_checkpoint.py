"""`lsf` that SIGKILLs itself in the middle of its N-th checkpoint write (1-based, the initial one
at episode 0 included), after part of the ``.tmp`` file is written and flushed: how the tests kill
a run exactly while it writes a checkpoint, without a hook in the product.

Usage: python tests/lsf_killed_in_checkpoint.py N run crawl ...
"""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from experiments import checkpoint


def main() -> None:
    nth = int(sys.argv[1])
    write = checkpoint._write
    calls = 0

    def killed(tmp: Path, episodes_done: int, arrays: Any, *rest: Any) -> None:
        nonlocal calls
        calls += 1
        if calls != nth:
            write(tmp, episodes_done, arrays, *rest)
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
    sys.argv = ["lsf", *sys.argv[2:]]
    from lsf_cli.main import main as lsf_main

    lsf_main()


if __name__ == "__main__":
    main()
