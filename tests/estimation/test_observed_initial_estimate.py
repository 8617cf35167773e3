"""The real-data initial estimate: the median of the first frame's masked points (against numpy),
the object upright on the floor with a uniformly random yaw, the category's bounding-box diagonal,
the mean latent."""

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation
from scipy.stats import kstest

from estimation.initial_estimate import (
    INITIAL_DIAGONAL_METRES,
    masked_points_median,
    observed_initial_estimate,
)

HEIGHT, WIDTH = 24, 32
K = np.array([[50.0, 0.0, 15.5], [0.0, 55.0, 11.5], [0.0, 0.0, 1.0]])
LATENT = torch.tensor([0.5, -1.0, 2.0, 0.25], dtype=torch.float64)


def pose(rotvec, translation):
    matrix = np.eye(4)
    matrix[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    matrix[:3, 3] = translation
    return matrix


def frame(seed):
    """A tilted depth plane with holes, a rectangle plus scattered pixels as the mask, and a camera
    pose."""
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:HEIGHT, 0:WIDTH].astype(np.float64)
    depth = 2.0 + 0.03 * u - 0.02 * v + 0.1 * rng.random((HEIGHT, WIDTH))
    depth[rng.random((HEIGHT, WIDTH)) < 0.1] = 0.0
    mask = rng.random((HEIGHT, WIDTH)) < 0.05
    mask[5:15, 8 + seed : 20 + seed] = True
    return depth, mask, pose(rng.normal(size=3), rng.normal(size=3) * 2.0)


def world_points(depth, mask, cam_to_world):
    """The world-frame points of the masked pixels with depth, by the pinhole model by hand."""
    rows, columns = np.nonzero(mask & (depth > 0))
    z = depth[rows, columns]
    camera = np.stack(
        [(columns - K[0, 2]) * z / K[0, 0], (rows - K[1, 2]) * z / K[1, 1], z], axis=-1
    )
    return camera @ cam_to_world[:3, :3].T + cam_to_world[:3, 3]


def batch(seeds):
    depth, mask, cam_to_world = (
        torch.from_numpy(np.stack(parts)) for parts in zip(*map(frame, seeds), strict=True)
    )
    return depth, mask, torch.from_numpy(np.stack([K] * len(seeds))), cam_to_world


def test_the_median_of_the_masked_points_matches_numpy():
    depth, mask, intrinsics, cam_to_world = batch([0, 1, 2])
    result = masked_points_median(depth, mask, intrinsics, cam_to_world)
    assert result.dtype == torch.float64 and result.shape == (3, 3)
    parities = set()
    for b in range(3):
        world = world_points(depth[b].numpy(), mask[b].numpy(), cam_to_world[b].numpy())
        # torch.median's choice for an even count: the lower of the two middle values
        np.testing.assert_allclose(
            result[b].numpy(), np.quantile(world, 0.5, axis=0, method="lower"), atol=1e-12
        )
        if len(world) % 2:
            np.testing.assert_allclose(result[b].numpy(), np.median(world, axis=0), atol=1e-12)
        parities.add(len(world) % 2)
    assert parities == {0, 1}  # both an even and an odd number of points


def test_a_sample_without_masked_depth_is_named():
    depth, mask, intrinsics, cam_to_world = batch([0, 1])
    mask[1] = depth[1] == 0  # only pixels without a measurement
    with pytest.raises(ValueError, match="mask: sample 1 holds no valid depth"):
        masked_points_median(depth, mask, intrinsics, cam_to_world)
    with pytest.raises(ValueError, match="mask must be bool"):
        masked_points_median(depth, mask.double(), intrinsics, cam_to_world)
    with pytest.raises(ValueError, match=r"depth must be \(B, H, W\) and mask the same shape"):
        masked_points_median(depth, mask[:, :-1], intrinsics, cam_to_world)
    with pytest.raises(
        ValueError, match=r"intrinsics must be \(2, 3, 3\) and cam_to_world \(2, 4, 4\)"
    ):
        masked_points_median(depth, mask, intrinsics[:1], cam_to_world)


def estimate(ups, diagonals=None, seeds=None, starts=1):
    ups = torch.as_tensor(np.asarray(ups, dtype=np.float64))
    size = len(ups)
    depth, mask, intrinsics, cam_to_world = batch([i % 3 for i in range(size)])
    diagonals = (
        torch.ones(size, dtype=torch.float64) if diagonals is None else torch.as_tensor(diagonals)
    )
    return observed_initial_estimate(
        depth, mask, intrinsics, cam_to_world, ups, diagonals, LATENT, seeds, starts
    )


