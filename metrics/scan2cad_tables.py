"""The paper's Table 5 (Scan2CAD alignment accuracy on ScanNet) from benchmark results, as Markdown.

    python -m metrics.scan2cad_tables --annotations full_annotations.json \\
        --appearances cad_appearances.json --predictions-center DIR_A \\
        --predictions-no-center DIR_B [--out table5.md] [--json OUT.json]

runs :func:`metrics.scan2cad_benchmark.evaluate` on ``DIR_A`` with the reference ground truth (with
``Translate(−center)``) and on ``DIR_B`` without it (``metrics.scan2cad_predictions`` writes both),
and prints (or writes) one column per convention:

- rows: the paper's four classes (cabinet, chair, display, table), then the other benchmark classes
  that have ground truth in some column, in ``SCAN2CAD_CLASS_NAMES`` order (``other`` last);
- **class average**: ``BenchmarkResult.accuracies()``, the mean of the per-class accuracies over
  every class with ground truth, ``other`` included;
- **paper class average**: the mean over cabinet, chair, display and table only, the average the
  paper reports (its 59.3 is the mean of its four columns 45.4, 91.2, 45.0, 55.7); ``-`` unless all
  four have ground truth;
- **instance average**: fitting / all ground-truth alignments, all classes.

Cells are percent with one decimal; ``-`` where a class has no ground truth in that column.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path

from metrics.functional.alignment import SCAN2CAD_CLASS_NAMES
from metrics.scan2cad_benchmark import BenchmarkResult, evaluate
from reports.tables import markdown_table

PAPER_CLASSES = ("cabinet", "chair", "display", "table")
"""The classes of the paper's Table 5, in its column order."""

CENTER_LABEL, NO_CENTER_LABEL = "with center", "no center"


def _percent(value: float) -> str:
    return "-" if math.isnan(value) else f"{100 * value:.1f}"


def table5_rows(results: Mapping[str, BenchmarkResult]) -> list[tuple[str, list[float]]]:
    """``(row name, [fraction per result])`` of the table (module docstring); NaN where
    undefined."""
    per_class = {
        label: dict(zip(SCAN2CAD_CLASS_NAMES, r.accuracies()["per_class"].tolist(), strict=True))
        for label, r in results.items()
    }
    others = [
        name
        for name in SCAN2CAD_CLASS_NAMES
        if name not in PAPER_CLASSES and any(r.total[name] > 0 for r in results.values())
    ]
    rows = [
        (name, [per_class[label][name] for label in results]) for name in (*PAPER_CLASSES, *others)
    ]
    averages = {label: r.accuracies() for label, r in results.items()}
    paper = [
        math.fsum(values) / len(values) if not any(math.isnan(v) for v in values) else math.nan
        for values in ([per_class[label][name] for name in PAPER_CLASSES] for label in results)
    ]
    rows.append(("class average", [float(averages[label]["class_average"]) for label in results]))
    rows.append(("paper class average", paper))
    rows.append(
        ("instance average", [float(averages[label]["instance_average"]) for label in results])
    )
    return rows


def table5_markdown(results: Mapping[str, BenchmarkResult]) -> str:
    """Table 5 as Markdown: a caption line, then one row per class and average, one column per
    result.

    Args:
        results: label → result, e.g. ``{"with center": r1, "no center": r2}``; all with the same
            thresholds.

    Raises:
        ValueError: for no results or results with different thresholds.
    """
    if not results:
        raise ValueError("no benchmark results to tabulate")
    thresholds = {r.thresholds for r in results.values()}
    if len(thresholds) != 1:
        raise ValueError(
            f"the results were scored with different thresholds: {sorted(map(str, thresholds))}"
        )
    t = thresholds.pop()
    caption = (
        "Scan2CAD alignment accuracy (%) on ScanNet: an alignment fits when its translation error "
        f"is <= {t.translation} m, rotation error <= {t.rotation} deg and scale error <= {t.scale} "
        "%. Class average: mean of the per-class accuracies over the classes with ground truth, "
        f"'other' included; paper class average: mean over {', '.join(PAPER_CLASSES)} (the paper's "
        "average); instance average: fits / ground-truth alignments. '-': no ground truth."
    )
    labels = list(results)
    rows = [[name, *(_percent(v) for v in values)] for name, values in table5_rows(results)]
    return f"{caption}\n\n" + markdown_table(
        ["class", *labels], rows, align="l" + "r" * len(labels)
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point: prints the table or writes it to ``--out``; returns the exit
    status."""
    parser = argparse.ArgumentParser(
        prog="python -m metrics.scan2cad_tables",
        description="The paper's Table 5 for both center conventions.",
    )
    parser.add_argument("--annotations", required=True, type=Path, help="full_annotations.json")
    parser.add_argument("--appearances", required=True, type=Path, help="cad_appearances.json")
    parser.add_argument(
        "--predictions-center",
        required=True,
        type=Path,
        help="folder of <id_scan>.csv written with use_center=True",
    )
    parser.add_argument(
        "--predictions-no-center",
        required=True,
        type=Path,
        help="folder of <id_scan>.csv written with use_center=False",
    )
    parser.add_argument(
        "--out", type=Path, help="write the Markdown table here instead of printing it"
    )
    parser.add_argument("--json", type=Path, help="write {label: result} as JSON here")
    args = parser.parse_args(argv)
    runs = {
        CENTER_LABEL: (args.predictions_center, True),
        NO_CENTER_LABEL: (args.predictions_no_center, False),
    }
    try:
        results = {
            label: evaluate(args.annotations, args.appearances, folder, use_center=use_center)
            for label, (folder, use_center) in runs.items()
        }
    except (OSError, ValueError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    table = table5_markdown(results)
    if args.out is None:
        print(table, end="")
    else:
        args.out.write_text(table)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(
            json.dumps({label: r.to_dict() for label, r in results.items()}, indent=2) + "\n"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
