import math

import pytest
import torch

from estimation.deepddf_losses import (
    SampledRays,
    deepddf_loss,
    inverse_ray_distance,
    sample_view_rays,
)
from geometry.cameras import intrinsics_from_fov


def plane_view(size=20, depth=2.0):
    K = intrinsics_from_fov(60.0, size, size)
    mask = torch.zeros(1, size, size, dtype=torch.bool)
    mask[0, 7:13, 7:13] = True
    normals = torch.zeros(1, size, size, 3)
    normals[mask] = torch.tensor([0.0, 0.0, -1.0])
    return {
        "depth": torch.where(mask, depth, 0.0),
        "mask": mask,
        "normals": normals,
        "intrinsics": K[None],
    }


def test_inverse_ray_distance_of_a_fronto_parallel_plane():
    view = plane_view()
    K = view["intrinsics"][0]
    inverse = inverse_ray_distance(view["depth"], view["mask"], view["intrinsics"])
    for v, u in [(7, 7), (12, 9), (10, 12)]:
        ray = torch.tensor([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], 1.0])
        assert inverse[0, v, u].item() == pytest.approx(1.0 / (2.0 * ray.norm().item()), rel=1e-6)
    assert (inverse[~view["mask"]] == 0).all()


def test_importance_sampling_draws_the_dilated_mask_first():
    view = plane_view()
    rays = sample_view_rays(
        view, rays_per_view=120, dilation=2, generator=torch.Generator().manual_seed(0)
    )
    pixels = rays.pixels[0]
    assert len(set(pixels.tolist())) == 120  # without replacement
    rows, cols = pixels // 20, pixels % 20
    in_dilated = (rows >= 5) & (rows < 15) & (cols >= 5) & (cols < 15)
    # 100 dilated pixels at 100x the weight of the 300 others: expected ~ 100 of them among 120
    # draws
    assert in_dilated.sum() >= 90
    assert torch.equal(rays.inside[0], view["mask"][0].flatten()[pixels])
    expected_inverse = inverse_ray_distance(view["depth"], view["mask"], view["intrinsics"])[
        0
    ].flatten()[pixels]
    torch.testing.assert_close(rays.target_inverse[0], expected_inverse)
    assert (rays.target_normals[0][rays.inside[0]] == torch.tensor([0.0, 0.0, -1.0])).all()
    with pytest.raises(ValueError, match="exceeds"):
        sample_view_rays(view, rays_per_view=401)


def test_loss_terms_by_hand():
    rays = SampledRays(
        directions=torch.zeros(1, 3, 3),
        target_inverse=torch.tensor([[0.5, 0.0, 0.25]]),
        inside=torch.tensor([[True, False, True]]),
        target_normals=torch.tensor([[[0.0, 0.0, -1.0], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0]]]),
        pixels=torch.zeros(1, 3, dtype=torch.long),
    )
    predicted_inverse = torch.tensor([[0.4, 0.1, 0.25]])
    predicted_normals = torch.tensor([[[0.0, 0.6, -0.8], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]])
    valid = torch.tensor([[True, True, False]])  # the third ray's neighbours missed
    latent = torch.tensor([[3.0, 4.0], [0.0, 1.0]])
    terms = deepddf_loss(
        predicted_inverse,
        rays,
        predicted_normals,
        valid,
        latent,
        lambda_normal=0.5,
        lambda_latent=0.1,
    )
    assert terms["distance"].item() == pytest.approx((0.1 + 0.1 + 0.0) / 3)
    assert terms["normal"].item() == pytest.approx((0.0 + 0.6 + 0.2) / 3)  # only ray 0 counts
    assert terms["latent"].item() == pytest.approx((5.0 + 1.0) / 2)
    assert terms["loss"].item() == pytest.approx(0.2 / 3 + 0.5 * 0.8 / 3 + 0.1 * 3.0)
    nothing = deepddf_loss(
        predicted_inverse, rays, predicted_normals, torch.zeros_like(valid), latent
    )
    assert nothing["normal"].item() == 0.0 and not math.isnan(nothing["loss"].item())
