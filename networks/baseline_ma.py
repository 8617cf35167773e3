"""The "Baseline based on Ma et al. (2020)" of the paper's Table 3 (Deep Feedback Inverse Problem
Solver).

Main text "TransPoser" experiments: "a baseline model composed of a backbone network and an MLP head
… [it] inputs each feature e_k^t from the backbone network to the MLP head, calculates the updated
value Δx_k^t for each viewpoint k independently, and then takes their average as Δx^t". So:
TransPoser's tokenizer CNN (:class:`networks.view_features.ViewFeatures`, one shared ResNet-18 on
the observed, predicted and difference images), the same five MLP heads
(:class:`networks.update_heads.UpdateHeads`, each fed the matching current parameter) applied per
view, and the per-view updates averaged over the valid views. No attention, no viewing-condition
encoding (it "does not exploit the relative postures of the multiple viewpoints"), no momentum (no
tokens carried between steps). Like Ma et al.'s solver but with one network shared by all
iterations, as TransPoser is trained.

The heads read the 1536-d backbone feature directly: a linear token projection in front of the
heads' first linear layer would only be a rank constraint on it.

Same :class:`~networks.estimate.Estimate` / :func:`~networks.estimate.apply_update` and the same
forward signature as :class:`~networks.transposer.TransPoser`, so a training loop can swap it in.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from networks.estimate import Estimate, Update
from networks.transposer import TransPoserOutput
from networks.transposer_inputs import check_view_inputs
from networks.transposer_layers import masked_mean
from networks.update_heads import UpdateHeads
from networks.view_features import ViewFeatures


@dataclass(frozen=True)
class BaselineMAConfig:
    """Sizes of the baseline, matching TransPoser's (supplement B "Details of Network
    Architecture").

    Attributes:
        latent_dim: Z (256). backbone_width: ResNet-18 width (64 → 1536-d per view).
        head_hidden: the MLP heads' width (256). negative_slope: their leaky ReLU slope (0.01).
        use_nocs: False feeds 2-channel depth + mask images instead of surface maps (as
            TransPoser's).
        latent_gradient_step: the gradient-informed latent step's initial length (0, off; as
            TransPoser's, :class:`networks.transposer_config.TransPoserConfig`).
    """

    latent_dim: int = 256
    backbone_width: int = 64
    head_hidden: int = 256
    negative_slope: float = 0.01
    use_nocs: bool = True
    latent_gradient_step: float = 0.0

    @property
    def image_channels(self) -> int:
        """C of each backbone input: 4 (surface map + mask) or 2 (depth + mask)."""
        return 4 if self.use_nocs else 2


torch.serialization.add_safe_globals([BaselineMAConfig])

PAPER_BASELINE_MA = BaselineMAConfig()
"""The baseline at the paper's sizes."""

TINY_BASELINE_MA = BaselineMAConfig(latent_dim=64, backbone_width=8, head_hidden=64)
"""CPU-sized baseline for TINY_DEEPDDF (Z = 64), matching TINY_TRANSPOSER's backbone and heads."""


class BaselineMA(nn.Module):
    """Per-view backbone + MLP heads, updates averaged over the valid views.

    Args:
        config: :class:`BaselineMAConfig` (paper sizes by default).
    """

    def __init__(self, config: BaselineMAConfig | None = None):
        super().__init__()
        c = self.config = config or BaselineMAConfig()
        self.features = ViewFeatures(c.image_channels, c.backbone_width)
        self.update_heads = UpdateHeads(
            self.features.feature_dim,
            c.latent_dim,
            c.head_hidden,
            c.negative_slope,
            c.latent_gradient_step,
        )

    def forward(
        self,
        observed: torch.Tensor,
        predicted: torch.Tensor,
        difference: torch.Tensor,
        view_condition: torch.Tensor | None,
        view_mask: torch.Tensor,
        estimate: Estimate,
        previous_query_inputs: torch.Tensor | None = None,
        previous_mask: torch.Tensor | None = None,
        latent_direction: torch.Tensor | None = None,
    ) -> TransPoserOutput:
        """One step, with :meth:`networks.transposer.TransPoser.forward`'s signature.

        Args:
            observed, predicted, difference: (B, K, C, H, W) as for TransPoser.
            view_condition: ignored (may be None). previous_query_inputs, previous_mask: ignored.
            view_mask: (B, K) bool valid views. estimate: the current (B, ·) estimate.
            latent_direction: (B, Z), as for TransPoser (each view's gate scales it; the steps are
                averaged).

        Returns:
            ``TransPoserOutput(update, None, None)``: the mean over valid views of the per-view
            updates (``Δs`` is the arithmetic mean of the per-view positive factors).
        """
        check_view_inputs(observed, predicted, difference, view_mask, self.config.image_channels)
        if estimate.z.shape[-1] != self.config.latent_dim:
            raise ValueError(
                f"estimate.z has {estimate.z.shape[-1]} entries, latent_dim is "
                f"{self.config.latent_dim}"
            )
        features = self.features(observed, predicted, difference, view_mask)  # (B, K, F)
        per_view = self.update_heads(features, estimate, latent_direction)  # each (B, K, ·)
        update = Update(*(masked_mean(value, view_mask) for value in per_view.as_tuple()))
        return TransPoserOutput(update, None, None)
