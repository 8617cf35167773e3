"""estimation.shape_inference.depth_views_to_points against points built by hand (pinhole model)."""

import math

import torch

from estimation.shape_inference import depth_views_to_points, sphere_cameras


def test_points_of_a_fronto_parallel_plane_land_on_the_plane_in_the_object_frame():
    intrinsics, poses = sphere_cameras(
        8, directions=torch.tensor([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    )
    depth = torch.full((2, 8, 8), 0.75)
    mask = torch.zeros(2, 8, 8, dtype=torch.bool)
    mask[0, 2, 5] = mask[1, 7, 0] = True
    points = depth_views_to_points(depth, mask, intrinsics, poses)
    assert points.shape == (2, 3)
    for point, (view, row, column) in zip(points, [(0, 2, 5), (1, 7, 0)], strict=True):
        fx, cx = float(intrinsics[0, 0]), float(intrinsics[0, 2])
        # square, centred
        camera = torch.tensor([(column - cx) / fx * 0.75, (row - cx) / fx * 0.75, 0.75, 1.0])
        torch.testing.assert_close(point, (poses[view] @ camera)[:3])
    # each camera sits on the unit sphere looking at 0: a plane 0.75 in front is 0.25 from 0 along
    # its axis
    assert math.isclose(float(points[0, 2]), 0.25, abs_tol=1e-6) and math.isclose(
        float(points[1, 0]), 0.25, abs_tol=1e-6
    )
