"""Fast CPU kernels of DeepDDF's two hot spots, with the same values and gradients as the PyTorch
operators they replace (tests/networks/test_deepddf.py, tests/benchmarks/test_deepddf_speed.py):
trilinear sampling of the voxel grid (for ``F.grid_sample``) and the first transposed convolution of
a single voxel."""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F


def trilinear_rows(
    grid: torch.Tensor, voxel: torch.Tensor, inside: torch.Tensor, image: torch.Tensor | None = None
) -> torch.Tensor:
    """Trilinear interpolation of ``grid`` (B, C, D, H, W) at voxel coordinates ``voxel`` (3, B, *P)
    (x, y, z in voxel units, ``align_corners=True``: 0 ↔ the first voxel centre, ``size − 1`` ↔ the
    last), zero where the mask ``inside`` (B, *P) is false (those coordinates are ignored: they may
    even be NaN). Returns (B, *P, C), channels last. Where ``inside``, the result is
    ``F.grid_sample(grid, ..., align_corners=True)``.

    Packed points: with ``image`` (an integer tensor of ``voxel``'s leading point dimensions but the
    last, e.g. (1, M) for ``voxel`` (3, 1, M, S)), each point samples the grid of its own image
    ``image[...]`` of the B, whatever ``voxel``'s own batch dimension is.

    Why not ``grid_sample``: on the CPU its 3-D kernel is scalar and parallel over the batch only
    (one core for B = 1), and its (B, C, *P) output needs a transposing copy into the (N, S·C) rows
    that DeepDDF's first layer reads. Here the grid becomes a table of D·H·W rows of C features and
    every sample one ``embedding_bag``: the weighted sum of its 8 corner rows, written straight into
    the sample's output row; the mask is folded into the 8 weights. The per-sample arithmetic runs
    on planar (3, ...) / (8, ...) tensors, whose contiguous inner dimension vectorises. Gradients
    reach the grid (through the table) and the coordinates (through the weights), as with
    ``grid_sample``.
    """
    batch, channels, depth, height, width = grid.shape
    if min(depth, height, width) < 2:
        raise ValueError(
            f"trilinear sampling needs at least 2 voxels per axis, got {tuple(grid.shape[2:])}"
        )
    points = voxel.shape[1:]
    # grid_sample's dtype rule under autocast (it runs in fp32 there): interpolate in the
    # coordinates' dtype
    table = grid.to(voxel.dtype).permute(0, 2, 3, 4, 1).reshape(-1, channels).contiguous()
    last = voxel.new_tensor([width - 1.0, height - 1.0, depth - 1.0]).view(3, *[1] * len(points))
    # masked samples: a valid corner (their weights are 0 below)
    voxel = torch.where(inside, voxel, 0.0)
    # lower corner in [0, size − 2], so the upper one is in the grid too (at exactly size − 1:
    # weight 1 on it)
    low = torch.clamp(voxel.floor(), min=torch.zeros_like(last), max=last - 1.0)
    upper = voxel - low  # weight of the upper corner along each axis
    strides = voxel.new_tensor([1.0, width, width * height]).view(3, *[1] * len(points))
    # flat row of the lower corner (exact: small integers)
    index = (low * strides).sum(0).to(torch.int64)
    if image is not None:
        index = index + (image * (depth * height * width))[..., None]
    elif batch > 1:
        first_rows = torch.arange(batch, device=index.device) * (depth * height * width)
        index = index + first_rows.view(batch, *[1] * (len(points) - 1))
    # row offsets of the 8 corners, dx fastest
    corners = torch.tensor(
        [dz * width * height + dy * width + dx for dz in (0, 1) for dy in (0, 1) for dx in (0, 1)],
        device=index.device,
    )
    wx, wy, wz = torch.stack([1.0 - upper, upper], dim=1).unbind(0)  # each (2, B, *P): lower, upper
    wz = wz * inside.to(wz.dtype)
    # same corner order
    weights = (wz[:, None, None] * wy[None, :, None] * wx[None, None, :]).reshape(8, -1)
    sampled = F.embedding_bag(
        index.reshape(-1, 1) + corners,
        table,
        mode="sum",
        per_sample_weights=weights.t().contiguous(),
    )
    return sampled.reshape(*points, channels)


def upsample_single_voxel(layer: nn.ConvTranspose3d, features: torch.Tensor) -> torch.Tensor:
    """``layer(features[..., None, None, None])`` for kernel 4, stride 2, padding 1, as one matrix
    product: (B, C_in) → (B, C_out, 2, 2, 2).

    A transposed convolution of a single voxel writes the kernel scaled by that voxel's features;
    padding 1 crops the 4³ result to its centre, output voxel o ↔ kernel tap o + 1. On the CPU,
    oneDNN's deconvolution spends tens of ms on the paper's 512 × 256 × 4³ kernel for this; a
    product with its central 2³ taps takes well under one.
    """
    if (
        layer.kernel_size,
        layer.stride,
        layer.padding,
        layer.output_padding,
        layer.dilation,
        layer.groups,
    ) != ((4, 4, 4), (2, 2, 2), (1, 1, 1), (0, 0, 0), (1, 1, 1), 1):
        return layer(features[..., None, None, None])
    centre = layer.weight[:, :, 1:3, 1:3, 1:3]  # (C_in, C_out, 2, 2, 2)
    bias = None if layer.bias is None else layer.bias.repeat_interleave(8)
    out = F.linear(features, centre.reshape(centre.shape[0], -1).t(), bias)  # (B, C_out · 8)
    return out.reshape(*features.shape[:-1], layer.out_channels, 2, 2, 2)
