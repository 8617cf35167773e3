"""TransPoser's sizes and ablation switches (:class:`TransPoserConfig`): the one place each of them
is set."""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import torch

ABLATION = "ablation"
"""Field metadata key of an ablation switch; its value says which networks have the part it
switches."""
TRANSPOSER_ONLY, SHARED = "transposer_only", "shared"
"""A part only TransPoser has (the Ma-et-al. baseline refuses switching it off), or one both
networks have."""


@dataclass(frozen=True)
class TransPoserConfig:
    """TransPoser's sizes and ablation switches. Defaults are the paper's (supplement B "Details of
    Network Architecture"); :data:`TINY_TRANSPOSER` is a CPU-sized variant for tests and quick runs.

    Attributes:
        latent_dim: Z, DeepDDF's latent size (256 in the paper); None (the default) until it is
            known: :class:`lightning_modules.transposer_module.TransPoserModule` sets it to its
                DeepDDF's.
        d_model: token size (256). d_ff: feed-forward width (1024). attention_heads: attention heads
            (8).
        dropout: P_drop (0.1) on the attention weights, the residual branches and inside the
            feed-forward.
        encoder_layers: N (3). decoder_layers: M (3).
        backbone_width: ResNet-18's first-stage width (64 → 512-d features per image, 1536 per
            view).
        head_hidden: the MLP heads' hidden width (256). negative_slope: their leaky ReLU slope.
        use_decoder: False is Table 3's "w/o Dec.": no decoder layers, no decoder or current-view
            token projections; the encoder outputs are pooled instead and no tokens are returned.
        use_nocs: False is "w/o NOCS" (supplement B.6's ablation table): the backbone sees depth
            images instead of surface maps, 2-channel images (depth + mask): observed depth + mask,
            predicted depth + mask, their difference (observed − predicted) + XOR mask. A 2-channel
            first convolution rather than the depth repeated into 3 channels: repetition adds no
                information, only weights.
        use_camera_pe: False is "w/o camera PE": no ``W_PE``; the viewing condition is not used.
        use_current_view_token: False is "w/o m^t_{K^t}": no current-view projection; the decoder
            queries are the previous step's tokens only. Without the decoder there is no such token
            either way.
        latent_gradient_step: not in the paper (0, off): the initial step length η of the
            gradient-informed latent step, ``Δz ← Δz + η · direction`` with the normalised descent
            direction of the observation objective at the current pose and η learned from the
            features (:class:`networks.update_heads.UpdateHeads`, docs/latent_update.md).
    """

    latent_dim: int | None = None
    d_model: int = 256
    d_ff: int = 1024
    attention_heads: int = 8
    dropout: float = 0.1
    encoder_layers: int = 3
    decoder_layers: int = 3
    backbone_width: int = 64
    head_hidden: int = 256
    negative_slope: float = 0.01
    use_decoder: bool = field(default=True, metadata={ABLATION: TRANSPOSER_ONLY})
    use_nocs: bool = field(default=True, metadata={ABLATION: SHARED})
    use_camera_pe: bool = field(default=True, metadata={ABLATION: TRANSPOSER_ONLY})
    use_current_view_token: bool = field(default=True, metadata={ABLATION: TRANSPOSER_ONLY})
    latent_gradient_step: float = field(default=0.0, metadata={ABLATION: SHARED})

    def __post_init__(self):
        if self.d_model % self.attention_heads:
            raise ValueError(
                f"d_model {self.d_model} must be divisible by attention_heads "
                f"{self.attention_heads}"
            )
        if self.encoder_layers < 1 or (self.use_decoder and self.decoder_layers < 1):
            raise ValueError(
                "need at least one encoder layer and, with use_decoder, one decoder layer; got "
                f"{self.encoder_layers} and {self.decoder_layers}"
            )
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must lie in [0, 1), got {self.dropout}")
        if self.latent_gradient_step < 0:
            raise ValueError(
                f"latent_gradient_step must be >= 0 (0 = off), got {self.latent_gradient_step}"
            )

    @property
    def image_channels(self) -> int:
        """C of each backbone input: 4 (surface map + mask) or, with ``use_nocs=False``, 2 (depth +
        mask)."""
        return 4 if self.use_nocs else 2

    @property
    def builds_current_view_token(self) -> bool:
        """Whether the current-view token (and its projection) exists: it needs the decoder."""
        return self.use_decoder and self.use_current_view_token


def ablation_switches(transposer_only: bool = False) -> tuple[str, ...]:
    """The ablation switches of :class:`TransPoserConfig` in field order (the fields with
    :data:`ABLATION` metadata), or only those of parts TransPoser alone has.

    >>> ablation_switches(transposer_only=True)
    ('use_decoder', 'use_camera_pe', 'use_current_view_token')
    """
    return tuple(
        f.name
        for f in fields(TransPoserConfig)
        if ABLATION in f.metadata
        and (not transposer_only or f.metadata[ABLATION] == TRANSPOSER_ONLY)
    )


# checkpoints store the config in their hyper-parameters; allow it under
# torch.load(weights_only=True)
torch.serialization.add_safe_globals([TransPoserConfig])

PAPER_TRANSPOSER = TransPoserConfig(latent_dim=256)
"""The paper's network (supplement B): 3 + 3 layers of 256-d, 8 heads, ResNet-18 of width 64."""

TINY_TRANSPOSER = TransPoserConfig(
    latent_dim=64,
    d_model=64,
    d_ff=128,
    attention_heads=4,
    encoder_layers=2,
    decoder_layers=2,
    backbone_width=8,
    head_hidden=64,
)
"""CPU-sized TransPoser for TINY_DEEPDDF (Z = 64): 2 + 2 layers of 64-d, 4 heads, ResNet-18 of width
8."""
