"""Figures with one panel per test metric (T, R, S), for the demo report and the time-to-accuracy
benchmark."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from lightning_modules.run_outputs import written_figure
from lightning_modules.transposer_reports import LABELS

METRICS = ("T", "R", "S")
"""The test report's metrics, in the paper's order."""
AXIS_LABELS = {**LABELS, "T": "translation MSE (×10⁻² m²)"}
"""Axis labels of the metric panels: the test report's, with the translation error's unit."""


def write_metric_panels(
    path: Path, title: str, figsize: tuple[float, float], draw: Callable[[object, str], None]
) -> Path:
    """A PNG at ``path`` with one panel per metric of :data:`METRICS` side by side: ``draw(axis,
    metric)`` plots into each (lines with labels) and sets its x axis; the y label, a grid, the
    legend (first panel) and the ``title`` are added here; the file is written whole or not at
    all."""
    with written_figure(path, figsize=figsize) as figure:
        axes = figure.subplots(1, len(METRICS))
        for axis, metric in zip(axes, METRICS, strict=True):
            draw(axis, metric)
            axis.set_ylabel(AXIS_LABELS[metric])
            axis.grid(alpha=0.3)
        axes[0].legend(fontsize=8)
        figure.suptitle(title)
        figure.tight_layout()
    return Path(path)
