"""Tables of what ``python cli.py test`` writes into a run's ``summary/``, for the docs' generated
tables (:mod:`benchmarks.docs_tables`): a TransPoser-family test's ``test_errors.json`` and a
DeepDDF test's ``test_chamfer.json``, each committed under ``docs/results/`` as the run wrote it."""

from __future__ import annotations

import statistics

from app.demo_report import comparison_table, confidence_table, success_table
from reports.tables import markdown_table


def test_label(report: dict) -> str:
    """A test's name in a table: its mode, and the pose refinement's steps when it ran one."""
    steps = report.get("start", {}).get("refinement", {}).get("steps", 0)
    return report["mode"] + (f" + {steps} refinement steps" if steps else "")


def test_errors_tables(reports: list[dict]) -> str:
    """Markdown: the per-iteration T, R, S of each test (a column per test), then after the last
    iteration the median rotation error and success rates, then the score's AUROCs."""
    labelled = {test_label(report): report for report in reports}
    if len(labelled) != len(reports):
        raise ValueError(f"two of the tests share a label: {[test_label(r) for r in reports]}")
    return "\n".join(
        [
            comparison_table({name: r["per_iteration"] for name, r in labelled.items()}),
            success_table(labelled),
            confidence_table(labelled),
        ]
    )


def deepddf_test_table(result: dict) -> str:
    """Markdown: a DeepDDF test's squared Chamfer distance (×10⁻³) over its test shapes."""
    values = [1e3 * value for value in result["per_instance"].values()]
    return markdown_table(
        ["test shapes", "mean", "median", "min", "max"],
        [
            [
                len(values),
                f"{statistics.fmean(values):.2f}",
                f"{statistics.median(values):.2f}",
                f"{min(values):.2f}",
                f"{max(values):.2f}",
            ]
        ],
    )


def deepddf_validation_table(result: dict) -> str:
    """Markdown: a DeepDDF validation's mean inverse-distance error with the learned latents and
    with the mean latent, their ratio, and the normal error (one line of its
    ``val_history.jsonl``)."""
    learned = result["val/inverse_depth_l1"]
    mean = result["val/inverse_depth_l1_mean_shape"]
    return markdown_table(
        ["inverse-distance L1, learned latents", "mean latent", "ratio", "normal error (°)"],
        [
            [
                f"{learned:.4f}",
                f"{mean:.4f}",
                f"{learned / mean:.2f}",
                f"{result['val/normal_error_deg']:.1f}",
            ]
        ],
    )
