"""Docs that cannot drift: every `lsf ...` command line in README.md and docs/*.md parses against
the real Click command tree (its subcommands and options exist; nothing runs), and every
`make TARGET` they name is a target of the Makefile."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import click
import pytest

from lsf_cli.main import cli

ROOT = Path(__file__).resolve().parents[1]
DOC_FILES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
FENCE = re.compile(r"^```[^\n]*\n(.*?)^```", re.MULTILINE | re.DOTALL)
INLINE = re.compile(r"`(lsf [^`]+|make [^`]+)`")


def command_lines(text: str) -> list[str]:
    """The `lsf ...` and `make ...` lines of a Markdown text: in fenced blocks (after an
    optional `$ ` prompt or a path to the venv's lsf, up to a `#` comment) and inline."""
    lines = []
    for block in FENCE.findall(text):
        for line in block.splitlines():
            line = line.strip().removeprefix("$ ").replace(".venv/bin/lsf ", "lsf ")
            if line.startswith(("lsf ", "make ")):
                lines.append(line.split(" #")[0].strip())
    lines += [m.strip() for m in INLINE.findall(text)]
    return lines


def _words(line: str) -> list[str]:
    try:
        return shlex.split(line)
    except ValueError:  # an unbalanced quote in prose: take the words as they are
        return line.split()


def check_lsf(line: str) -> str | None:
    """Why ``line`` names no real command or option (None: it parses)."""
    cmd: click.Command = cli
    words = _words(line)[1:]
    path = ["lsf"]
    while isinstance(cmd, click.Group) and words and not words[0].startswith("-"):
        name = words.pop(0)
        if name in ("...", "…"):
            return None
        sub = cmd.commands.get(name)
        if sub is None:
            return f"{' '.join(path)} has no subcommand {name!r}"
        cmd, path = sub, [*path, name]
    if isinstance(cmd, click.Group):
        return None if not words or words[0] in ("--help", "-h") else \
            f"{' '.join(path)} needs a subcommand"
    known = {"--help"} | {o for p in cmd.params for o in (*p.opts, *p.secondary_opts)}
    for w in words:
        opt = w.strip("[]()").split("=")[0]
        if opt.startswith("--") and opt not in known:
            return f"{' '.join(path)} has no option {opt}"
    return None


def make_targets() -> set[str]:
    text = (ROOT / "Makefile").read_text()
    return set(re.findall(r"^([\w.-]+):", text, re.MULTILINE))


@pytest.mark.parametrize("doc", DOC_FILES, ids=lambda p: p.name)
def test_every_command_the_docs_show_exists(doc: Path) -> None:
    targets = make_targets()
    bad = []
    for line in command_lines(doc.read_text()):
        if line.startswith("lsf "):
            why = check_lsf(line)
        else:
            target = next((w for w in _words(line)[1:] if "=" not in w and not
                           w.startswith("-")), None)
            why = None if target is None or target in targets else f"no make target {target}"
        if why:
            bad.append(f"{line!r}: {why}")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize(("line", "bad"), [
    ("lsf run maze --seed 3 --resume", False),
    ("lsf bench maze RUN.h5 --json --out F.json", False),
    ("lsf run maze --sed 3", True),
    ("lsf benchh maze", True),
    ("lsf bench nothing RUN.h5", True),
])
def test_the_checker_flags_what_does_not_exist(line: str, bad: bool) -> None:
    assert (check_lsf(line) is not None) == bad
