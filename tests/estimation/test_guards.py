"""The estimate's guards (estimation/guards.py): the observed box against a per-pixel loop, the
clamps, the errors."""

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from estimation.guards import SCALE_LIMITS, TRANSLATION_MARGIN, bounds_of_views, guarded, view_boxes
from networks.estimate import Estimate

HEIGHT, WIDTH = 7, 9


def random_views(seed=0):
    """2 trajectories × 3 views of sparse masks with random depths (some masked pixels without a
    measurement), random rigid cameras, fx ≠ fy and an off-centre principal point."""
    rng = np.random.default_rng(seed)
    depth = rng.uniform(1.0, 4.0, (2, 3, HEIGHT, WIDTH))
    depth[rng.random(depth.shape) < 0.2] = 0.0
    mask = rng.random(depth.shape) < 0.3
    intrinsics = np.tile(
        np.array([[11.0, 0.0, 4.3], [0.0, 9.0, 3.1], [0.0, 0.0, 1.0]]), (2, 3, 1, 1)
    )
    cam_to_world = np.tile(np.eye(4), (2, 3, 1, 1))
    cam_to_world[..., :3, :3] = (
        Rotation.random(6, random_state=seed).as_matrix().reshape(2, 3, 3, 3)
    )
    cam_to_world[..., :3, 3] = rng.normal(0.0, 1.0, (2, 3, 3))
    return depth, mask, intrinsics, cam_to_world


def naive_bounds(depth, mask, intrinsics, cam_to_world, active):
    """Every observed pixel unprojected by hand, (u, v) = (column, row), then the widened box per
    trajectory."""
    bounds = np.empty((len(depth), 2, 3))
    for b in range(len(depth)):
        points = []
        for k in np.flatnonzero(active[b]):
            (fx, _, cx), (_, fy, cy), _ = intrinsics[b, k]
            for v in range(HEIGHT):
                for u in range(WIDTH):
                    d = depth[b, k, v, u]
                    if mask[b, k, v, u] and d > 0:
                        camera = np.array([(u - cx) * d / fx, (v - cy) * d / fy, d])
                        points.append(
                            cam_to_world[b, k, :3, :3] @ camera + cam_to_world[b, k, :3, 3]
                        )
        if not points:
            bounds[b] = [[-np.inf] * 3, [np.inf] * 3]
            continue
        lower, upper = np.min(points, axis=0), np.max(points, axis=0)
        margin = TRANSLATION_MARGIN * (upper - lower).max()
        bounds[b] = [lower - margin, upper + margin]
    return bounds


@pytest.mark.parametrize(
    "active",
    [[[True, False, True], [True, True, True]], [[False, True, False], [False, False, False]]],
)
def test_observed_bounds_match_a_pixel_loop(active):
    depth, mask, intrinsics, cam_to_world = random_views()
    active = np.array(active)
    expected = naive_bounds(depth, mask, intrinsics, cam_to_world, active)
    bounds = bounds_of_views(
        view_boxes(*(torch.from_numpy(a) for a in (depth, mask, intrinsics, cam_to_world))),
        torch.from_numpy(active),
    )
    assert bounds.shape == (2, 2, 3)
    np.testing.assert_allclose(bounds.numpy(), expected, rtol=1e-12, atol=1e-12)
    # a view more (or fewer) changes the box: the active views, not all of them, count
    assert not np.allclose(
        expected, naive_bounds(depth, mask, intrinsics, cam_to_world, np.ones_like(active))
    )


def estimate_at(p, s):
    batch = len(p)
    return Estimate(
        p=torch.tensor(p, dtype=torch.float64, requires_grad=True),
        d_g=torch.tensor([[0.0, 1, 0]] * batch),
        d_r=torch.tensor([[1.0, 0, 0]] * batch),
        s=torch.tensor(s, dtype=torch.float64),
        z=torch.zeros(batch, 4),
    )


def test_guard_clamps_the_translation_into_the_bounds_and_lets_gradients_through_inside():
    bounds = torch.tensor(
        [[[-1.0, 0.0, 2.0], [1.0, 0.5, 4.0]], [[-np.inf] * 3, [np.inf] * 3]], dtype=torch.float64
    )
    estimate = estimate_at([[5.0, 0.25, -3.0], [1e6, -1e6, 3.0]], [[1.0] * 3] * 2)
    clamped = guarded(estimate, 0, bounds)
    assert clamped.p.tolist() == [[1.0, 0.25, 2.0], [1e6, -1e6, 3.0]]
    clamped.p.sum().backward()
    assert estimate.p.grad.tolist() == [[0.0, 1.0, 0.0], [1.0, 1.0, 1.0]]
    # no bounds: the translation is not guarded
    assert torch.equal(guarded(estimate, 0).p, estimate.p)


def test_guard_clamps_the_scale_and_names_non_finite_parameters():
    estimate = estimate_at([[0.0] * 3] * 2, [[1e-4, 1.0, 1e4], [1.0, 1.0, 1.0]])
    clamped = guarded(estimate, 3)
    assert clamped.s[0].tolist() == pytest.approx([SCALE_LIMITS[0], 1.0, SCALE_LIMITS[1]])
    assert clamped.s[1].tolist() == [1.0] * 3
    estimate.z[1, 2] = float("nan")
    with pytest.raises(FloatingPointError, match="iteration 3: the estimate's z"):
        guarded(estimate, 3)
