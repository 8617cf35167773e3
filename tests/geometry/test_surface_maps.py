import torch

from geometry.cameras import intrinsics_from_fov
from geometry.rotations import random_rotations
from geometry.surface_maps import surface_map, surface_map_difference


def test_surface_map_matches_naive_per_pixel_formula():
    height, width = 6, 7
    K = intrinsics_from_fov(60.0, height, width, dtype=torch.float64)[None]
    cam_to_world = torch.eye(4, dtype=torch.float64)[None].clone()
    cam_to_world[0, :3, :3] = random_rotations(
        1, torch.Generator().manual_seed(1), dtype=torch.float64
    )
    cam_to_world[0, :3, 3] = torch.tensor([0.2, -0.1, 0.4], dtype=torch.float64)
    rotation = random_rotations(1, torch.Generator().manual_seed(2), dtype=torch.float64)
    scale = torch.tensor([[0.8, 1.1, 1.3]], dtype=torch.float64)
    translation = torch.tensor([[0.5, 0.0, 2.0]], dtype=torch.float64)
    depth = torch.rand(1, height, width, dtype=torch.float64) + 1.0
    depth[0, 0, 1] = 0.0
    mask = torch.ones(1, height, width, dtype=torch.bool)
    mask[0, 3, :] = False
    points, valid = surface_map(depth, mask, K, cam_to_world, rotation, scale, translation)
    assert points.shape == (1, height, width, 3)
    for v in range(height):
        for u in range(width):
            z = depth[0, v, u]
            if not mask[0, v, u] or z == 0:
                assert not valid[0, v, u] and (points[0, v, u] == 0).all()
                continue
            camera = torch.stack(
                [(u - K[0, 0, 2]) / K[0, 0, 0] * z, (v - K[0, 1, 2]) / K[0, 1, 1] * z, z]
            )
            world = cam_to_world[0, :3, :3] @ camera + cam_to_world[0, :3, 3]
            expected = (rotation[0].T @ (world - translation[0])) / scale[0]
            torch.testing.assert_close(points[0, v, u], expected)


def test_empty_mask_gives_zero_map_and_difference_uses_xor():
    K = intrinsics_from_fov(60.0, 4, 4)[None]
    pose = torch.eye(4)[None]
    depth = torch.ones(1, 4, 4)
    empty = torch.zeros(1, 4, 4, dtype=torch.bool)
    points, valid = surface_map(
        depth, empty, K, pose, torch.eye(3)[None], torch.ones(1, 3), torch.zeros(1, 3)
    )
    assert not valid.any() and (points == 0).all() and torch.isfinite(points).all()

    full = torch.ones(1, 4, 4, dtype=torch.bool)
    half = full.clone()
    half[..., :2] = False
    a, valid_a = surface_map(
        depth, full, K, pose, torch.eye(3)[None], torch.ones(1, 3), torch.zeros(1, 3)
    )
    b, valid_b = surface_map(
        2 * depth, half, K, pose, torch.eye(3)[None], torch.ones(1, 3), torch.zeros(1, 3)
    )
    difference, xor = surface_map_difference(a, valid_a, b, valid_b)
    assert torch.equal(xor, full & ~half)
    # z: 1 - 2 or 1 - 0
    torch.testing.assert_close(difference[..., 2], torch.where(half, -1.0, 1.0))
