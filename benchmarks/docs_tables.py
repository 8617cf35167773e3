"""Tables in the docs rendered from committed result files, so that a number cannot drift from the
run that produced it.

A table in a Markdown file under ``docs/`` (or the README) is written between two markers naming its
renderer and its result file (a benchmark's ``--json`` output, committed under ``docs/results/``)::

    <!-- table: multi_start docs/results/multi_start_one_start.json -->
    | start | H | … |
    <!-- end table -->

and the lines between them are exactly what the renderer (the benchmark's own table function,
:data:`RENDERERS`) makes of the file. The check fails naming each table that differs, and
``--write`` renders them again (after a rerun has replaced a result file)::

    python -m benchmarks.docs_tables          # exit 1, naming each table that differs from its file
    python -m benchmarks.docs_tables --write  # rewrite every marked table from its file
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Callable
from pathlib import Path

from benchmarks import (
    convergence_basin,
    multi_start,
    refinement_floor,
    shape_reconstruction,
    time_to_accuracy_report,
)

ROOT = Path(__file__).resolve().parents[1]
DOCUMENTS = ("README.md", "docs/*.md")
"""The Markdown files searched for marked tables (globs relative to the repository root)."""

RENDERERS: dict[str, Callable[[dict], str]] = {
    "multi_start": lambda result: multi_start.table(result["rows"]),
    "convergence_basin": lambda result: convergence_basin.table(result["starts"]),
    "refinement_floor": lambda result: refinement_floor.table(result["latents"]),
    "time_to_accuracy": lambda result: time_to_accuracy_report.summary_table(result["curves"]),
    "shape_reconstruction": lambda result: (
        shape_reconstruction.report(result, argparse.Namespace(**result["arguments"])) + "\n"
    ),
}
"""Renderer name → the table (Markdown, ending in a newline) of a result file's JSON."""

MARKED = re.compile(
    r"^<!-- table: (?P<renderer>\S+) (?P<result>\S+) -->\n(?P<table>.*?)^<!-- end table -->$",
    re.MULTILINE | re.DOTALL,
)


def render(renderer: str, result: str, root: Path, document: Path) -> str:
    """The table ``renderer`` makes of the result file ``result`` (relative to ``root``).

    Raises:
        ValueError: naming ``document`` for an unknown renderer or a missing result file.
    """
    if renderer not in RENDERERS:
        raise ValueError(
            f"{document}: unknown table renderer {renderer!r} (known: {', '.join(RENDERERS)})"
        )
    path = root / result
    if not path.is_file():
        raise ValueError(
            f"{document}: the result file {result} of a {renderer} table does not exist"
        )
    return RENDERERS[renderer](json.loads(path.read_text()))


def documents(root: Path) -> list[Path]:
    return sorted({path for pattern in DOCUMENTS for path in root.glob(pattern)})


def stale_tables(root: Path = ROOT, write: bool = False) -> list[str]:
    """``"<document>: <renderer> <result file>"`` for every marked table that differs from its
    result file; with ``write`` each is rendered again in place (and still listed)."""
    stale = []
    for document in documents(root):
        text = document.read_text()

        def replaced(match: re.Match, document=document) -> str:
            table = render(match["renderer"], match["result"], root, document.relative_to(root))
            if table != match["table"]:
                stale.append(f"{document.relative_to(root)}: {match['renderer']} {match['result']}")
            return (
                f"<!-- table: {match['renderer']} {match['result']} -->\n{table}<!-- end table -->"
            )

        new = MARKED.sub(replaced, text)
        if write and new != text:
            document.write_text(new)
    return stale


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--write", action="store_true", help="rewrite the marked tables from their result files"
    )
    parser.add_argument(
        "--root", type=Path, default=ROOT, help="the repository root (default: this checkout)"
    )
    args = parser.parse_args(argv)
    stale = stale_tables(args.root, args.write)
    for line in stale:
        print(("rewritten: " if args.write else "differs from its result file: ") + line)
    return 0 if args.write or not stale else 1


if __name__ == "__main__":
    sys.exit(main())
