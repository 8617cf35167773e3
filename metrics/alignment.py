"""``AlignmentAccuracy``: Scan2CAD alignment accuracy per class, class average and instance
average."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch
from torchmetrics import Metric

from metrics.functional.alignment import (
    SCAN2CAD_CLASS_NAMES,
    SCAN2CAD_THRESHOLDS,
    AlignmentThresholds,
    ClassInput,
    accuracy_from_counts,
    alignment_counts,
)
from metrics.functional.rotation import RotationInput, SymmetryInput


class AlignmentAccuracy(Metric):
    """Fraction of objects whose pose fits Scan2CAD's thresholds (0.20 m, 20°, 20 %), per class.

    Each prediction is paired with its own ground truth (the paper's ScanNet evaluation, objects
    given); the rotation error is the exact symmetry-aware one. The official benchmark's matching of
    unpaired predictions is ``python -m metrics.scan2cad_benchmark``. Definitions:
    :mod:`metrics.functional.alignment`.

    States: ``good`` and ``total``, (C,) counts per class in ``SCAN2CAD_CLASS_NAMES`` order (C = 9),
    sum-reduced across processes.

    Args:
        thresholds: the fit thresholds (Scan2CAD's by default).

    Update:
        ``preds``, ``target``: mappings with ``"translation"`` (B, 3) in metres, ``"rotation"`` ((B,
        3, 3), (B, 4) unit quaternions or a ``(d_g, d_r)`` pair) and ``"scale"`` (B, 3);
        ``classes``: B ShapeNet synset ids or (B,) class indices; ``symmetry``: Scan2CAD label(s) of
        the objects.

    Compute:
        ``{"class_average": scalar, "instance_average": scalar, "per_class": (C,)}``, fractions;
        classes without ground truth are NaN and left out of the class average.

    Example:
        >>> identity = torch.eye(3).expand(2, 3, 3)
        >>> target = {"translation": torch.zeros(2, 3), "rotation": identity,
        ...           "scale": torch.ones(2, 3)}
        >>> metric = AlignmentAccuracy()
        >>> moved = torch.tensor([[0.1, 0, 0], [0.3, 0, 0]])
        >>> metric.update({**target, "translation": moved}, target, ["03001627", "03001627"])
        >>> scaled = torch.full((2, 3), 1.1)
        >>> metric.update({**target, "scale": scaled}, target, ["04379243", "03337140"])
        >>> result = metric.compute()
        >>> [round(float(result[key]), 4) for key in ("class_average", "instance_average")]
        [0.8333, 0.75]
        >>> dict(zip(SCAN2CAD_CLASS_NAMES, result["per_class"].tolist()))["chair"]
        0.5
    """

    full_state_update = False
    is_differentiable = False
    higher_is_better = True
    plot_lower_bound = 0.0
    plot_upper_bound = 1.0

    good: torch.Tensor
    total: torch.Tensor

    def __init__(self, thresholds: AlignmentThresholds = SCAN2CAD_THRESHOLDS, **kwargs: Any):
        super().__init__(**kwargs)
        self.thresholds = thresholds
        size = len(SCAN2CAD_CLASS_NAMES)
        self.add_state("good", torch.zeros(size, dtype=torch.long), dist_reduce_fx="sum")
        self.add_state("total", torch.zeros(size, dtype=torch.long), dist_reduce_fx="sum")

    def update(
        self,
        preds: Mapping[str, torch.Tensor | RotationInput],
        target: Mapping[str, torch.Tensor | RotationInput],
        classes: ClassInput,
        symmetry: SymmetryInput = None,
    ) -> None:
        """Add a batch of paired poses (shapes in the class docstring)."""
        good, total = alignment_counts(preds, target, classes, symmetry, self.thresholds)
        self.good += good.to(self.good.device)
        self.total += total.to(self.total.device)

    def compute(self) -> dict[str, torch.Tensor]:
        """Class average, instance average and per-class accuracy (fractions)."""
        return accuracy_from_counts(self.good, self.total)
