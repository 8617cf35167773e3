"""Every reference in the repository's text files points inside the repository, at something that
exists.

Scanned: the repository's files (``git ls-files``, tracked plus untracked-but-not-ignored, so a file
is checked before it is committed) named ``*.py``, ``*.md``, ``*.yaml``, ``*.toml``, ``Makefile``
and ``.ci/run``. Three checks, reported together with ``file:line``:

1. **No documents outside the repository**: the private design and format briefs and the folder of
   background material that the project was written from are not shipped, so nothing may cite them
   (the patterns are :data:`EXTERNAL_PATTERNS`).
2. **Repo-relative paths exist**: a token that starts with a top-level folder (:data:`TOP_FOLDERS`)
   and ends in ``.md``, ``.py`` or ``.yaml`` must name a file of the repository; a ``path.py::name``
   must also name a function or class that file defines. Patterns and placeholders
   (with ``*``, ``<``, ``{``, ``...`` or ``…``) are skipped, and so is a path that continues another
   one (a run folder's copy of a document under ``outputs/``).
3. **Markdown links resolve**: ``[text](target)`` in ``docs/*.md`` and ``README.md``, relative to
   the document, to a file or folder of the repository (web links and ``#anchors`` are skipped).

Pure Python: no torch import.
"""

from __future__ import annotations

import posixpath
import re
import shutil
import subprocess
from collections.abc import Callable
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

TOP_FOLDERS = (
    "docs",
    "configs",
    "tests",
    "geometry",
    "shapes",
    "networks",
    "metrics",
    "datamodules",
    "estimation",
    "lightning_modules",
    "benchmarks",
)
PATH_SUFFIXES = ("md", "py", "yaml")
SCANNED_SUFFIXES = (".py", ".md", ".yaml", ".toml")
SCANNED_NAMES = ("Makefile", ".ci/run")
LINK_DOCUMENTS = re.compile(r"(docs/[^/]+\.md|README\.md)")

# Built from pieces so that this file does not match its own patterns.
EXTERNAL_PATTERNS = tuple(
    re.escape(text)
    for text in (
        "DESIGN" + ".md",
        "FORMATS" + ".md",
        "/work/" + "shared",
        "../" + "shared",
        "shared/" + "paper",
    )
)
EXTERNAL = re.compile("|".join(EXTERNAL_PATTERNS))

# A path: not preceded by a path character (so the tail of ``outputs/<run>/docs/<name>.md`` is no
# path), a top-level folder, then anything up to the first ``.md``/``.py``/``.yaml`` that is not
# followed by a word character or ``.word`` (``x.md.bak``, ``x.pyc`` are not references to ``x.md``,
# ``x.py``).
PATH_TOKEN = re.compile(
    r"(?<![\w./\-])"
    r"(?P<path>(?:"
    + "|".join(TOP_FOLDERS)
    + r")/[^\s'\"`()\[\],;|]*?\.(?:"
    + "|".join(PATH_SUFFIXES)
    + r"))"
    r"(?![\w\-]|\.\w)(?:::(?P<name>\w+))?"
)
PATTERN_CHARACTERS = ("*", "<", "{", "...", "…")  # globs, placeholders, elisions
MARKDOWN_LINK = re.compile(r"\[[^\]]*\]\((?P<target>[^)\s]+)(?:\s+\"[^\"]*\")?\)")


def repository_files(root: Path = ROOT) -> set[str] | None:
    """Repo-relative POSIX paths of the tracked and untracked-but-not-ignored files that exist on
    disk, or None when ``root`` is not a git work tree."""
    if shutil.which("git") is None:
        return None
    result = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=root,
        capture_output=True,
        check=False,
    )
    if result.returncode != 0:
        return None
    names = {name for name in result.stdout.decode().split("\0") if name}
    return {name for name in names if (root / name).is_file()}


def folders_of(files: set[str]) -> set[str]:
    """Every folder that holds at least one of ``files`` (repo-relative, no trailing slash)."""
    folders = set()
    for name in files:
        parts = name.split("/")[:-1]
        folders.update("/".join(parts[:i]) for i in range(1, len(parts) + 1))
    return folders


def defines(source: str, name: str) -> bool:
    """Whether Python ``source`` defines a function or class ``name`` (at any indentation)."""
    return (
        re.search(rf"^\s*(?:async\s+def|def|class)\s+{re.escape(name)}\b", source, re.MULTILINE)
        is not None
    )


def is_scanned(name: str) -> bool:
    return (
        name.endswith(SCANNED_SUFFIXES)
        or name in SCANNED_NAMES
        or name.rsplit("/", 1)[-1] == "Makefile"
    )


