"""DeepDDF: a category-level network returning the inverse distance to the surface along a ray.

Paper: main text "Deep Directional Distance Function" and supplement A.1. The latent code ``z`` of an
instance is decoded into a low-resolution voxel grid of features (the *object instance decoder* f_d);
the *camera ray sampler* f_mlp samples that grid at evenly spaced points along a ray that starts on the
canonical unit sphere and regresses the inverse distance from that entry point to the surface.

Frames: everything here is in the canonical object frame (bbox-centred, unit bbox diagonal, +Y up). The
voxel grid spans ``[-0.5, 0.5]³``; tensor layout ``(B, C, D, H, W)`` with D ↔ z, H ↔ y, W ↔ x, as
``grid_sample`` expects. :mod:`networks.deepddf_rendering` turns camera images into rays and back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

GRID_HALF_EXTENT = 0.5
"""The voxel grid covers the cube [-0.5, 0.5]³ in which every canonical shape fits."""


def trilinear_rows(grid: torch.Tensor, voxel: torch.Tensor, inside: torch.Tensor) -> torch.Tensor:
    """Trilinear interpolation of ``grid`` (B, C, D, H, W) at voxel coordinates ``voxel`` (3, B, *P) (x, y, z
    in voxel units, ``align_corners=True``: 0 ↔ the first voxel centre, ``size − 1`` ↔ the last), zero where
    the mask ``inside`` (B, *P) is false (those coordinates are ignored: they may even be NaN). Returns
    (B, *P, C), channels last. Where ``inside``, the result is ``F.grid_sample(grid, ..., align_corners=True)``.

    Why not ``grid_sample``: on the CPU its 3-D kernel is scalar and parallel over the batch only (one core
    for B = 1), and its (B, C, *P) output needs a transposing copy into the (N, S·C) rows that DeepDDF's
    first layer reads. Here the grid becomes a table of D·H·W rows of C features and every sample one
    ``embedding_bag``: the weighted sum of its 8 corner rows, written straight into the sample's output
    row; the mask is folded into the 8 weights. The per-sample arithmetic runs on planar (3, ...) / (8, ...)
    tensors, whose contiguous inner dimension vectorises. Gradients reach the grid (through the table) and
    the coordinates (through the weights), as with ``grid_sample``.
    """
    batch, channels, depth, height, width = grid.shape
    if min(depth, height, width) < 2:
        raise ValueError(f"trilinear sampling needs at least 2 voxels per axis, got {tuple(grid.shape[2:])}")
    points = voxel.shape[1:]
    # grid_sample's dtype rule under autocast (it runs in fp32 there): interpolate in the coordinates' dtype
    table = grid.to(voxel.dtype).permute(0, 2, 3, 4, 1).reshape(-1, channels).contiguous()
    last = voxel.new_tensor([width - 1.0, height - 1.0, depth - 1.0]).view(3, *[1] * len(points))
    voxel = torch.where(inside, voxel, 0.0)  # masked samples: a valid corner (their weights are 0 below)
    # lower corner in [0, size − 2], so the upper one is in the grid too (at exactly size − 1: weight 1 on it)
    low = torch.clamp(voxel.floor(), min=torch.zeros_like(last), max=last - 1.0)
    upper = voxel - low  # weight of the upper corner along each axis
    strides = voxel.new_tensor([1.0, width, width * height]).view(3, *[1] * len(points))
    index = (low * strides).sum(0).to(torch.int64)  # flat row of the lower corner (exact: small integers)
    if batch > 1:
        first_rows = torch.arange(batch, device=index.device) * (depth * height * width)
        index = index + first_rows.view(batch, *[1] * (len(points) - 1))
    corners = torch.tensor([dz * width * height + dy * width + dx for dz in (0, 1) for dy in (0, 1)
                            for dx in (0, 1)], device=index.device)  # row offsets of the 8 corners, dx fastest
    wx, wy, wz = torch.stack([1.0 - upper, upper], dim=1).unbind(0)  # each (2, B, *P): lower, upper
    wz = wz * inside.to(wz.dtype)
    weights = (wz[:, None, None] * wy[None, :, None] * wx[None, None, :]).reshape(8, -1)  # same corner order
    sampled = F.embedding_bag(index.reshape(-1, 1) + corners, table, mode="sum",
                              per_sample_weights=weights.t().contiguous())
    return sampled.reshape(*points, channels)


class ObjectInstanceDecoder(nn.Module):
    """f_d: latent (B, Z) → voxel features (B, C, G, G, G).

    One FC layer to ``fc_dim`` features at 1³, then ``num_upsamplings`` ConvTranspose3d (kernel 4, stride
    2, padding 1) that double the resolution and halve the channels, with leaky ReLU between them
    (supplement A.1: 256 → 512 → 16³ × 32 with four layers).
    """

    def __init__(self, latent_dim: int = 256, fc_dim: int = 512, num_upsamplings: int = 4,
                 negative_slope: float = 0.01):
        super().__init__()
        if fc_dim % (2**num_upsamplings):
            raise ValueError(f"fc_dim {fc_dim} must be divisible by 2**num_upsamplings = {2**num_upsamplings}")
        self.fc = nn.Linear(latent_dim, fc_dim)
        channels = [fc_dim // 2**i for i in range(num_upsamplings + 1)]
        self.upsamplings = nn.ModuleList(
            nn.ConvTranspose3d(c_in, c_out, kernel_size=4, stride=2, padding=1)
            for c_in, c_out in zip(channels[:-1], channels[1:], strict=True)
        )
        self.negative_slope = negative_slope
        self.grid_size = 2**num_upsamplings
        self.channels = channels[-1]

    def forward(self, latent: torch.Tensor) -> torch.Tensor:
        x = F.leaky_relu(self.fc(latent), self.negative_slope)
        for index, layer in enumerate(self.upsamplings):
            x = upsample_single_voxel(layer, x) if index == 0 else layer(x)
            if index < len(self.upsamplings) - 1:
                x = F.leaky_relu(x, self.negative_slope)
        return x


def upsample_single_voxel(layer: nn.ConvTranspose3d, features: torch.Tensor) -> torch.Tensor:
    """``layer(features[..., None, None, None])`` for kernel 4, stride 2, padding 1, as one matrix product:
    (B, C_in) → (B, C_out, 2, 2, 2).

    A transposed convolution of a single voxel writes the kernel scaled by that voxel's features; padding 1
    crops the 4³ result to its centre, output voxel o ↔ kernel tap o + 1. On the CPU, oneDNN's deconvolution
    spends tens of ms on the paper's 512 × 256 × 4³ kernel for this; a product with its central 2³ taps takes
    well under one.
    """
    if (layer.kernel_size, layer.stride, layer.padding, layer.output_padding, layer.dilation, layer.groups) != (
            (4, 4, 4), (2, 2, 2), (1, 1, 1), (0, 0, 0), (1, 1, 1), 1):
        return layer(features[..., None, None, None])
    centre = layer.weight[:, :, 1:3, 1:3, 1:3]  # (C_in, C_out, 2, 2, 2)
    bias = None if layer.bias is None else layer.bias.repeat_interleave(8)
    out = F.linear(features, centre.reshape(centre.shape[0], -1).t(), bias)  # (B, C_out · 8)
    return out.reshape(*features.shape[:-1], layer.out_channels, 2, 2, 2)


class RayMLP(nn.Module):
    """f_mlp's feed-forward part: ``num_layers`` FC layers with one skip connection.

    The first layer maps the input to ``first_dim`` features, to which the ray's entry point and direction
    are appended (``first_dim + 6``: 250 + 6 = 256 by default); that vector feeds layer 2 and is
    concatenated again to the input of layer ``skip_layer`` (the 7th). Hidden width ``hidden_dim``,
    leaky ReLU, Softplus on the scalar output (a non-negative inverse distance).
    """

    def __init__(self, input_dim: int, first_dim: int = 250, hidden_dim: int = 512, num_layers: int = 12,
                 skip_layer: int = 7, negative_slope: float = 0.01):
        super().__init__()
        if not 2 < skip_layer <= num_layers:
            raise ValueError(f"skip_layer must lie in (2, num_layers], got {skip_layer} with {num_layers} layers")
        ray_dim = first_dim + 6
        layers = [nn.Linear(input_dim, first_dim)]
        for index in range(2, num_layers + 1):
            fan_in = ray_dim if index == 2 else hidden_dim
            fan_in += ray_dim if index == skip_layer else 0
            layers.append(nn.Linear(fan_in, 1 if index == num_layers else hidden_dim))
        self.layers = nn.ModuleList(layers)
        self.skip_layer, self.negative_slope = skip_layer, negative_slope

    def forward(self, features: torch.Tensor, entry: torch.Tensor, direction: torch.Tensor) -> torch.Tensor:
        """features (..., input_dim), entry and direction (..., 3) → inverse distance (...)."""
        # Activations in place: saves one allocation and one pass over (rays × width) per layer; autograd
        # allows it (addmm keeps its inputs, not its output; leaky ReLU's backward reads its output), except
        # for a slope ≤ 0, where it needs the input.
        inplace = self.negative_slope > 0 or not torch.is_grad_enabled()
        first = F.leaky_relu(self.layers[0](features), self.negative_slope, inplace=inplace)
        ray = torch.cat([first, entry, direction], dim=-1)
        x = ray
        for index, layer in enumerate(self.layers[1:], start=2):
            if index == self.skip_layer:
                x = torch.cat([x, ray], dim=-1)
            x = layer(x)
            if index < len(self.layers):
                x = F.leaky_relu(x, self.negative_slope, inplace=inplace)
        return F.softplus(x.squeeze(-1))


@dataclass(frozen=True)
class DeepDDFConfig:
    """DeepDDF's sizes and switches. Defaults are the paper's (supplement A.1 plus the authors' public code,
    see DESIGN.md); :data:`TINY_DEEPDDF` is a CPU-sized variant for tests and quick runs.

    Attributes:
        latent_dim: Z (256).
        decoder_fc_dim: features after f_d's FC layer (512).
        num_upsamplings: f_d's transposed convolutions (4 → a 16³ grid of 512/16 = 32 channels).
        samples_per_ray: S (32), so f_mlp's input is S·C = 1024 features.
        first_dim: f_mlp's first-layer output (250; +6 for entry point and direction = 256).
        hidden_dim: f_mlp's width (512). num_layers: f_mlp's FC layers (12). skip_layer: 7.
        use_voxel_grid: False is the ablation of supplement Fig. A.2: no f_d, f_mlp sees ``z`` directly
            (its input is ``[z, entry, direction]``).
        hit_threshold: predicted inverse distances above it count as surface hits. A surface inside the
            unit cube lies at most ``1 + √3/2`` from the entry point (inverse ≥ 0.536); background rays are
            trained towards 0. The default 0.25 sits between the two. Near the silhouette, though,
            background rays ramp down through any threshold, so rendering also needs ``surface_radius``.
        surface_radius: a predicted surface point farther than this from the object frame's origin is no
            hit (``networks.deepddf_rendering``). Objects lie within 0.5 of it (half the unit bbox diagonal,
            DESIGN.md's canonical frame); the default 0.55 leaves 10 % for the network's error; 1.0 only
            rejects surfaces beyond the ray's exit from the canonical sphere. A point within radius r lies at
            most ``1 + r`` from the entry point (inverse ≥ 1/(1 + r), 0.65 for the default), so thresholds
            below that (like the default 0.25) no longer change the images; higher ones still do.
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
            raise ValueError(f"surface_radius must lie in (0, 1] (within the canonical sphere), "
                             f"got {self.surface_radius}")


# checkpoints store the config in their hyper-parameters; allow it under torch.load(weights_only=True)
torch.serialization.add_safe_globals([DeepDDFConfig])

PAPER_DEEPDDF = DeepDDFConfig()
"""The paper's network (supplement A.1)."""

TINY_DEEPDDF = DeepDDFConfig(latent_dim=64, decoder_fc_dim=128, num_upsamplings=3, samples_per_ray=16,
                             first_dim=58, hidden_dim=128, num_layers=6, skip_layer=4)
"""CPU-sized DeepDDF: 8³ × 16 grid, 16 samples per ray, six 128-wide layers."""


class DeepDDF(nn.Module):
    """The full DeepDDF: ``(z, entry point, direction) → inverse distance from the entry point``.

    Rays start on the canonical unit sphere; the ``samples_per_ray`` points lie evenly at distances
    ``[1 − √3/2, 1 + √3/2]`` from the entry point, which brackets the unit cube for any entry point.

    Args:
        config: sizes and switches (:class:`DeepDDFConfig`; the paper's network by default).
    """

    def __init__(self, config: DeepDDFConfig | None = None):
        super().__init__()
        c = self.config = config or DeepDDFConfig()
        self.latent_dim, self.use_voxel_grid, self.hit_threshold = c.latent_dim, c.use_voxel_grid, c.hit_threshold
        self.surface_radius = c.surface_radius
        if c.use_voxel_grid:
            self.decoder = ObjectInstanceDecoder(c.latent_dim, c.decoder_fc_dim, c.num_upsamplings, c.negative_slope)
            input_dim = c.samples_per_ray * self.decoder.channels
        else:
            self.decoder = None
            input_dim = c.latent_dim + 6
        self.mlp = RayMLP(input_dim, c.first_dim, c.hidden_dim, c.num_layers, c.skip_layer, c.negative_slope)
        near, far = 1.0 - math.sqrt(3.0) / 2.0, 1.0 + math.sqrt(3.0) / 2.0
        self.register_buffer("sample_distances", torch.linspace(near, far, c.samples_per_ray), persistent=False)

    def voxel_grid(self, latent: torch.Tensor) -> torch.Tensor:
        """(B, Z) → (B, C, G, G, G) features over [-0.5, 0.5]³."""
        if self.decoder is None:
            raise RuntimeError("this DeepDDF was built with use_voxel_grid=False: it has no voxel grid")
        return self.decoder(latent)

    def ray_features(self, grid: torch.Tensor, entry: torch.Tensor, direction: torch.Tensor) -> torch.Tensor:
        """Trilinear features at the ray samples, concatenated: (B, N, S·C), sample-major.

        ``align_corners=True`` and border padding as in the authors' code; samples outside the grid's
        cube get zero features.

        Args:
            grid: (B, C, G, G, G). entry, direction: (B, N, 3) in the canonical frame.

        Two implementations with the same values and gradients (tests/benchmarks/test_deepddf_speed.py):
        the table lookup :meth:`_ray_features_table` for CPU inference, where ``grid_sample``'s 3-D kernel
        runs on one core per image; ``grid_sample`` when gradients are needed (its backward was 2.3× faster
        on a training batch: tiny config, B = 8, N = 768 rays, 0.056 s vs 0.13 s) and on accelerators.
        """
        if grid.device.type != "cpu" or torch.is_grad_enabled():
            return self._ray_features_grid_sample(grid, entry, direction)
        return self._ray_features_table(grid, entry, direction)

    def _ray_features_table(self, grid: torch.Tensor, entry: torch.Tensor, direction: torch.Tensor) -> torch.Tensor:
        """:meth:`ray_features` by :func:`trilinear_rows` (one ``embedding_bag`` of 8 corners per sample)."""
        grid_size = grid.new_tensor(grid.shape[:1:-1], dtype=entry.dtype)  # (W, H, D) ↔ (x, y, z)
        # sample s of a ray at entry + t_s · direction, in voxel units: (x / GRID_HALF_EXTENT + 1)·(size − 1)/2
        scale = (grid_size - 1.0) / (2.0 * GRID_HALF_EXTENT)
        origin = (entry * scale + (grid_size - 1.0) / 2.0).permute(2, 0, 1)[..., None]  # (3, B, N, 1)
        step = (direction * scale).permute(2, 0, 1)[..., None]
        voxel = torch.addcmul(origin, step, self.sample_distances)  # (3, B, N, S), planar
        inside = ((voxel >= 0.0) & (voxel <= (grid_size - 1.0).view(3, 1, 1, 1))).all(0)  # the grid's cube
        return trilinear_rows(grid, voxel, inside).flatten(2)

    def _ray_features_grid_sample(self, grid: torch.Tensor, entry: torch.Tensor,
                                  direction: torch.Tensor) -> torch.Tensor:
        """:meth:`ray_features` with ``F.grid_sample`` (the reference; used off the CPU)."""
        points = entry[:, :, None, :] + self.sample_distances[:, None] * direction[:, :, None, :]  # (B, N, S, 3)
        normalized = points / GRID_HALF_EXTENT
        sampled = F.grid_sample(grid, normalized[:, :, :, None, :], mode="bilinear", padding_mode="border",
                                align_corners=True)  # (B, C, N, S, 1)
        sampled = sampled[..., 0].permute(0, 2, 3, 1)  # (B, N, S, C)
        inside = (normalized.abs() <= 1.0).all(dim=-1, keepdim=True)
        return (sampled * inside).flatten(2)

    def forward(self, latent: torch.Tensor, entry: torch.Tensor, direction: torch.Tensor,
                grid: torch.Tensor | None = None) -> torch.Tensor:
        """Inverse distance from the sphere entry point along each ray.

        Args:
            latent: (B, Z). entry: (B, N, 3) points on the unit sphere. direction: (B, N, 3) unit vectors.
            grid: optionally f_d's output for ``latent``, to reuse it across calls.

        Returns:
            (B, N) non-negative inverse distances.
        """
        if self.decoder is None:
            features = torch.cat([latent[:, None, :].expand(-1, entry.shape[1], -1), entry, direction], dim=-1)
        else:
            features = self.ray_features(self.voxel_grid(latent) if grid is None else grid, entry, direction)
        return self.mlp(features, entry, direction)
