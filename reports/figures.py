"""Figures of the estimation metrics: one panel per test metric (T, R, S), for the demo report and
the time-to-accuracy benchmark, and a trajectory's network inputs as one image."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from reports.files import written_figure

LABELS = {
    "T": "translation MSE (×10⁻²)",
    "R": "rotation, Riemannian (×10⁻¹ rad)",
    "S": "shape, Chamfer (×10⁻³)",
}
"""The test report's axis labels of the metrics (their units as the tables print them)."""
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


def input_panel(observed: np.ndarray, predicted: np.ndarray, difference: np.ndarray) -> np.ndarray:
    """One trajectory's network inputs as an image: a row per view, columns observed | predicted |
    difference.

    Args:
        observed, predicted, difference: (K, C, h, w) the crops of one sample (C = 4: surface map in
            the estimated object frame + mask, coloured as ``xyz + 0.5``; C = 2: depth + mask, grey,
            scaled by the largest observed depth). Pixels outside a crop's mask are white.

    Returns:
        (K·h, 3·w, 3) float image in [0, 1].
    """
    rows = []
    depth_scale = max(float(np.abs(observed[:, 0]).max()), 1e-6)
    for views in zip(observed, predicted, difference, strict=True):
        cells = []
        for image in views:
            values, mask = image[:-1], image[-1] > 0.5
            colour = (
                values + 0.5
                if values.shape[0] == 3
                else np.repeat(values / depth_scale + 0.5, 3, axis=0)
            )
            cells.append(np.where(mask[None], np.clip(colour, 0.0, 1.0), 1.0).transpose(1, 2, 0))
        rows.append(np.concatenate(cells, axis=1))
    return np.concatenate(rows, axis=0)
