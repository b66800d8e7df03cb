"""The project documents itself: every document the README, the docs, the code's docstrings
and comments, and every --help text name is in the repository, and every link resolves.

A reference is any of: a path to a ``.md``/``.rst``/``.txt`` file; a path into one of
the repository's folders (``sail_rig/config.py``, ``docs/``); a document named in
capitals (a project-notes name such as the conventions or protocols document, or any
``NAME`` followed by "section" or "document"), which must then exist as a file of that
name; a path outside the repository (``/work/...``); a Markdown link, with its
``#anchor``; and "docs/x.md section N", whose section N must exist.
"""

import re
from pathlib import Path

import pytest

from test_cli_help import PARSERS, help_text

ROOT = Path(__file__).resolve().parents[1]
REPO_DIRS = ("sail_rig", "drivers", "sim_backends", "sequences", "benchmarks", "tests", "docs", ".ci")
# Names of project-notes documents that live outside a clone; a capitalised name of a
# document must be a file in the repository (README is: README.md).
DOC_NAMES = ("CONVENTIONS", "PROTOCOLS", "ARCHITECTURE", "BRIEF", "WORKFLOW", "TEAM", "DESIGN",
             "CHANGELOG", "CONTRIBUTING", "README")

_URL = re.compile(r"\b(?:https?|ftp|file|socket|tcp|rfc2217)://\S+")
_DOC_PATH = re.compile(r"(?<![\w/.-])((?:[\w.-]+/)*[\w-]+\.(?:md|rst|txt))\b")
_DOC_PATH_IN_CODE = re.compile(r"(?<![\w/.-])((?:[\w.-]+/)*[\w-]+\.(?:md|rst))\b")  # .txt there is data
_REPO_PATH = re.compile(r"(?<![\w/.-])((?:%s)/[\w./-]*)" % "|".join(re.escape(d) for d in REPO_DIRS))
_CAPS = re.compile(r"\b(%s)\b" % "|".join(DOC_NAMES))
_CAPS_SECTION = re.compile(r"\b([A-Z][A-Z_]{2,})(?:\.md)?\s+(?:section|document)\b")
_OUTSIDE = re.compile(r"(?<![\w.])/work/[\w./-]*")
_MD_LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
_SECTION = re.compile(r"\b(docs/[\w.-]+\.md),?\s+sections?\s+(\d+)")


def slug(heading: str) -> str:
    """GitHub's anchor for a Markdown heading."""
    s = heading.strip().lower()
    s = re.sub(r"[^\w\- ]", "", s)
    return s.replace(" ", "-")


def headings(path: Path) -> list[str]:
    return [m.group(1) for m in re.finditer(r"^#{1,6}\s+(.+?)\s*#*$", path.read_text(), re.M)]


def _exists(ref: str, base: Path) -> bool:
    ref = ref.rstrip(".,;:")
    return any((b / ref).exists() for b in (ROOT, base))


def problems(text: str, where: str, base: Path = ROOT, markdown: bool = False, code: bool = False) -> list[str]:
    """Every reference in ``text`` that does not resolve, as "where: line N: ..." lines."""
    out = []
    for n, line in enumerate(text.splitlines(), 1):
        plain = _URL.sub(" ", line)
        at = f"{where}: line {n}"
        for m in _OUTSIDE.finditer(plain):
            out.append(f"{at}: {m.group(0)!r} is outside the repository")
        for m in (_DOC_PATH_IN_CODE if code else _DOC_PATH).finditer(plain):
            if not _exists(m.group(1), base):
                out.append(f"{at}: document {m.group(1)!r} is not in the repository")
        for m in _REPO_PATH.finditer(plain):
            ref = m.group(1).rstrip(".,;:")
            if not _exists(ref, ROOT):
                out.append(f"{at}: path {ref!r} is not in the repository")
        names = {m.group(1) for m in _CAPS.finditer(plain)} | {m.group(1) for m in _CAPS_SECTION.finditer(plain)}
        for name in sorted(names):
            if not any((d / f"{name}{ext}").exists() for d in (ROOT, ROOT / "docs") for ext in ("", ".md", ".txt")):
                out.append(f"{at}: names the document {name!r}, which is not in the repository "
                           f"(point to the page in docs/ instead)")
        for m in _SECTION.finditer(plain):
            target = ROOT / m.group(1)
            if target.exists() and not any(re.match(rf"{m.group(2)}\b", h) for h in headings(target)):
                out.append(f"{at}: {m.group(1)} has no section {m.group(2)}")
        if markdown:
            for m in _MD_LINK.finditer(line):
                target = m.group(1)
                if re.match(r"^[a-z]+:", target):
                    continue
                file_part, _, anchor = target.partition("#")
                path = (base / file_part) if file_part else base / Path(where).name
                if file_part and not path.exists():
                    out.append(f"{at}: link to {target!r}: no such file")
                elif anchor and path.suffix == ".md" and anchor not in {slug(h) for h in headings(path)}:
                    out.append(f"{at}: link to {target!r}: no heading with that anchor")
    return out


def _markdown_files() -> list[Path]:
    return [ROOT / "README.md"] + sorted((ROOT / "docs").glob("**/*.md"))


def _source_files() -> list[Path]:
    files = [ROOT / "pyproject.toml", ROOT / ".ci" / "run"]
    for d in REPO_DIRS:
        files += sorted(p for p in (ROOT / d).glob("**/*.py") if "__pycache__" not in p.parts)
    return [f for f in files if f.exists() and f.resolve() != Path(__file__).resolve()]


def test_the_project_pages_exist():
    for page in ("README.md", "docs/conventions.md", "docs/protocols.md", "docs/architecture.md"):
        assert (ROOT / page).is_file(), page


def test_readme_and_docs_references_resolve():
    bad = []
    for f in _markdown_files():
        bad += problems(f.read_text(), str(f.relative_to(ROOT)), f.parent, markdown=True)
    assert not bad, "\n".join(bad)


def test_docstrings_and_comments_reference_only_documents_in_the_repository():
    bad = []
    for f in _source_files():
        bad += problems(f.read_text(), str(f.relative_to(ROOT)), code=True)
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("path", [p for p, _ in PARSERS], ids=[" ".join(p) or "sail-rig" for p, _ in PARSERS])
def test_every_help_text_references_only_documents_in_the_repository(path):
    bad = problems(help_text(path), f"sail-rig {' '.join(path)} --help")
    assert not bad, "\n".join(bad)


def test_the_checker_finds_what_it_must():
    text = ("see the CONVENTIONS document; PROTOCOLS section 2; docs/nowhere.md; /work/shared/x.md;\n"
            "sail_rig/nothing.py; docs/protocols.md section 9; [a](conventions.md#no-such-heading)\n"
            "fine: README.md, docs/conventions.md section 8, sail_rig/config.py, socket://host:1/x.md")
    bad = problems(text, "docs/example.md", ROOT / "docs", markdown=True)
    found = "\n".join(bad)
    for expected in ("'CONVENTIONS'", "'PROTOCOLS'", "'docs/nowhere.md'", "/work/shared/x.md",
                     "'sail_rig/nothing.py'", "no section 9", "no heading with that anchor"):
        assert expected in found, (expected, found)
    assert all("line 3" not in b for b in bad), found


def test_anchor_slugs_follow_github():
    assert slug("8. The run file (HDF5)") == "8-the-run-file-hdf5"
    assert slug("9. Machine-readable results (--json)") == "9-machine-readable-results---json"
