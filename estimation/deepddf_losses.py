"""DeepDDF's training rays and loss (main text Eq. 3–5, supplement A.2).

    L_DDF = |D⁻¹_est − D⁻¹_gt| + λ_nrm · MAE(n_est, n_gt) + λ_ltn · ‖z‖

Rays are importance-sampled per view: a pixel inside the (dilated) object mask is 100× as likely as
one outside (the supplement's probabilities 0.2 and 2·10⁻³). The supplement draws each pixel
independently (a variable number per view); here a fixed ``rays_per_view`` is drawn without
replacement with those relative weights, which keeps the inside/outside balance and lets views share
one batched tensor. Shapes: B views, N rays, H W pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch.nn import functional as F

from geometry.cameras import pixel_rays


@dataclass
class SampledRays:
    """Rays drawn from a batch of views, all in each view's camera frame.

    Attributes:
        directions: (B, N, 3) unit ray directions. target_inverse: (B, N) ground-truth inverse ray
        distance, 0 off the object. inside: (B, N) bool ground-truth mask. target_normals: (B, N,
            3).
        pixels: (B, N) flat pixel indices.
    """

    directions: torch.Tensor
    target_inverse: torch.Tensor
    inside: torch.Tensor
    target_normals: torch.Tensor
    pixels: torch.Tensor


def inverse_ray_distance(
    depth: torch.Tensor, mask: torch.Tensor, intrinsics: torch.Tensor
) -> torch.Tensor:
    """(B, H, W) z-depth → inverse Euclidean ray distance ``d_z / z``, 0 off the mask."""
    _, z_per_distance = pixel_rays(intrinsics, depth.shape[-2], depth.shape[-1])
    return torch.where(mask, z_per_distance / torch.where(mask, depth, torch.ones_like(depth)), 0.0)


def sample_view_rays(
    batch: dict[str, torch.Tensor],
    rays_per_view: int,
    inside_probability: float = 0.2,
    outside_probability: float = 2e-3,
    dilation: int = 2,
    generator: torch.Generator | None = None,
) -> SampledRays:
    """Importance-sample ``rays_per_view`` pixels of every view (see the module docstring).

    Args:
        batch: ``depth`` (B, H, W), ``mask`` (B, H, W), ``normals`` (B, H, W, 3), ``intrinsics`` (B,
            3, 3).
        dilation: the mask is dilated by this many pixels so that rays near the silhouette are
            sampled.
    """
    depth, mask, intrinsics = batch["depth"], batch["mask"], batch["intrinsics"]
    batch_size, height, width = depth.shape
    if rays_per_view > height * width:
        raise ValueError(
            f"rays_per_view={rays_per_view} exceeds the {height}×{width} pixels of a view"
        )
    dilated = (
        F.max_pool2d(mask[:, None].float(), 2 * dilation + 1, stride=1, padding=dilation)[:, 0] > 0
    )
    weights = torch.where(dilated, inside_probability, outside_probability).reshape(batch_size, -1)
    pixels = torch.multinomial(weights, rays_per_view, replacement=False, generator=generator)
    directions, _ = pixel_rays(intrinsics, height, width)

    def gather(image: torch.Tensor) -> torch.Tensor:
        flat = image.reshape(batch_size, height * width, -1)
        return flat.gather(1, pixels[..., None].expand(-1, -1, flat.shape[-1]))

    return SampledRays(
        directions=gather(directions),
        target_inverse=gather(inverse_ray_distance(depth, mask, intrinsics))[..., 0],
        inside=gather(mask)[..., 0],
        target_normals=gather(batch["normals"]),
        pixels=pixels,
    )


def deepddf_loss(
    predicted_inverse: torch.Tensor,
    rays: SampledRays,
    predicted_normals: torch.Tensor,
    normals_valid: torch.Tensor,
    latent: torch.Tensor,
    lambda_normal: float = 1e-2,
    lambda_latent: float = 1e-4,
) -> dict[str, torch.Tensor]:
    """The three terms and their weighted sum.

    The normal term is the mean absolute error of the normal vectors' components on rays inside the
    ground-truth mask where DeepDDF predicts a surface on all three neighbouring rays (0 if there
    are none); the latent term is the mean L2 norm of the batch's codes.

    Returns:
        ``{"loss", "distance", "normal", "latent"}``, scalars.
    """
    distance = (predicted_inverse - rays.target_inverse).abs().mean()
    normal_mask = normals_valid & rays.inside
    if normal_mask.any():
        normal = (predicted_normals[normal_mask] - rays.target_normals[normal_mask]).abs().mean()
    else:
        normal = predicted_normals.sum() * 0.0
    latent_norm = torch.linalg.vector_norm(latent, dim=-1).mean()
    loss = distance + lambda_normal * normal + lambda_latent * latent_norm
    return {"loss": loss, "distance": distance, "normal": normal, "latent": latent_norm}
