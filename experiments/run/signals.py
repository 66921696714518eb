"""Signals to `lsf run`: SIGINT (Ctrl-C) and SIGTERM stop the run after the episode in progress,
checkpointed (:class:`Interrupted`); a second one exits at once."""

from __future__ import annotations

import os
import signal
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from experiments.run import checkpoint


class Interrupted(Exception):  # noqa: N818  (not an error: the user asked to stop)
    """The run stopped on SIGINT or SIGTERM after ``episodes_done`` episodes, all checkpointed.
    The runner's handler stays installed: a further signal exits at once."""

    def __init__(self, out: Path, episodes_done: int, total: int,
                 signum: int = signal.SIGINT) -> None:
        self.out, self.episodes_done, self.total = out, episodes_done, total
        self.signum = int(signum)
        super().__init__(
            f"interrupted after episode {episodes_done}/{total}: checkpointed to "
            f"{checkpoint.checkpoint_path(out)}; continue with the same command and --resume")

    @property
    def exit_code(self) -> int:
        return 128 + self.signum  # 130 (SIGINT), 143 (SIGTERM)

    def __reduce__(self) -> tuple[Any, ...]:  # picklable, for process pools
        return (type(self), (self.out, self.episodes_done, self.total, self.signum))



@dataclass
class StopRequest:
    """SIGINT/SIGTERM handler: the first asks to stop at the next episode boundary; the second
    exits at once (128 + signal). Never raises: an exception raised inside an ODE callback
    would be lost."""

    count: int = 0
    signum: int = signal.SIGINT
    previous: dict[int, Any] = field(default_factory=dict)
    installed: bool = False

    def __call__(self, signum: int, frame: Any) -> None:
        self.count += 1
        lead = "\n" if sys.stdout.isatty() else ""
        name = "Ctrl-C" if signum == signal.SIGINT else signal.Signals(signum).name
        if self.count == 1:
            self.signum = signum
            os.write(2, f"{lead}lsf run: {name}: stopping after the episode in progress (it is "
                        "kept and checkpointed); signal again to stop now and drop it\n".encode())
            return
        os.write(2, f"{lead}lsf run: stopped now; the episode in progress is dropped; --resume "
                    "continues from the last checkpoint\n".encode())
        os._exit(128 + signum)  # the run file is flushed after every episode, as after a SIGKILL

    @property
    def requested(self) -> bool:
        return self.count > 0

    def install(self) -> None:
        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                self.previous[s] = signal.signal(s, self)
            self.installed = True

    def restore(self) -> None:
        if self.installed:
            for s, h in self.previous.items():
                signal.signal(s, h)
            self.installed = False
