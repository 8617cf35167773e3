"""Tables in the docs rendered from committed result files, so that a number cannot drift from the
run that produced it.

A table in a Markdown file under ``docs/`` (or the README) is written between two markers naming its
renderer and its result files (a benchmark's ``--json`` output or a run's summary file, committed
under ``docs/results/``; most renderers take one file, some several)::

    <!-- table: multi_start docs/results/multi_start_one_start.json -->
    | start | H | … |
    <!-- end table -->

and the lines between them are exactly what the renderer (the benchmark's own table function,
:data:`SINGLE` and :data:`MANY`) makes of the files. The check fails naming each table that
differs, and ``--write`` renders them again (after a rerun has replaced a result file)::

    python -m benchmarks.docs_tables          # exit 1, naming each table that differs from its file
    python -m benchmarks.docs_tables --write  # rewrite every marked table from its file

In docs/benchmarks.md (:data:`GENERATED_ONLY`) every table must be a marked one: the check also
names each table there that no marker renders.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Callable
from pathlib import Path

from benchmarks import (
    chamfer_speed,
    classical_speed,
    convergence_basin,
    deepddf_latents,
    deepddf_speed,
    multi_start,
    refinement_floor,
    render_throughput,
    run_tables,
    shape_reconstruction,
    time_to_accuracy_report,
    transposer_speed,
)

ROOT = Path(__file__).resolve().parents[1]
DOCUMENTS = ("README.md", "docs/*.md")
"""The Markdown files searched for marked tables (globs relative to the repository root)."""

SINGLE: dict[str, Callable[[dict], str]] = {
    "multi_start": lambda result: multi_start.table(result["rows"]),
    "convergence_basin": lambda result: convergence_basin.table(result["starts"]),
    "refinement_floor": lambda result: refinement_floor.table(result["latents"]),
    "time_to_accuracy": lambda result: time_to_accuracy_report.summary_table(result["curves"]),
    "shape_reconstruction": lambda result: shape_reconstruction.report(
        result, argparse.Namespace(**result["arguments"])
    ),
    "classical_speed": classical_speed.table,
    "deepddf_speed": lambda result: deepddf_speed.format_table(
        [deepddf_speed.Result(**row) for row in result["results"]]
    ),
    "chamfer_speed": chamfer_speed.report,
    "render_throughput": lambda result: render_throughput.table(result["rows"]),
    "deepddf_latents": deepddf_latents.table,
    "deepddf_test": run_tables.deepddf_test_table,
    "deepddf_validation": run_tables.deepddf_validation_table,
}
"""Renderer name → the table (Markdown) of one result file's JSON."""

MANY: dict[str, Callable[[list[dict]], str]] = {
    "test_errors": run_tables.test_errors_tables,
    "transposer_speed": lambda results: transposer_speed.format_table(
        [transposer_speed.Result(**row) for result in results for row in result["results"]]
    ),
}
"""Renderer name → the table (Markdown) of one or more result files' JSON, in the marker's order."""

MARKED = re.compile(
    r"^<!-- table: (?P<renderer>\S+) (?P<results>\S+(?: \S+)*?) -->\n"
    r"(?P<table>.*?)^<!-- end table -->$",
    re.MULTILINE | re.DOTALL,
)


def render(renderer: str, results: list[str], root: Path, document: Path) -> str:
    """The table ``renderer`` makes of the result files ``results`` (relative to ``root``), ending
    in a newline.

    Raises:
        ValueError: naming ``document`` for an unknown renderer, a missing result file, or several
            files for a renderer of one.
    """
    if renderer not in SINGLE and renderer not in MANY:
        known = ", ".join([*SINGLE, *MANY])
        raise ValueError(f"{document}: unknown table renderer {renderer!r} (known: {known})")
    loaded = []
    for result in results:
        path = root / result
        if not path.is_file():
            raise ValueError(
                f"{document}: the result file {result} of a {renderer} table does not exist"
            )
        loaded.append(json.loads(path.read_text()))
    if renderer in MANY:
        return MANY[renderer](loaded).rstrip("\n") + "\n"
    if len(loaded) != 1:
        raise ValueError(
            f"{document}: a {renderer} table renders one result file, the marker names "
            f"{len(loaded)}: {' '.join(results)}"
        )
    return SINGLE[renderer](loaded[0]).rstrip("\n") + "\n"


GENERATED_ONLY = ("docs/benchmarks.md",)
"""Documents whose every table must be a marked, generated one."""


def unmarked_tables(text: str) -> list[int]:
    """1-based line numbers where a Markdown table starts outside the markers (a line starting with
    ``|`` after a line that does not)."""
    inside = False
    starts = []
    previous_is_table = False
    for number, line in enumerate(text.split("\n"), start=1):
        if line.startswith("<!-- table: "):
            inside = True
        elif line.startswith("<!-- end table -->"):
            inside = False
        is_table = line.lstrip().startswith("|")
        if is_table and not previous_is_table and not inside:
            starts.append(number)
        previous_is_table = is_table
    return starts


def documents(root: Path) -> list[Path]:
    return sorted({path for pattern in DOCUMENTS for path in root.glob(pattern)})


def stale_tables(root: Path = ROOT, write: bool = False) -> list[str]:
    """``"<document>: <renderer> <result files>"`` for every marked table that differs from its
    result file; with ``write`` each is rendered again in place (and still listed)."""
    stale = []
    for document in documents(root):
        text = document.read_text()

        def replaced(match: re.Match, document=document) -> str:
            named = f"{match['renderer']} {match['results']}"
            table = render(
                match["renderer"], match["results"].split(" "), root, document.relative_to(root)
            )
            if table != match["table"]:
                stale.append(f"{document.relative_to(root)}: {named}")
            return f"<!-- table: {named} -->\n{table}<!-- end table -->"

        new = MARKED.sub(replaced, text)
        if write and new != text:
            document.write_text(new)
    return stale


def hand_made_tables(root: Path = ROOT) -> list[str]:
    """``"<document>:<line>"`` of every table in :data:`GENERATED_ONLY` that no marker renders."""
    return [
        f"{name}:{line}"
        for name in GENERATED_ONLY
        if (root / name).is_file()
        for line in unmarked_tables((root / name).read_text())
    ]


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
    unmarked = hand_made_tables(args.root)
    for line in unmarked:
        print(f"a table without a result file (mark it, or move it out): {line}")
    return 0 if (args.write or not stale) and not unmarked else 1


if __name__ == "__main__":
    sys.exit(main())
