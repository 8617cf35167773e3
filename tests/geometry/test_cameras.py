import math

import pytest
import torch

from geometry.cameras import (
    depth_to_points,
    intrinsics_from_fov,
    look_at,
    pixel_grid,
    pixel_rays,
    project,
    ray_distance_to_z_depth,
    unproject,
    world_rays,
    z_depth_to_ray_distance,
)
from geometry.rotations import random_rotations


def test_intrinsics_from_fov_closed_form():
    K = intrinsics_from_fov(60.0, 48, 64, dtype=torch.float64)
    assert K[0, 0].item() == pytest.approx(32.0 / math.tan(math.radians(30.0)))
    assert K[0, 0] == K[1, 1]
    assert (K[0, 2].item(), K[1, 2].item()) == (31.5, 23.5)
    # the left edge of the image (u = -0.5) is seen at half the field of view
    edge = unproject(
        K, torch.tensor([-0.5, 23.5], dtype=torch.float64), torch.tensor(1.0, dtype=torch.float64)
    )
    assert math.degrees(math.atan2(-edge[0].item(), edge[2].item())) == pytest.approx(30.0)
    with pytest.raises(ValueError, match="fov"):
        intrinsics_from_fov(180.0, 4, 4)
    with pytest.raises(ValueError, match="image size"):
        intrinsics_from_fov(60.0, 0, 4)


def test_project_unproject_round_trip_and_closed_form():
    K = intrinsics_from_fov(50.0, 32, 40, dtype=torch.float64)
    points = torch.tensor(
        [[0.1, -0.2, 2.0], [0.0, 0.0, 1.0], [-0.3, 0.4, 0.7]], dtype=torch.float64
    )
    pixels = project(K, points)
    expected = torch.stack(
        [
            K[0, 0] * points[:, 0] / points[:, 2] + K[0, 2],
            K[1, 1] * points[:, 1] / points[:, 2] + K[1, 2],
        ],
        dim=-1,
    )
    torch.testing.assert_close(pixels, expected)
    torch.testing.assert_close(unproject(K, pixels, points[:, 2]), points)


def test_depth_to_points_matches_naive_loop():
    K = intrinsics_from_fov(60.0, 5, 6, dtype=torch.float64)
    depth = torch.rand(1, 5, 6, dtype=torch.float64) + 0.5
    depth[0, 1, 2] = 0.0
    points = depth_to_points(depth, K[None])
    for v in range(5):
        for u in range(6):
            z = depth[0, v, u]
            expected = torch.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z])
            torch.testing.assert_close(points[0, v, u], expected)


def test_pixel_rays_are_unit_and_project_to_their_pixels():
    K = intrinsics_from_fov(70.0, 8, 12, dtype=torch.float64)
    directions, z_per_distance = pixel_rays(K, 8, 12)
    assert directions.shape == (8, 12, 3)
    torch.testing.assert_close(directions.norm(dim=-1), torch.ones(8, 12, dtype=torch.float64))
    torch.testing.assert_close(project(K, directions), pixel_grid(8, 12, dtype=torch.float64))
    torch.testing.assert_close(z_per_distance, directions[..., 2])


def test_z_depth_and_ray_distance_convert_both_ways():
    K = intrinsics_from_fov(60.0, 6, 6, dtype=torch.float64)
    depth = torch.rand(2, 6, 6, dtype=torch.float64) + 0.2
    depth[:, 0, 0] = 0.0
    distance = z_depth_to_ray_distance(depth, K)
    points = depth_to_points(depth, K.expand(2, 3, 3))
    torch.testing.assert_close(distance, points.norm(dim=-1))
    torch.testing.assert_close(ray_distance_to_z_depth(distance, K), depth)
    assert (distance[:, 0, 0] == 0).all()


def test_world_rays_follow_the_camera_pose():
    K = intrinsics_from_fov(60.0, 4, 5, dtype=torch.float64)
    pose = torch.eye(4, dtype=torch.float64).repeat(2, 1, 1)
    pose[:, :3, :3] = random_rotations(2, torch.Generator().manual_seed(0), dtype=torch.float64)
    pose[:, :3, 3] = torch.tensor([[1.0, 2.0, 3.0], [-1.0, 0.0, 0.5]], dtype=torch.float64)
    origins, directions = world_rays(K, pose, 4, 5)
    torch.testing.assert_close(origins, pose[:, :3, 3])
    camera_dirs, _ = pixel_rays(K, 4, 5)
    for b in range(2):
        torch.testing.assert_close(directions[b, 2, 3], pose[b, :3, :3] @ camera_dirs[2, 3])


def test_look_at_sees_target_at_principal_point_with_up_pointing_up():
    K = intrinsics_from_fov(60.0, 9, 9, dtype=torch.float64)
    eye = torch.tensor([[1.0, 2.0, -3.0], [0.0, 5.0, 0.0], [0.0, -2.0, 0.0]], dtype=torch.float64)
    target = torch.tensor([[0.2, 0.1, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]], dtype=torch.float64)
    pose = look_at(eye, target)
    rotation = pose[:, :3, :3]
    torch.testing.assert_close(
        rotation.mT @ rotation, torch.eye(3, dtype=torch.float64).expand(3, 3, 3)
    )
    torch.testing.assert_close(torch.linalg.det(rotation), torch.ones(3, dtype=torch.float64))
    world_to_cam = torch.linalg.inv(pose)
    target_cam = (world_to_cam[:, :3, :3] @ target[..., None]).squeeze(-1) + world_to_cam[:, :3, 3]
    torch.testing.assert_close(project(K, target_cam), K[:2, 2].expand(3, 2))
    above = target[0] + torch.tensor([0.0, 0.3, 0.0], dtype=torch.float64)
    above_cam = world_to_cam[0, :3, :3] @ above + world_to_cam[0, :3, 3]
    assert project(K, above_cam)[1] < K[1, 2]  # world up is image up (smaller row)
    with pytest.raises(ValueError, match="coincide"):
        look_at(target, target)
