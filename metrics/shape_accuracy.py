"""``ShapeAccuracy``: the project's stand-in for the paper's Table 4 shape accuracy, per class.

Not ELLIPSDF's definition, which could not be found: :mod:`metrics.functional.shape_accuracy` says
what was looked for and what is computed instead.
"""

from __future__ import annotations

from typing import Any

import torch
from torchmetrics import Metric

from metrics.functional._common import check_choice
from metrics.functional.alignment import (
    SCAN2CAD_CLASS_NAMES,
    ClassInput,
    accuracy_from_counts,
    class_indices,
)
from metrics.functional.chamfer import DEFAULT_CHUNK_SIZE, SEARCHES, PointsInput, Search
from metrics.functional.shape_accuracy import (
    SHAPE_THRESHOLDS,
    ShapeThresholds,
    shape_counts,
    shape_errors,
)


class ShapeAccuracy(Metric):
    """Fraction of objects whose shape is accurate (F-score at τ = 0.05 m ≥ 0.5), per class.

    Clouds are in scan coordinates, in metres: the estimated shape placed by its estimated pose, the
    ground-truth CAD model by its annotation (:mod:`metrics.functional.shape_accuracy`).

    States (all sum-reduced across processes, (C,) per class in ``SCAN2CAD_CLASS_NAMES`` order, C =
    9): ``good`` and ``total`` counts, ``chamfer_sum`` and ``f_score_sum`` (float64).

    Args:
        thresholds: τ in metres and the F-score an accurate object reaches.
        chunk_size, search: the nearest-neighbour search (:mod:`metrics.functional.chamfer`).

    Update:
        ``preds``, ``target``: B clouds each, lists of (N_i, 3) tensors or padded (B, N, 3) tensors
        with ``preds_lengths`` / ``target_lengths`` (B,); ``classes``: B ShapeNet synset ids or (B,)
        indices.

    Compute:
        ``{"class_average", "instance_average", "per_class" (C,)}`` accuracies (fractions, as
        ``accuracy_from_counts``: NaN for classes without objects, left out of the class average),
        plus ``"chamfer"`` (C,) mean Chamfer distance in metres and ``"f_score"`` (C,) mean F-score
        per class (NaN without objects).

    Example:
        >>> metric = ShapeAccuracy()
        >>> metric.update([torch.tensor([[0.0, 0.0, 0.04]])], [torch.zeros(1, 3)], ["03001627"])
        >>> metric.update([torch.tensor([[0.0, 0.0, 0.06]])], [torch.zeros(1, 3)], ["03001627"])
        >>> result = metric.compute()
        >>> chair = SCAN2CAD_CLASS_NAMES.index("chair")
        >>> float(result["per_class"][chair]), round(float(result["chamfer"][chair]), 6)
        (0.5, 0.1)
    """

    full_state_update = False
    is_differentiable = False
    higher_is_better = True
    plot_lower_bound = 0.0
    plot_upper_bound = 1.0

    good: torch.Tensor
    total: torch.Tensor
    chamfer_sum: torch.Tensor
    f_score_sum: torch.Tensor

    def __init__(
        self,
        thresholds: ShapeThresholds = SHAPE_THRESHOLDS,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        search: Search = "auto",
        **kwargs: Any,
    ):
        super().__init__(**kwargs)
        check_choice(search, SEARCHES, "search")
        if chunk_size < 1:
            raise ValueError(f"chunk_size must be positive, got {chunk_size}")
        self.thresholds = thresholds
        self.chunk_size = chunk_size
        self.search = search
        size = len(SCAN2CAD_CLASS_NAMES)
        self.add_state("good", torch.zeros(size, dtype=torch.long), dist_reduce_fx="sum")
        self.add_state("total", torch.zeros(size, dtype=torch.long), dist_reduce_fx="sum")
        self.add_state("chamfer_sum", torch.zeros(size, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("f_score_sum", torch.zeros(size, dtype=torch.float64), dist_reduce_fx="sum")

    def update(
        self,
        preds: PointsInput,
        target: PointsInput,
        classes: ClassInput,
        preds_lengths: torch.Tensor | None = None,
        target_lengths: torch.Tensor | None = None,
    ) -> None:
        """Add a batch of paired clouds (shapes in the class docstring)."""
        chamfer, f_score = shape_errors(
            preds,
            target,
            self.thresholds.distance,
            preds_lengths=preds_lengths,
            target_lengths=target_lengths,
            chunk_size=self.chunk_size,
            search=self.search,
        )
        good, total = shape_counts(f_score, classes, self.thresholds)
        index = class_indices(classes, len(f_score)).to(self.good.device)
        self.good += good.to(self.good.device)
        self.total += total.to(self.total.device)
        self.chamfer_sum.index_add_(0, index, chamfer.detach().to(self.chamfer_sum))
        self.f_score_sum.index_add_(0, index, f_score.detach().to(self.f_score_sum))

    def compute(self) -> dict[str, torch.Tensor]:
        """Accuracies (fractions) and per-class mean Chamfer distance and F-score."""
        count = self.total.to(self.chamfer_sum)
        mean = torch.where(self.total > 0, count.reciprocal(), torch.nan)
        return {
            **accuracy_from_counts(self.good, self.total),
            "chamfer": self.chamfer_sum * mean,
            "f_score": self.f_score_sum * mean,
        }
