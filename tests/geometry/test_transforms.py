import numpy as np
import torch
from scipy.spatial.transform import Rotation

from geometry.transforms import (
    compose,
    decompose_sim3,
    invert_affine,
    sim3_matrix,
    transform_directions,
    transform_points,
)


def random_pose(n: int, seed: int):
    generator = torch.Generator().manual_seed(seed)
    rotation = torch.from_numpy(Rotation.random(n, random_state=seed).as_matrix())
    scale = torch.rand(n, 3, generator=generator, dtype=torch.float64) * 1.5 + 0.5
    translation = torch.randn(n, 3, generator=generator, dtype=torch.float64)
    return rotation, scale, translation


def test_sim3_applies_x_world_equals_r_s_x_plus_p_like_a_naive_loop():
    rotation, scale, translation = random_pose(5, 0)
    points = torch.randn(5, 7, 3, dtype=torch.float64)
    result = transform_points(sim3_matrix(rotation, scale, translation), points)
    for b in range(5):
        for n in range(7):
            expected = rotation[b] @ (scale[b] * points[b, n]) + translation[b]
            torch.testing.assert_close(result[b, n], expected)


def test_invert_compose_and_decompose_round_trip():
    rotation, scale, translation = random_pose(6, 1)
    matrix = sim3_matrix(rotation, scale, translation)
    identity = torch.eye(4, dtype=torch.float64).expand(6, 4, 4)
    torch.testing.assert_close(compose(matrix, invert_affine(matrix)), identity)
    torch.testing.assert_close(compose(invert_affine(matrix), matrix), identity)
    # the closed-form inverse of a Sim(3): x_obj = diag(1/s) R^T (x - p)
    points = torch.randn(6, 4, 3, dtype=torch.float64)
    expected = ((points - translation[:, None]) @ rotation) / scale[:, None]
    torch.testing.assert_close(transform_points(invert_affine(matrix), points), expected)
    r, s, p = decompose_sim3(matrix)
    torch.testing.assert_close(r, rotation)
    torch.testing.assert_close(s, scale)
    torch.testing.assert_close(p, translation)


def test_compose_is_sequential_application():
    a = sim3_matrix(*random_pose(3, 2))
    b = sim3_matrix(*random_pose(3, 3))
    c = sim3_matrix(*random_pose(3, 4))
    points = torch.randn(3, 5, 3, dtype=torch.float64)
    expected = transform_points(a, transform_points(b, transform_points(c, points)))
    torch.testing.assert_close(transform_points(compose(a, b, c), points), expected)


def test_directions_under_anisotropic_scale_keep_points_on_the_ray():
    matrix = sim3_matrix(*random_pose(4, 5))
    origins = torch.randn(4, 10, 3, dtype=torch.float64)
    directions = torch.nn.functional.normalize(torch.randn(4, 10, 3, dtype=torch.float64), dim=-1)
    distance = torch.rand(4, 10, dtype=torch.float64) * 3
    mapped_dirs, factor = transform_directions(matrix, directions)
    torch.testing.assert_close(mapped_dirs.norm(dim=-1), torch.ones(4, 10, dtype=torch.float64))
    # the point at distance t in frame b is at distance t * factor along the mapped ray in frame a
    expected = transform_points(matrix, origins + distance[..., None] * directions)
    mapped_origins = transform_points(matrix, origins)
    torch.testing.assert_close(
        mapped_origins + (distance * factor)[..., None] * mapped_dirs, expected
    )
    # anisotropic: factor varies by ray
    assert not np.allclose(factor.numpy(), factor.numpy()[0, 0])
