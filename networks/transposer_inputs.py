"""Checks of TransPoser's per-view inputs, shared by TransPoser and the Ma-et-al. baseline."""

from __future__ import annotations

import torch

from networks.value_checks import value_checks_enabled


def check_view_inputs(
    observed: torch.Tensor,
    predicted: torch.Tensor,
    difference: torch.Tensor,
    view_mask: torch.Tensor,
    channels: int,
) -> None:
    """Validate the per-view images and the view mask; raise ``ValueError`` naming the field.

    Shapes: images (B, K, C, H, W) alike, ``view_mask`` (B, K) bool; with the value checks on
    (:mod:`networks.value_checks`) also at least one valid view per sample and finite images in
    valid views (padded ones are never read).
    """
    if view_mask.dim() != 2 or view_mask.dtype != torch.bool:
        raise ValueError(
            f"view_mask must be a (B, K) bool tensor, got {view_mask.dtype} "
            f"{tuple(view_mask.shape)}"
        )
    for name, images in (
        ("observed", observed),
        ("predicted", predicted),
        ("difference", difference),
    ):
        if images.dim() != 5 or images.shape[:2] != view_mask.shape or images.shape[2] != channels:
            raise ValueError(
                f"{name} must be (B, K, {channels}, H, W) with (B, K) = {tuple(view_mask.shape)}, "
                f"got {tuple(images.shape)}"
            )
        if images.shape != observed.shape:
            raise ValueError(
                f"{name} has shape {tuple(images.shape)}, observed {tuple(observed.shape)}"
            )
    if not value_checks_enabled():
        return
    if not view_mask.any(dim=1).all():
        raise ValueError("view_mask: every sample needs at least one valid view")
    for name, images in (
        ("observed", observed),
        ("predicted", predicted),
        ("difference", difference),
    ):
        if not torch.isfinite(images[view_mask]).all():
            raise ValueError(f"{name} images contain NaN or inf in valid views")
