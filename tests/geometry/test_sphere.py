import math

import torch

from geometry.sphere import ray_sphere_intersection, sample_sphere_points


def test_closed_form_cases():
    origins = torch.tensor(
        [[0.0, 0.0, -3.0], [0.0, 0.0, 0.0], [0.0, 2.0, -3.0], [0.0, 0.0, 3.0], [0.0, 1.0, -3.0]],
        dtype=torch.float64,
    )
    directions = torch.tensor([[0.0, 0.0, 1.0]] * 5, dtype=torch.float64)
    t_near, t_far, hit = ray_sphere_intersection(origins, directions)
    # centre, inside, miss, behind, tangent
    assert hit.tolist() == [
        True,
        True,
        False,
        False,
        False,
    ]
    torch.testing.assert_close(t_near[:2], torch.tensor([2.0, -1.0], dtype=torch.float64))
    torch.testing.assert_close(t_far[:2], torch.tensor([4.0, 1.0], dtype=torch.float64))
    assert (t_near[2:] == 0).all() and (t_far[2:] == 0).all()


def test_random_rays_land_on_the_sphere():
    generator = torch.Generator().manual_seed(0)
    origins = torch.randn(500, 3, generator=generator, dtype=torch.float64) * 2
    directions = torch.nn.functional.normalize(
        torch.randn(500, 3, generator=generator, dtype=torch.float64), dim=-1
    )
    radius = 1.3
    t_near, t_far, hit = ray_sphere_intersection(origins, directions, radius)
    for t in (t_near, t_far):
        points = origins[hit] + t[hit, None] * directions[hit]
        torch.testing.assert_close(points.norm(dim=-1), torch.full_like(t[hit], radius))
    # independent miss test: distance from the centre to the ray's line and the ray's direction
    closest = origins - (origins * directions).sum(-1, keepdim=True) * directions
    line_crosses = closest.norm(dim=-1) < radius
    in_front = ((origins * directions).sum(-1) < 0) | (origins.norm(dim=-1) < radius)
    assert torch.equal(hit, line_crosses & in_front)
    assert hit.any() and (~hit).any()


def test_gradients_finite_on_hits_and_misses():
    origins = torch.tensor(
        [[0.0, 0.3, -3.0], [0.0, 5.0, -3.0]], dtype=torch.float64, requires_grad=True
    )
    directions = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    t_near, _, _ = ray_sphere_intersection(origins, directions)
    t_near.sum().backward()
    assert torch.isfinite(origins.grad).all()
    # t_near = 3 - sqrt(1 - y^2) for o = (0, y, -3), d = +Z: d/dz = -1, d/dy = y / sqrt(1 - y^2)
    assert origins.grad[0, 2].item() == -1.0
    assert math.isclose(origins.grad[0, 1].item(), 0.3 / math.sqrt(1 - 0.09))
    assert (origins.grad[1] == 0).all()
    assert torch.autograd.gradcheck(lambda o: ray_sphere_intersection(o, directions)[0], (origins,))


def test_sphere_points_are_uniform():
    points = sample_sphere_points(
        20000, radius=2.0, generator=torch.Generator().manual_seed(0), dtype=torch.float64
    )
    torch.testing.assert_close(points.norm(dim=-1), torch.full((20000,), 2.0, dtype=torch.float64))
    assert points.mean(0).abs().max() < 0.05
    # Archimedes: the height z/r of a uniform sphere point is uniform in [-1, 1]
    counts = torch.histc(points[:, 2] / 2.0, bins=4, min=-1, max=1)
    assert (counts - 5000).abs().max() < 300