def scan_text(
    text: str, name: str, files: set[str], read: Callable[[str], str] | None = None
) -> list[str]:
    """The offending references of one file's ``text`` as ``"name:line: message"``.

    Args:
        text: the file's contents. name: its repo-relative path (for messages and relative links).
        files: the repository's files (repo-relative POSIX paths) that references may point at.
        read: returns a repository file's text, to check ``path.py::name`` references (None: not
            checked).
    """
    folders = folders_of(files)
    check_links = LINK_DOCUMENTS.fullmatch(name) is not None
    base = posixpath.dirname(name)
    offenders = []
    for number, line in enumerate(text.splitlines(), start=1):
        where = f"{name}:{number}"
        for match in EXTERNAL.finditer(line):
            offenders.append(
                f"{where}: refers to {match.group(0)!r}, a document outside the repository"
            )
        for match in PATH_TOKEN.finditer(line):
            path = match.group("path")
            if any(c in path for c in PATTERN_CHARACTERS):
                continue
            if path not in files:
                offenders.append(f"{where}: path {path!r} does not exist in the repository")
            elif (
                match.group("name")
                and read is not None
                and not defines(read(path), match.group("name"))
            ):
                offenders.append(f"{where}: {path} defines no {match.group('name')!r}")
        if not check_links:
            continue
        for match in MARKDOWN_LINK.finditer(line):
            target = match.group("target")
            if "://" in target or target.startswith(("mailto:", "#")):
                continue
            target = target.split("#", 1)[0]
            if not target or any(c in target for c in PATTERN_CHARACTERS):
                continue
            resolved = posixpath.normpath(posixpath.join(base, target))
            if resolved == ".." or resolved.startswith("../") or target.startswith("/"):
                offenders.append(f"{where}: link {target!r} leaves the repository")
            elif resolved not in files and resolved not in folders:
                offenders.append(f"{where}: link {target!r} (→ {resolved}) does not resolve")
    return offenders


def test_scanner_reports_bad_references_and_nothing_else():
    # the bad references are built from pieces so that the repository scan below does not report
    # them
    doc, external, moved, missing = (
        "docs/" + "guide.md",
        "DESIGN" + ".md",
        "geometry/" + "crops_old.py",
        "missing.md",
    )
    tested = "tests/" + "test_example.py"
    sources = {tested: "class TestThing:\n    def test_x(self):\n        pass\n"}
    files = {
        doc,
        "docs/conventions.md",
        "docs/design_notes.md",
        "configs/transposer_tiny.yaml",
        "geometry/rotations.py",
        "README.md",
        *sources,
    }
    text = "\n".join(
        [
            f"See {external} for the brief.",  # 1: external
            # 2: fine
            f"See docs/conventions.md and `{tested}::test_x`, `{tested}::TestThing`.",
            # 3: fine
            "Config `configs/transposer_tiny.yaml`, ablations `configs/ablations/<variant>.yaml`.",
            # 4
            "At outputs/demo/docs/summary.md, configs/*.yaml, f'tests/{name}.py', configs/....yaml",
            # 5: two
            f"Moved: {moved}, see [notes](design_notes.md#first-step) and [x]({missing}).",
            # 6: one
            "Web [link](https://example.org/docs/a.md), [anchor](#top), [up](../../outside.md).",
            # 7: fine
            "Backup docs/conventions.md.bak is none; geometry/rotations.py. ends a sentence.",
        ]
    )
    assert scan_text(text, doc, files, sources.get) == [
        f"{doc}:1: refers to {external!r}, a document outside the repository",
        f"{doc}:5: path {moved!r} does not exist in the repository",
        f"{doc}:5: link {missing!r} (→ docs/{missing}) does not resolve",
        f"{doc}:6: link '../../outside.md' leaves the repository",
    ]
    # links are checked in docs/*.md and README.md only; paths and external documents in every file
    assert scan_text(f"[x]({missing})", "networks/deepddf.py", files) == []
    assert len(scan_text("``/work/" + "shared/x``", "networks/deepddf.py", files)) == 1
    assert len(scan_text(f"see ``{moved}``", "networks/deepddf.py", files)) == 1
    assert scan_text(f"`{tested}::test_y`", "README.md", files, sources.get) == [
        f"README.md:1: {tested} defines no 'test_y'"
    ]


def test_repository_references_stay_inside_the_repository_and_resolve():
    files = repository_files()
    if files is None:
        pytest.skip("not a git work tree: the repository's file list is unknown")

    def read(name: str) -> str:
        return (ROOT / name).read_text(encoding="utf-8", errors="replace")

    offenders = []
    for name in sorted(files):
        if is_scanned(name):
            offenders += scan_text(read(name), name, files, read)
    assert not offenders, f"{len(offenders)} bad references:\n" + "\n".join(offenders)
