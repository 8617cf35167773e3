"""``TranslationError``: the paper's translation MSE, or the Euclidean error, as a ``Metric``."""

from __future__ import annotations

from typing import Any

import torch

from metrics._per_sample import PerSampleMetric
from metrics.functional._common import Reduction, check_choice
from metrics.functional.translation import TRANSLATION_KINDS, TranslationKind, translation_error


class TranslationError(PerSampleMetric):
    """Translation error: ``"mse"`` (the paper's, reported ×10⁻²) or ``"euclidean"`` ‖t − t_gt‖.

    With ``kind="mse"`` and ``reduction="mean"`` the result equals ``torch.nn.functional.mse_loss``
    over everything seen (mean over the 3 components and the samples). See
    :func:`metrics.functional.translation.translation_error`.

    Args:
        kind: ``"mse"`` or ``"euclidean"``.
        reduction: ``"mean"`` (default), ``"median"`` or ``"none"`` (all per-sample errors, (N,)).

    Update:
        ``preds``, ``target``: (B, 3) translations.

    Example:
        >>> metric = TranslationError(kind="euclidean", reduction="median")
        >>> metric.update(torch.tensor([[3.0, 4.0, 0.0], [1.0, 0.0, 0.0]]), torch.zeros(2, 3))
        >>> metric.update(torch.tensor([[0.0, 0.0, 2.0]]), torch.zeros(1, 3))
        >>> metric.compute()
        tensor(2.)
    """

    error_sum: torch.Tensor
    error_values: list[torch.Tensor]

    def __init__(self, kind: TranslationKind = "mse", reduction: Reduction = "mean", **kwargs: Any):
        check_choice(kind, TRANSLATION_KINDS, "kind")
        super().__init__({"error": ()}, reduction, **kwargs)
        self.kind = kind

    def update(self, preds: torch.Tensor, target: torch.Tensor) -> None:
        """Add a batch of (B, 3) translations."""
        self._accumulate(error=translation_error(preds, target, self.kind, reduction="none"))

    def compute(self) -> torch.Tensor:
        """The reduced error: a scalar, or (N,) for ``reduction="none"``."""
        return self._reduced("error")
