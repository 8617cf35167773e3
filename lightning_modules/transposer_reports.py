"""TransPoser's test report: the per-iteration errors as a table and the paper's convergence plot,
and the attention over views per iteration (the paper's attended-views figure).

Each file is written whole or not at all (:func:`reports.files.atomic_file`): a test run killed
while writing its report leaves the previous complete one."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from lightning.pytorch import LightningModule

from lightning_modules.run_outputs import log_figure, summary_dir, write_json
from reports.figures import LABELS
from reports.files import write_text_atomic, written_figure
from reports.tables import markdown_table


def convergence_table(curves: dict[str, list[float]]) -> str:
    """Markdown table: one row per iteration (0 = the initial estimate), columns T, R, S."""
    names = list(curves)
    return markdown_table(
        ["iteration", *names],
        [
            [t, *(f"{curves[n][t]:.3f}" for n in names)]
            for t in range(len(next(iter(curves.values()))))
        ],
    )


def write_convergence_report(
    module: LightningModule, curves: dict[str, list[float]], title: str
) -> Path | None:
    """Write ``summary/test_convergence.{md,png}`` (rank 0) and log the plot to wandb."""
    if not module.trainer.is_global_zero:
        return None
    folder = summary_dir(module)
    write_text_atomic(folder / "test_convergence.md", f"# {title}\n\n" + convergence_table(curves))
    with written_figure(folder / "test_convergence.png", figsize=(4 * len(curves), 3.2)) as figure:
        axes = figure.subplots(1, len(curves), squeeze=False)[0]
        for axis, (name, values) in zip(axes, curves.items(), strict=True):
            axis.plot(range(len(values)), values, marker="o")
            axis.set_xlabel("iteration")
            axis.set_ylabel(LABELS.get(name, name))
            axis.grid(alpha=0.3)
        figure.suptitle(title)
        figure.tight_layout()
    return log_figure(module, folder / "test_convergence.png", "test/convergence")


def write_attention_report(
    module: LightningModule,
    attention: list[list[float]],
    example_depth: np.ndarray,
    example_attention: np.ndarray,
    title: str,
) -> Path | None:
    """Write ``summary/test_attended_views.png`` (rank 0) and log it to wandb.

    Top: the observed depth of one test trajectory's views, each titled with the attention it got at
    the last iteration. Bottom: the mean attention per view (columns) at every iteration (rows) over
    the test set.

    Args:
        attention: (T, K) mean attention of the last attention layer per iteration and view (rows
            sum to 1 over the views active at that iteration, 0 for views not yet added).
        example_depth: (K, H, W) the example trajectory's observed depth (0 = no object).
        example_attention: (T, K) the example's attention.
    """
    if not module.trainer.is_global_zero:
        return None
    matrix = np.asarray(attention, dtype=float)
    iterations, views = matrix.shape
    path = summary_dir(module) / "test_attended_views.png"
    with written_figure(path, figsize=(max(6.0, 1.6 * views), 2.2 + 0.35 * iterations)) as figure:
        grid = figure.add_gridspec(2, views, height_ratios=[1.6, 0.35 * iterations])
        for k in range(views):
            axis = figure.add_subplot(grid[0, k])
            depth = np.ma.masked_where(example_depth[k] <= 0, example_depth[k])
            axis.imshow(depth, cmap="viridis")
            axis.set_title(f"view {k}: {example_attention[-1, k]:.2f}", fontsize=8)
            axis.axis("off")
        axis = figure.add_subplot(grid[1, :])
        image = axis.imshow(matrix, cmap="magma", vmin=0.0, vmax=1.0, aspect="auto")
        axis.set_xticks(range(views), [f"view {k}" for k in range(views)])
        axis.set_yticks(range(iterations), [str(t + 1) for t in range(iterations)])
        axis.set_ylabel("iteration")
        figure.colorbar(image, ax=axis, label="mean attention")
        figure.suptitle(title)
        figure.tight_layout()
    return log_figure(module, path, "test/attended_views")


def write_score_report(module: LightningModule, calibration: dict, title: str) -> Path | None:
    """Write ``summary/test_score_reliability.png`` (rank 0): the success rate of each score group
    (deciles of the final estimates' scores, best first), with the AUROC and the recommended
    threshold (:func:`metrics.functional.score_calibration.score_calibration`'s ``calibration``),
    and log it to wandb."""
    if not module.trainer.is_global_zero or not calibration["reliability"]:
        return None
    rows = calibration["reliability"]
    path = summary_dir(module) / "test_score_reliability.png"
    with written_figure(path, figsize=(6, 3.4)) as figure:
        axis = figure.subplots()
        axis.bar(range(len(rows)), [row["success_rate"] for row in rows], color="tab:blue")
        axis.set_xticks(
            range(len(rows)), [f"≤{row['score_max']:.2f}" for row in rows], rotation=45, fontsize=7
        )
        axis.axhline(
            calibration["success_rate"], color="gray", linestyle=":", label="all estimates"
        )
        threshold = calibration["threshold"]
        if threshold is not None:
            axis.plot(
                [],
                [],
                " ",
                label=f"score ≤ {threshold['score']:.3f}: {threshold['precision']:.0%} succeed, "
                f"{threshold['accepted']:.0%} kept",
            )
        axis.set(
            xlabel="score group (largest score in it)",
            ylabel=f"fraction with {calibration['success']}",
            ylim=(0, 1),
            title=f"{title}: score AUROC {calibration['auroc']:.2f}",
        )
        axis.legend(fontsize=7)
        axis.grid(alpha=0.3, axis="y")
        figure.tight_layout()
    return log_figure(module, path, "test/score_reliability")


def write_test_reports(
    module: LightningModule, summary: dict, attention_example: tuple | None
) -> None:
    """The test's ``summary/test_errors.json`` (``summary`` with its units), the convergence report,
    the score's calibration (when the summary has one) and, given an example's ``(depth,
    attention)``, the attention report."""
    summary = {
        **summary,
        "units": "T: translation MSE x1e-2, R: Riemannian distance x1e-1 rad, S: Chamfer x1e-3",
    }
    title = f"{summary['category']}: {summary['mode']}"
    write_convergence_report(module, summary["per_iteration"], title=title)
    if "score_calibration" in summary:
        write_score_report(module, summary["score_calibration"], title)
    if attention_example is not None:
        write_attention_report(
            module, summary["attention_per_iteration"], *attention_example, title
        )
    write_json(module, "test_errors.json", summary)