def test_the_object_stands_on_the_floor_with_the_category_diagonal():
    ups = np.array(
        [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.3, -0.4, 2.0], [0.01, 0.99, -0.1]]
    )
    diagonals = [
        INITIAL_DIAGONAL_METRES[name] for name in ("chair", "display", "cabinet", "table", "chair")
    ]
    result = estimate(ups, diagonals, seeds=list(range(5)))
    rotation = result.rotation().numpy()
    np.testing.assert_allclose(
        rotation[:, :, 1], ups / np.linalg.norm(ups, axis=1, keepdims=True), atol=1e-12
    )
    np.testing.assert_allclose(
        rotation @ rotation.transpose(0, 2, 1), np.broadcast_to(np.eye(3), (5, 3, 3)), atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.det(rotation), 1.0, atol=1e-12)
    # the canonical unit-diagonal box, placed by the estimate, spans the category's diagonal
    corner = np.array([0.3, 0.24, 0.32])
    for b in range(5):
        linear = rotation[b] * result.s[b].numpy()
        assert np.linalg.norm(linear @ corner - linear @ -corner) == pytest.approx(
            diagonals[b], rel=1e-12
        )
    np.testing.assert_allclose(result.s.numpy(), np.repeat(np.array(diagonals)[:, None], 3, axis=1))
    assert INITIAL_DIAGONAL_METRES == {"chair": 1.0, "display": 1.0, "cabinet": 2.0, "table": 2.0}
    depth, mask, intrinsics, cam_to_world = batch([0, 1, 2, 0, 1])
    np.testing.assert_array_equal(
        result.p.numpy(), masked_points_median(depth, mask, intrinsics, cam_to_world)
    )
    assert (
        result.z.shape == (5, 4)
        and bool((result.z == LATENT).all())
        and result.p.dtype == torch.float64
    )


def yaw_angles(red, up):
    """The angles of the red axes about ``up``, against a basis of the floor plane built here."""
    up = up / np.linalg.norm(up)
    first = np.cross(up, [0.6, 0.0, 0.8])
    first /= np.linalg.norm(first)
    second = np.cross(up, first)
    return np.arctan2(red @ second, red @ first) % (2 * math.pi)


@pytest.mark.parametrize("up", [(0.0, 0.0, 1.0), (0.2, 0.9, -0.3)])
def test_yaws_are_uniform_about_the_floor_normal(up):
    n = 2000
    result = estimate(np.tile(up, (n, 1)), seeds=[1000 + i for i in range(n)])
    angles = yaw_angles(result.rotation()[:, :, 0].numpy(), np.asarray(up))
    assert kstest(angles / (2 * math.pi), "uniform").pvalue > 1e-3
    # the first two circular moments vanish for a uniform angle (standard error about 0.016 at this
    # size)
    for k in (1, 2):
        assert abs(np.cos(k * angles).mean()) < 0.06 and abs(np.sin(k * angles).mean()) < 0.06


def test_yaws_are_reproducible_per_sample():
    ups = np.tile([0.0, 0.0, 1.0], (4, 1))
    first = estimate(ups, seeds=[5, 6, 7, 8]).rotation()
    torch.testing.assert_close(estimate(ups, seeds=[5, 6, 7, 8]).rotation(), first, rtol=0, atol=0)
    torch.testing.assert_close(estimate(ups[:1], seeds=[7]).rotation()[0], first[2], rtol=0, atol=0)
    assert len({round(float(a), 6) for a in yaw_angles(first[:, :, 0].numpy(), ups[0])}) == 4
    torch.manual_seed(3)
    drawn = estimate(ups).rotation()
    torch.manual_seed(3)
    torch.testing.assert_close(estimate(ups).rotation(), drawn, rtol=0, atol=0)
    assert not torch.equal(estimate(ups).rotation(), drawn)


def test_multi_starts_are_evenly_spaced_yaws_from_the_single_start():
    ups = np.array([[0.0, 0.0, 1.0], [0.2, 0.9, -0.3]])
    single, many = estimate(ups, seeds=[4, 5]), estimate(ups, seeds=[4, 5], starts=5)
    torch.testing.assert_close(many.p, single.p.repeat_interleave(5, dim=0), rtol=0, atol=0)
    torch.testing.assert_close(many.s, single.s.repeat_interleave(5, dim=0), rtol=0, atol=0)
    for b in range(2):
        rows = many.rotation()[5 * b : 5 * b + 5]
        torch.testing.assert_close(rows[0], single.rotation()[b], rtol=0, atol=1e-12)
        angles = yaw_angles(rows[:, :, 0].numpy(), ups[b])
        np.testing.assert_allclose(
            (np.diff(angles) + math.pi) % (2 * math.pi) - math.pi, 2 * math.pi / 5, atol=1e-9
        )


def test_bad_inputs_are_refused_by_name():
    up = np.tile([0.0, 0.0, 1.0], (2, 1))
    with pytest.raises(ValueError, match="up must be finite and non-zero"):
        estimate([[0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match="up must be finite and non-zero"):
        estimate([[0.0, 0.0, 1.0], [0.0, math.nan, 1.0]])
    with pytest.raises(ValueError, match="diagonal must be positive and finite"):
        estimate(up, [1.0, 0.0])
    with pytest.raises(ValueError, match="diagonal must be positive and finite"):
        estimate(up, [math.inf, 1.0])
    with pytest.raises(ValueError, match=r"up must be \(2, 3\) and diagonal \(2,\)"):
        estimate(up, [1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match=r"seeds: need one per object \(2\), got 1"):
        estimate(up, seeds=[1])
