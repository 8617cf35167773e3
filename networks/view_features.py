"""The tokenizer's CNN part: one shared ResNet-18 on the three images of every valid view."""

from __future__ import annotations

import torch
from torch import nn

from networks.resnet import ResNet18


class ViewFeatures(nn.Module):
    """The tokenizer's CNN part: one shared ResNet-18 on the three images of every valid view.

    Only the valid views are gathered and sent through the backbone (in one batch of 3·N_valid
    images), so padded views cost nothing and never enter BatchNorm's batch statistics. One batch
    for all three kinds of image also keeps BatchNorm's running statistics the mixture the layer
    sees in training (three separate calls would leave them weighted towards the last kind).

    Args:
        in_channels: C per image (4, or 2 without NOCS). width: ResNet-18 width (64).

    Attributes:
        feature_dim: 3 · 8 · width (1536): ``[f(observed), f(predicted), f(difference)]``.
    """

    def __init__(self, in_channels: int = 4, width: int = 64):
        super().__init__()
        self.backbone = ResNet18(in_channels, width)
        self.feature_dim = 3 * self.backbone.feature_dim

    def forward(
        self,
        observed: torch.Tensor,
        predicted: torch.Tensor,
        difference: torch.Tensor,
        view_mask: torch.Tensor,
    ) -> torch.Tensor:
        """Images (B, K, C, H, W) ×3, ``view_mask`` (B, K) bool → (B, K, 3·8·width), 0 at padded
        views."""
        # (3, N, C, H, W)
        images = torch.stack([observed[view_mask], predicted[view_mask], difference[view_mask]])
        count = images.shape[1]
        features = (
            self.backbone(images.flatten(0, 1))
            .view(3, count, -1)
            .transpose(0, 1)
            .reshape(count, -1)
        )
        empty = features.new_zeros(*view_mask.shape, self.feature_dim)
        return empty.index_put((view_mask,), features)
