"""Every reference the code makes resolves to something in the repository (pure text, no imports).

Rules, as docs/algorithms.md states them:

- a cited ``*.md`` path (one under ``docs/``, a docs file's name, the README or a reference
  text's name) in a ``.py`` file is relative to the checkout's root and must exist
  (``docs/algorithms.md``, ``README.md``); a path outside the checkout never resolves;
- ``<doc>.md §N`` needs a numbered heading ``N`` in that document; ``paper §N`` / ``[P §N]`` /
  ``P §N`` needs a row of the paper-section table of docs/algorithms.md; a bare ``§N`` refers to
  the first ``docs/*.md`` the same file names, and is an error in a file that names none;
- ``A<n>`` needs a heading ``A<n>`` in docs/algorithms.md §8, ``eq. N`` an ``(eq. N)`` label there;
- the same holds for the cross-references inside docs/*.md, and the relative links of README.md
  and docs/*.md point to files that exist.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
ALGORITHMS = DOCS / "algorithms.md"
SKIP_DIRS = {".venv", "venv", ".git", "build", "dist", "node_modules", "__pycache__"}
THIS = Path(__file__).resolve()

_NUM = r"\d+(?:\.\d+)*"
TOKEN = re.compile(
    rf"""
    (?P<doc>(?<![\w.-])/?(?:[\w.-]+/)*[\w-]+\.md\b)
  | (?P<paper>\bpaper(?:'s)?\b|\[P\b|(?<![\w.])P(?=\s+§))
  | (?P<sec>§\s?(?P<num>{_NUM})(?:\s*[–-]\s*(?P<num2>{_NUM})(?![\w.]))?)
  | (?P<anum>(?<![\w])A(?P<a>\d+)(?:\s*[–-]\s*A?(?P<a2>\d+))?\b)
  | (?P<sep>[,;(\s]+|/(?=\s)|\band\b|\bor\b)
  | (?P<other>.)
    """,
    re.VERBOSE | re.DOTALL,
)
EQ = re.compile(r"\beqs?\.\s*(\d+)(?:\s*[–-]\s*(\d+))?")
URL = re.compile(r"\w+://\S+")
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")
HEADING = re.compile(r"^#+\s+(.*)$", re.MULTILINE)


#: File names that make a ``*.md`` token a citation (other .md names, e.g. a generated
#: report ``compare.md``, are outputs, not references): the docs, the README, and the
#: reference texts the project was written from (which are not in the checkout).
CITED_NAMES = {"README.md", "design.md", "style.md", "paper-ls-fusion.md"}


def is_citation(token: str) -> bool:
    name = token.rsplit("/", 1)[-1]
    return (token.startswith("docs/") or name in CITED_NAMES
            or name in {p.name for p in DOCS.glob("*.md")})


def python_files() -> list[Path]:
    out = []
    for p in sorted(ROOT.rglob("*.py")):
        rel = p.relative_to(ROOT)
        if any(part in SKIP_DIRS or part.startswith(".") for part in rel.parts[:-1]):
            continue
        if p.resolve() != THIS:
            out.append(p)
    return out


def doc_files() -> list[Path]:
    return sorted(DOCS.glob("*.md"))


def headings(doc: Path) -> set[str]:
    """Numbered headings ("6.2" of "### 6.2 Reward …") and A-entries ("A9" of "### A9 …")."""
    ids = set()
    for title in HEADING.findall(doc.read_text(encoding="utf-8")):
        m = re.match(rf"({_NUM})\.?(?=\s)|(A\d+)\b", title)
        if m:
            ids.add(m.group(1) or m.group(2))
    return ids


def paper_sections() -> set[str]:
    """The paper's sections docs/algorithms.md maps (rows "| paper §N | … |")."""
    return set(re.findall(rf"^\|\s*paper §({_NUM})\s*\|", ALGORITHMS.read_text("utf-8"), re.M))


def equations() -> set[str]:
    return set(re.findall(r"\(eq\. (\d+)\)", ALGORITHMS.read_text(encoding="utf-8")))


def _span(a: str, b: str | None) -> list[str]:
    """Both ends of a range ("6.4–6.5" → 6.4, 6.5; "1–5" → 1, 5; "A5–A7" → 5, 6, 7)."""
    if b is None:
        return [a]
    if "." not in a and "." not in b and int(b) - int(a) < 30:
        return [str(i) for i in range(int(a), int(b) + 1)]
    return [a, b]


@dataclass(frozen=True)
class Citation:
    path: Path  # citing file
    line: int
    kind: str  # "doc" (a § of a document), "paper", "A", "eq", "path"
    target: str  # document path ("doc"), the path as written ("path"), else ""
    ref: str  # section number, A-number, equation number, or the resolved path ("" if none)

    def where(self) -> str:
        p = self.path.relative_to(ROOT) if self.path.is_relative_to(ROOT) else self.path
        return f"{p}:{self.line}"


def _resolve(token: str, citing: Path) -> Path | None:
    """Where a cited .md path points: code cites from the root, docs relative to themselves."""
    if token.startswith("/"):
        return None  # outside the checkout
    p = (ROOT / token).resolve()
    if citing.suffix == ".md" and not p.exists():
        p = (citing.parent / token).resolve()
    return p if p.is_relative_to(ROOT) else None


def citations(path: Path) -> Iterator[Citation]:
    text = URL.sub("", path.read_text(encoding="utf-8"))
    starts = [0] + [m.end() for m in re.finditer("\n", text)]

    def line_of(pos: int) -> int:
        lo, hi = 0, len(starts)
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if starts[mid] <= pos:
                lo = mid
            else:
                hi = mid
        return lo + 1

    home: str | None = str(path) if path.suffix == ".md" else None
    for m in TOKEN.finditer(text):  # a bare § refers to the first docs/*.md the file names
        p = _resolve(m.group("doc"), path) if m.lastgroup == "doc" else None
        p = p if p is not None and is_citation(m.group("doc")) else None
        if home is None and p is not None and p.parent == DOCS and p.exists():
            home = str(p)
    context: str | None = None  # the document or "paper" the running citation list refers to
    for m in TOKEN.finditer(text):
        kind = m.lastgroup
        line = line_of(m.start())
        if kind == "doc" and not is_citation(m.group("doc")):
            context = None
        elif kind == "doc":
            token = m.group("doc")
            p = _resolve(token, path)
            yield Citation(path, line, "path", token, "" if p is None else str(p))
            context = str(p) if p is not None and p.exists() else "?"
        elif kind == "paper":
            context = "paper"
        elif kind == "sec":
            target = context or home or ""
            for n in _span(m.group("num"), m.group("num2")):
                if target == "paper":
                    yield Citation(path, line, "paper", "", n)
                elif target != "?":  # "?": the path itself is already reported
                    yield Citation(path, line, "doc", target, n)
        elif kind == "anum":
            for n in _span(m.group("a"), m.group("a2")):
                yield Citation(path, line, "A", "", f"A{n}")
        elif kind == "other":
            context = None
    for m in EQ.finditer(text):
        for n in _span(m.group(1), m.group(2)):
            yield Citation(path, line_of(m.start()), "eq", "", n)


def problems(files: list[Path]) -> list[str]:
    """One line per citation of ``files`` that does not resolve."""
    heads: dict[str, set[str]] = {}
    paper, eqs = paper_sections(), equations()
    a_entries = headings(ALGORITHMS)
    out = []
    for f in files:
        for c in citations(f):
            if c.kind == "path":
                if not c.ref or not Path(c.ref).exists():
                    out.append(f"{c.where()}: {c.target} is not a file of the checkout; cite it "
                               "as a path from the checkout's root, e.g. docs/algorithms.md")
            elif c.kind == "doc":
                if not c.target:
                    out.append(f"{c.where()}: §{c.ref} names no document; write "
                               f"'docs/algorithms.md §{c.ref}' (or 'paper §{c.ref}')")
                    continue
                if c.target not in heads:
                    heads[c.target] = headings(Path(c.target))
                if c.ref not in heads[c.target]:
                    rel = Path(c.target).relative_to(ROOT)
                    out.append(f"{c.where()}: {rel} has no heading §{c.ref}")
            elif c.kind == "paper" and c.ref not in paper:
                out.append(f"{c.where()}: paper §{c.ref} is not in the paper-section table of "
                           "docs/algorithms.md")
            elif c.kind == "A" and c.ref not in a_entries:
                out.append(f"{c.where()}: {c.ref} has no entry in docs/algorithms.md §8")
            elif c.kind == "eq" and c.ref not in eqs:
                out.append(f"{c.where()}: eq. {c.ref} has no (eq. {c.ref}) in docs/algorithms.md")
    return out


def test_the_reference_documents_exist() -> None:
    for name in ("algorithms.md", "humanoid-model.md", "ode-bindings.md", "maze.md"):
        assert (DOCS / name).is_file(), f"docs/{name} is missing"
    assert {f"A{i}" for i in range(1, 18)} <= headings(ALGORITHMS)
    assert {str(i) for i in range(1, 9)} <= headings(ALGORITHMS)


def test_every_citation_in_the_code_resolves() -> None:
    found = problems(python_files())
    assert not found, f"{len(found)} unresolved citation(s):\n" + "\n".join(found)


def test_every_cross_reference_in_the_docs_resolves() -> None:
    found = problems(doc_files())
    assert not found, f"{len(found)} unresolved citation(s):\n" + "\n".join(found)


@pytest.mark.parametrize("name", ["README.md", *(f"docs/{p.name}" for p in doc_files())])
def test_relative_links_resolve(name: str) -> None:
    path = ROOT / name
    bad = []
    for target in LINK.findall(path.read_text(encoding="utf-8")):
        if re.match(r"\w+:", target) or target.startswith("#"):
            continue
        if not (path.parent / target.split("#", 1)[0]).exists():
            bad.append(target)
    assert not bad, f"{name} links to missing files: {bad}"


CODE_PATH = re.compile(r"`((?:[\w.-]+/)+[\w.-]+\.(?:py|c|json|md|npz|txt|toml))\b")


@pytest.mark.parametrize("name", [p.name for p in doc_files()])
def test_files_the_docs_name_exist(name: str) -> None:
    """A path in backticks (`robot/sim.py: Simulator.heading`) names a file of the checkout."""
    text = (DOCS / name).read_text(encoding="utf-8")
    missing = sorted({p for p in CODE_PATH.findall(text) if not (ROOT / p).exists()})
    assert not missing, f"docs/{name} names files that do not exist: {missing}"


CODE_SYMBOL = re.compile(r"`((?:[\w.-]+/)+[\w-]+\.py): (\w+)")


@pytest.mark.parametrize("name", [p.name for p in doc_files()])
def test_symbols_the_docs_name_are_defined_there(name: str) -> None:
    """`robot/sim.py: Simulator.heading` needs a class, function or constant Simulator there."""
    text = (DOCS / name).read_text(encoding="utf-8")
    missing = []
    for path, symbol in set(CODE_SYMBOL.findall(text)):
        src = ROOT / path
        code = src.read_text(encoding="utf-8") if src.exists() else ""
        if not re.search(rf"^\s*(?:class|def)\s+{symbol}\b|^{symbol}\b\s*[:=]", code, re.M):
            missing.append(f"{path}: {symbol}")
    assert not missing, f"docs/{name} names what its file does not define: {sorted(missing)}"


@pytest.mark.parametrize("name", [p.name for p in doc_files()])
def test_tests_the_docs_name_exist(name: str) -> None:
    """A test the docs quote as evidence (`test_lying_pose_stays_at_rest_for_5_s`) exists."""
    named = set(re.findall(r"`(test_\w+)`", (DOCS / name).read_text(encoding="utf-8")))
    defined = set()
    for f in (ROOT / "tests").glob("test_*.py"):
        defined |= set(re.findall(r"^def (test_\w+)", f.read_text(encoding="utf-8"), re.M))
    assert named <= defined, f"docs/{name} quotes missing tests: {sorted(named - defined)}"


def test_constants_the_docs_name_are_defined() -> None:
    """A constant the docs quote (`FREEING_DIRECTIONS`, `MASS_SCALE`) is defined in the code."""
    code = "\n".join(f.read_text(encoding="utf-8") for f in python_files()
                     if f.parts[len(ROOT.parts)] != "tests")
    missing = set()
    for doc in doc_files():
        for name in re.findall(r"`([A-Z][A-Z0-9_]{2,})`", doc.read_text(encoding="utf-8")):
            if not re.search(rf"^\s*(?:\w+,\s*)*{name}\b(?:,\s*\w+)*\s*[:=]", code, re.M):
                missing.add(f"docs/{doc.name}: {name}")
    assert not missing, f"constants the docs name but the code does not define: {sorted(missing)}"


# ------------------------------------------------------------------ the checker itself
@pytest.mark.parametrize(
    ("text", "bad"),
    [
        ('"""(docs/algorithms.md §5, A9; paper §3.4, eqs. 1–3)"""', False),
        ('"""docs/humanoid-model.md §1–5, then bare §1.1 and §5.4."""', False),
        ('"""(algorithms.md §5)"""', True),  # not a path from the root
        ('"""(/work/shared/reference/humanoid-model.md)"""', True),  # outside the checkout
        ('"""(design.md §4)"""', True),
        ('"""writes OUT/compare.md (docs/maze.md §2)"""', False),  # an output, not a citation
        ('"""(docs/algorithms.md §42)"""', True),
        ('"""(docs/algorithms.md §6.9)"""', True),
        ('"""(§3 only)"""', True),  # a bare § in a file that names no document
        ('"""(paper §9.9)"""', True),
        ('"""(A99)"""', True),
        ('"""(eq. 99)"""', True),
        ('"""(docs/algorithms.md §3, §8-A16; P §4.2 for gamma)"""', False),
    ],
)
def test_checker_flags_what_does_not_resolve(tmp_path: Path, text: str, bad: bool) -> None:
    probe = tmp_path / "probe.py"
    probe.write_text(text, encoding="utf-8")
    assert list(citations(probe)), "the probe cites something"
    assert bool(problems([probe])) is bad, (text, problems([probe]))
