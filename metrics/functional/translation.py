"""Translation error: the paper's mean squared error, and the Euclidean distance."""

from __future__ import annotations

from typing import Literal

import torch

from metrics.functional._common import Reduction, check_choice, check_vectors, reduce_values

TranslationKind = Literal["mse", "euclidean"]
TRANSLATION_KINDS = ("mse", "euclidean")


def translation_error(
    preds: torch.Tensor,
    target: torch.Tensor,
    kind: TranslationKind = "mse",
    reduction: Reduction = "mean",
) -> torch.Tensor:
    """Error between predicted and ground-truth translations, in the input's units (squared for
    MSE).

    - ``"mse"`` (the paper's Tables 1–4, reported ×10⁻²): per sample the mean over the 3 components
      of the squared difference, so that the ``"mean"`` reduction equals
      ``torch.nn.functional.mse_loss`` with its default reduction, the paper's loss ``L_p``.
    - ``"euclidean"``: per sample ``‖t − t_gt‖`` (the Scan2CAD benchmark's translation error).

    Args:
        preds, target: (B, 3) translations.
        kind: ``"mse"`` or ``"euclidean"``.
        reduction: ``"mean"`` / ``"median"`` over the batch → scalar, or ``"none"`` → (B,).

    Example:
        >>> preds = torch.tensor([[0.0, 0.0, 0.0], [1.0, 2.0, 2.0]])
        >>> target = torch.zeros(2, 3)
        >>> translation_error(preds, target)
        tensor(1.5000)
        >>> translation_error(preds, target, kind="euclidean", reduction="none")
        tensor([0., 3.])
    """
    check_choice(kind, TRANSLATION_KINDS, "kind")
    check_vectors(preds, target, "translation")
    difference = preds - target
    if kind == "mse":
        errors = difference.pow(2).mean(-1)
    else:
        errors = torch.linalg.vector_norm(difference, dim=-1)
    return reduce_values(errors, reduction)
