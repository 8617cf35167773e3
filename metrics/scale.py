"""``ScaleError``: Scan2CAD's scale error or the per-axis ratio error, as a ``Metric``."""

from __future__ import annotations

from typing import Any

import torch

from metrics._per_sample import PerSampleMetric
from metrics.functional._common import Reduction, check_choice
from metrics.functional.scale import SCALE_KINDS, ScaleKind, scale_error


class ScaleError(PerSampleMetric):
    """Scale error: ``"scan2cad"`` ``100·|mean(s / s_gt) − 1|`` (percent) or ``"ratio"`` per axis.

    See :func:`metrics.functional.scale.scale_error`.

    Args:
        kind: ``"scan2cad"`` (scalar per sample) or ``"ratio"`` (``|s / s_gt − 1|``, (3,) per
            sample).
        reduction: ``"mean"`` (default), ``"median"`` or ``"none"`` (all per-sample errors).

    Update:
        ``preds``, ``target``: (B, 3) scales, ``target`` positive.

    Example:
        >>> metric = ScaleError(kind="ratio")
        >>> metric.update(torch.tensor([[1.5, 1.0, 1.0]]), torch.ones(1, 3))
        >>> metric.update(torch.tensor([[0.5, 1.0, 1.25]]), torch.ones(1, 3))
        >>> metric.compute()
        tensor([0.5000, 0.0000, 0.1250])
    """

    error_sum: torch.Tensor
    error_values: list[torch.Tensor]

    def __init__(self, kind: ScaleKind = "scan2cad", reduction: Reduction = "mean", **kwargs: Any):
        check_choice(kind, SCALE_KINDS, "kind")
        super().__init__({"error": (3,) if kind == "ratio" else ()}, reduction, **kwargs)
        self.kind = kind

    def update(self, preds: torch.Tensor, target: torch.Tensor) -> None:
        """Add a batch of (B, 3) scales."""
        self._accumulate(error=scale_error(preds, target, self.kind, reduction="none"))

    def compute(self) -> torch.Tensor:
        """The reduced error: scalar (or (3,) for ``"ratio"``); (N,) / (N, 3) for
        ``reduction="none"``."""
        return self._reduced("error")
