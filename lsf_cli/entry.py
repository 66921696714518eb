"""The `lsf` console script: a Ctrl-C while the command is still loading ends it with one line."""

from __future__ import annotations

import sys


def main() -> None:
    try:
        from lsf_cli.main import main as lsf_main
    except KeyboardInterrupt:
        sys.stderr.write("lsf: interrupted\n")
        sys.exit(130)
    lsf_main()
