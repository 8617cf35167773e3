"""DeepDDF's sizes and switches (:class:`DeepDDFConfig`): the one place each of them is set."""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class DeepDDFConfig:
    """DeepDDF's sizes and switches. Defaults are the paper's (supplement A.1 plus the authors'
    public code where the paper is silent, docs/paper_map.md); :data:`TINY_DEEPDDF` is a CPU-sized
    variant for tests and quick runs.

    Attributes:
        latent_dim: Z (256).
        decoder_fc_dim: features after f_d's FC layer (512).
        num_upsamplings: f_d's transposed convolutions (4 → a 16³ grid of 512/16 = 32 channels).
        samples_per_ray: S (32), so f_mlp's input is S·C = 1024 features.
        first_dim: f_mlp's first-layer output (250; +6 for entry point and direction = 256).
        hidden_dim: f_mlp's width (512). num_layers: f_mlp's FC layers (12). skip_layer: 7.
        use_voxel_grid: False is the ablation of supplement Fig. A.2: no f_d, f_mlp sees ``z``
            directly (its input is ``[z, entry, direction]``).
        hit_threshold: predicted inverse distances above it count as surface hits. A surface inside
            the unit cube lies at most ``1 + √3/2`` from the entry point (inverse ≥ 0.536);
            background rays are trained towards 0. The default 0.25 sits between the two. Near the
            silhouette, though, background rays ramp down through any threshold, so rendering also
            needs ``surface_radius``.
        surface_radius: a predicted surface point farther than this from the object frame's origin
            is no hit (``networks.deepddf_rendering``). Objects lie within 0.5 of it (half the unit
            bbox diagonal, docs/conventions.md's canonical frame); the default 0.55 leaves 10 % for
            the network's error; 1.0 only rejects surfaces beyond the ray's exit from the canonical
            sphere. A point within radius r lies at most ``1 + r`` from the entry point (inverse ≥
            1/(1 + r), 0.65 for the default), so thresholds below that (like the default 0.25) no
            longer change the images; higher ones still do.
        negative_slope: leaky ReLU slope.
    """

    latent_dim: int = 256
    decoder_fc_dim: int = 512
    num_upsamplings: int = 4
    samples_per_ray: int = 32
    first_dim: int = 250
    hidden_dim: int = 512
    num_layers: int = 12
    skip_layer: int = 7
    use_voxel_grid: bool = True
    hit_threshold: float = 0.25
    surface_radius: float = 0.55
    negative_slope: float = 0.01

    def __post_init__(self):
        if not 0.0 < self.surface_radius <= 1.0:
            raise ValueError(
                "surface_radius must lie in (0, 1] (within the canonical sphere), got "
                f"{self.surface_radius}"
            )


# checkpoints store the config in their hyper-parameters; allow it under
# torch.load(weights_only=True)
torch.serialization.add_safe_globals([DeepDDFConfig])

PAPER_DEEPDDF = DeepDDFConfig()
"""The paper's network (supplement A.1)."""

TINY_DEEPDDF = DeepDDFConfig(
    latent_dim=64,
    decoder_fc_dim=128,
    num_upsamplings=3,
    samples_per_ray=16,
    first_dim=58,
    hidden_dim=128,
    num_layers=6,
    skip_layer=4,
)
"""CPU-sized DeepDDF: 8³ × 16 grid, 16 samples per ray, six 128-wide layers."""
