"""Helpers shared by the functional metrics: input checks and the reduction of per-sample values."""

from __future__ import annotations

from typing import Literal

import torch

Reduction = Literal["mean", "median", "none"]
REDUCTIONS = ("mean", "median", "none")


def check_choice(value: str, choices: tuple[str, ...], name: str) -> None:
    """Raise ``ValueError`` naming ``name`` unless ``value`` is one of ``choices``."""
    if value not in choices:
        raise ValueError(f"{name} must be one of {choices}, got {value!r}")


def reduce_values(values: torch.Tensor, reduction: Reduction) -> torch.Tensor:
    """Reduce per-sample ``values`` (B, ...) over the batch dimension.

    ``"mean"``: the mean; ``"median"``: the median interpolated between the two middle values for an
    even count (as ``numpy.median``); ``"none"``: ``values`` unchanged.
    """
    check_choice(reduction, REDUCTIONS, "reduction")
    if reduction == "none":
        return values
    if values.shape[0] == 0:
        raise ValueError("cannot reduce an empty batch")
    if reduction == "mean":
        return values.mean(0)
    return torch.quantile(values, 0.5, dim=0)


def check_finite(tensor: torch.Tensor, name: str) -> None:
    """Raise ``ValueError`` naming ``name`` and the first offending batch indices if ``tensor`` has
    NaN/inf."""
    finite = torch.isfinite(tensor)
    if not finite.all():
        bad = (~finite).reshape(len(tensor), -1).any(-1).nonzero().flatten() if tensor.ndim else []
        raise ValueError(f"{name} contains NaN or inf (batch indices {[int(i) for i in bad[:10]]})")


def check_vectors(preds: torch.Tensor, target: torch.Tensor, name: str) -> None:
    """Check a pair of (B, 3) tensors: same shape, three components, finite."""
    if preds.shape != target.shape or preds.ndim != 2 or preds.shape[-1] != 3:
        raise ValueError(
            f"{name}: preds and target must both have shape (B, 3), got {tuple(preds.shape)} and "
            f"{tuple(target.shape)}"
        )
    check_finite(preds, f"preds {name}")
    check_finite(target, f"target {name}")
