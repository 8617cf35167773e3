"""DIST-style inference through the sphere tracer on a field with a closed form: a sphere whose
radius is the latent's first entry (a stand-in with DeepSDF's ``sdf_of`` interface)."""

import torch
from torch import nn

from estimation.sdf_shape_inference import (
    infer_sdf_latent,
    traced_inverse_distance,
    traced_point_cloud,
)
from estimation.shape_inference import sphere_cameras
from estimation.sphere_tracing import trace_depth
from estimation.sphere_tracing_settings import TracingSettings

SETTINGS = TracingSettings(threshold=1e-6)


class RadiusField(nn.Module):
    """``sdf(x) = |x| − (0.2 + z_0)``; a parameter so that freezing and eval mode can be checked."""

    def __init__(self):
        super().__init__()
        self.offset = nn.Parameter(torch.tensor(0.2, dtype=torch.float64))

    def sdf_of(self, latent: torch.Tensor):
        return lambda points: torch.linalg.vector_norm(points, dim=-1) - (self.offset + latent[0])


def observed(radius: float, size: int = 24):
    directions = torch.tensor([[0.0, 0.0, 1.0], [0.6, 0.8, 0.0]], dtype=torch.float64)
    intrinsics, poses = sphere_cameras(size, directions=directions)
    field = lambda points: torch.linalg.vector_norm(points, dim=-1) - radius  # noqa: E731
    traced = [trace_depth(field, intrinsics, pose, size, size, SETTINGS) for pose in poses]
    depth = torch.stack([t.depth for t in traced])
    mask = torch.stack([t.mask for t in traced])
    return depth, mask, intrinsics.expand(2, 3, 3), poses


def test_the_fitted_latent_recovers_the_observed_radius_and_the_network_is_left_as_it_was():
    model = RadiusField().train()
    depth, mask, intrinsics, poses = observed(0.3, size=12)
    latent = infer_sdf_latent(
        model,
        torch.zeros(2, dtype=torch.float64),
        depth,
        mask,
        intrinsics,
        poses,
        steps=60,
        lr=1e-2,
        lambda_latent=0.0,
        settings=TracingSettings(threshold=1e-6, levels=(1,)),
    )
    assert abs(float(latent[0]) - 0.1) < 5e-3  # radius 0.2 + z_0 = 0.3
    assert model.training and model.offset.requires_grad and float(model.offset.detach()) == 0.2


def test_inverse_distances_are_one_over_the_ray_length_to_the_sphere():
    model = RadiusField()
    _, _, intrinsics, poses = observed(0.3, size=8)
    inverse = traced_inverse_distance(
        model, torch.tensor([0.1, 0.0], dtype=torch.float64), intrinsics, poses, 8, 8, SETTINGS
    )
    # the central pixels' rays pass near the centre: their ray length is about 1 - 0.3 from the unit
    # sphere
    centre = inverse.reshape(2, 8, 8)[:, 3:5, 3:5]
    assert torch.all((centre > 1 / 0.72) & (centre < 1 / 0.7 + 1e-6))
    assert torch.all(inverse.reshape(2, 8, 8)[:, 0, 0] == 0)  # corner rays miss a radius-0.3 sphere


def test_the_traced_cloud_lies_on_the_sphere():
    cloud = traced_point_cloud(
        RadiusField(),
        torch.tensor([0.15, 0.0], dtype=torch.float64),
        image_size=16,
        settings=SETTINGS,
    )
    assert len(cloud) > 6 * 50
    torch.testing.assert_close(
        torch.linalg.vector_norm(cloud, dim=-1),
        torch.full((len(cloud),), 0.35, dtype=torch.float64),
        atol=1e-5,
        rtol=0,
    )
