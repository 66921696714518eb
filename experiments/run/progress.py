"""The progress display of a run: one live line on a terminal, plain lines otherwise."""

from __future__ import annotations

import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import IO, Any


def _hms(seconds: float) -> str:
    s = int(round(max(seconds, 0.0)))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


@dataclass
class Progress:
    """Per episode: on a terminal, one live line rewritten in place ('\\r'); otherwise (or with
    ``write``) one plain line per episode. The ETA is the mean wall time per episode so far."""

    total: int
    start_episode: int = 0  # where this process started (the ETA counts its own episodes)
    write: Callable[[str], None] | None = None
    stream: IO[str] | None = None

    def __post_init__(self) -> None:
        self.t0 = time.perf_counter()
        self.count = 0
        self._width = 0  # length of the live line on screen (0: none)
        out = self.stream if self.stream is not None else sys.stdout
        self.stream = self.out = out
        isatty = getattr(out, "isatty", None)
        self.live = self.write is None and bool(isatty and isatty())

    def eta(self, ep: int) -> float:
        per = (time.perf_counter() - self.t0) / max(self.count, 1)
        return per * (self.total - ep - 1)

    def __call__(self, ep: int, row: dict[str, Any]) -> None:
        self.count += 1
        eta = _hms(self.eta(ep))
        if self.live:
            line = (f"ep {ep + 1}/{self.total}  {row['task']}  module {row['module']} "
                    f"({row['ls']}, {row['dof']})  R {row['R']:+.4f}  ETA {eta}")
            cols = shutil.get_terminal_size((100, 24)).columns - 1
            line = line[:cols]
            pad = " " * max(self._width - len(line), 0)
            self.out.write("\r" + line + pad)
            self.out.flush()
            self._width = len(line)
            return
        text = (f"ep {ep + 1}/{self.total} {row['task']} module {row['module']} ({row['ls']}, "
                f"{row['dof']}) return {row['return']:+.3f} R {row['R']:+.4f} "
                f"T {row['duration']:.1f}s disp {row['displacement']:+.3f}m "
                f"wall {row['wall_s']:.1f}s ETA {eta}")
        if self.write is not None:
            self.write(text)
        else:
            print(text, file=self.out, flush=True)

    def close(self) -> None:
        """End the live line (so that what follows starts on a new line)."""
        if self.live and self._width:
            self.out.write("\n")
            self.out.flush()
            self._width = 0
