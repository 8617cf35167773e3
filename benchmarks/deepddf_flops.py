"""DeepDDF's FLOPs by layer shape: the analytic count the rendering benchmark
(:mod:`benchmarks.deepddf_speed`) divides by the time (``FlopCounterMode`` cross-checks it there),
and the rays a camera sends into the ball where a surface can be."""

from __future__ import annotations

import math

import torch

from geometry.cameras import pixel_rays
from networks.deepddf import DeepDDF
from networks.deepddf_rendering import crosses_surface_ball


def mlp_gemm_shapes(model: DeepDDF) -> list[tuple[int, int]]:
    """(in_features, out_features) of f_mlp's linear layers, in order."""
    return [(layer.in_features, layer.out_features) for layer in model.mlp.layers]


def mlp_flops_per_ray(model: DeepDDF) -> int:
    """Multiply-adds × 2 of f_mlp for one ray."""
    return sum(2 * fan_in * fan_out for fan_in, fan_out in mlp_gemm_shapes(model))


def decoder_flops(model: DeepDDF) -> int:
    """Multiply-adds × 2 of f_d for one latent (0 without a voxel grid), as executed: the FC layer;
    the first ConvTranspose3d, whose input is a single voxel, as the product with its 2³ central
    taps that :func:`networks.deepddf_cpu_kernels.upsample_single_voxel` runs; the others as full
    transposed convolutions (C_in·C_out·k³ per input voxel, what oneDNN computes and
    ``FlopCounterMode`` counts)."""
    if model.decoder is None:
        return 0
    flops = 2 * model.decoder.fc.in_features * model.decoder.fc.out_features
    side = 1  # f_d's FC output is a 1³ grid
    for index, conv in enumerate(model.decoder.upsamplings):
        taps = 2**3 if index == 0 else math.prod(conv.kernel_size)
        flops += 2 * conv.in_channels * conv.out_channels * taps * side**3
        # 2·side here
        side = (side - 1) * conv.stride[0] - 2 * conv.padding[0] + conv.kernel_size[0]
    return flops


def flops_per_image(model: DeepDDF, height: int, width: int, rays: int | None = None) -> int:
    """Counted FLOPs of one rendered image: f_d once, f_mlp once per queried ray (``rays``, by
    default every pixel; :func:`entering_rays` for what ``render_depth`` queries)."""
    return decoder_flops(model) + (height * width if rays is None else rays) * mlp_flops_per_ray(
        model
    )


def entering_rays(
    intrinsics: torch.Tensor, cam_to_obj: torch.Tensor, size: int, radius: float
) -> int:
    """Pixels of one ``size``² view whose rays cross the ball of ``radius`` (the model's
    ``surface_radius``) ahead of the camera: the rays ``render_depth`` queries (no other can hit;
    the others are skipped). intrinsics (1, 3, 3), cam_to_obj (1, 4, 4)."""
    directions, _ = pixel_rays(intrinsics, size, size)
    return int(crosses_surface_ball(cam_to_obj, directions.reshape(1, -1, 3), radius).sum())
