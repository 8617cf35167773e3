"""OnlineEstimator: frames fed one by one give the batch loop's estimates, in the caller's world frame."""

import math

import pytest
import torch

from benchmarks.synthetic_scene import build_networks, synthetic_scene
from estimation.loop import estimate_shape_and_pose
from estimation.online import UPRIGHT_IN_CAMERA, OnlineEstimator
from geometry.rotations import rotation_about_y
from geometry.transforms import sim3_matrix
from networks.estimate import Estimate

VIEWS, SIZE, PER_FRAME = 3, 32, 2


@pytest.fixture(scope="module")
def setting():
    """Tiny networks whose update heads are random (untrained ones return the identity update) and one
    trajectory rendered by the DeepDDF."""
    network, deepddf = build_networks("tiny", torch.device("cpu"), seed=1)
    torch.manual_seed(2)
    with torch.no_grad():
        for head in network.update_heads.mlps.values():
            torch.nn.init.normal_(head[-1].weight, std=0.05)
    return network.eval(), deepddf.eval(), synthetic_scene(deepddf, VIEWS, SIZE, batch=1)


def frames(scene):
    views = scene.views
    return [(views.depth[0, k], views.mask[0, k], views.intrinsics[0, k], views.cam_to_world[0, k])
            for k in range(VIEWS)]


def test_frame_by_frame_equals_the_batch_loop(setting):
    network, deepddf, scene = setting
    with torch.no_grad():
        batch = estimate_shape_and_pose(network, deepddf, scene.views, scene.initial, iterations=VIEWS * PER_FRAME,
                                        views_every=PER_FRAME, crop_size=SIZE).estimates
    online = OnlineEstimator(network, deepddf, torch.zeros(deepddf.config.latent_dim), PER_FRAME, crop_size=SIZE)
    for k, frame in enumerate(frames(scene)):
        result = online.add_frame(*frame, initial=scene.initial if k == 0 else None)
        expected = batch[(k + 1) * PER_FRAME]
        assert (result.frames, result.iterations) == (k + 1, (k + 1) * PER_FRAME)
        torch.testing.assert_close(result.translation, expected.p[0], rtol=1e-4, atol=1e-5)
        torch.testing.assert_close(result.rotation, expected.rotation()[0], rtol=1e-4, atol=1e-5)
        torch.testing.assert_close(result.scale, expected.s[0], rtol=1e-4, atol=1e-5)
        torch.testing.assert_close(result.latent, expected.z[0], rtol=1e-4, atol=1e-5)
        assert result.silhouette_mismatch.shape == (k + 1,)
        assert ((result.silhouette_mismatch >= 0) & (result.silhouette_mismatch <= 1)).all()
    assert not torch.equal(batch[-1].p, scene.initial.p)  # the random heads do move the estimate
    online.reset()
    assert online.add_frame(*frames(scene)[0], initial=scene.initial).frames == 1


def test_estimates_follow_the_callers_world_frame(setting):
    """With every pose (and the initial estimate) moved by one rigid W, the estimates move by W."""
    network, deepddf, scene = setting
    world = sim3_matrix(rotation_about_y(torch.tensor([0.7])), torch.ones(1, 3), torch.tensor([[0.3, -1.0, 2.0]]))[0]
    initial = scene.initial
    moved_initial = Estimate.from_pose(world[:3, :3] @ initial.rotation(), initial.s,
                                       (world[:3, :3] @ initial.p[0] + world[:3, 3])[None], initial.z)
    plain = OnlineEstimator(network, deepddf, torch.zeros(deepddf.config.latent_dim), PER_FRAME, crop_size=SIZE)
    moved = OnlineEstimator(network, deepddf, torch.zeros(deepddf.config.latent_dim), PER_FRAME, crop_size=SIZE)
    for k, (depth, mask, intrinsics, pose) in enumerate(frames(scene)):
        a = plain.add_frame(depth, mask, intrinsics, pose, initial=initial if k == 0 else None)
        b = moved.add_frame(depth, mask, intrinsics, world @ pose, initial=moved_initial if k == 0 else None)
        torch.testing.assert_close(b.translation, world[:3, :3] @ a.translation + world[:3, 3], rtol=1e-4, atol=1e-5)
        torch.testing.assert_close(b.rotation, world[:3, :3] @ a.rotation, rtol=1e-4, atol=1e-5)
        torch.testing.assert_close(b.latent, a.latent, rtol=1e-4, atol=1e-5)


def test_the_default_start_is_the_median_of_the_first_frames_points(setting):
    network, deepddf, scene = setting
    depth, mask, intrinsics, _ = frames(scene)[0]
    online = OnlineEstimator(network, deepddf, torch.full((deepddf.config.latent_dim,), 0.5), crop_size=SIZE,
                             initial_scale=1.5)
    start = online.initial_estimate(depth, mask, intrinsics)
    rows, columns = torch.nonzero(mask & (depth > 0), as_tuple=True)
    z = depth[rows, columns]
    fx, fy, cx, cy = intrinsics[0, 0], intrinsics[1, 1], intrinsics[0, 2], intrinsics[1, 2]
    points = torch.stack([(columns - cx) * z / fx, (rows - cy) * z / fy, z], dim=-1)  # pinhole by hand
    torch.testing.assert_close(start.p[0], points.median(dim=0).values)
    torch.testing.assert_close(start.rotation()[0], UPRIGHT_IN_CAMERA)
    assert start.rotation()[0][:, 1].tolist() == [0.0, -1.0, 0.0]  # object up = camera up
    torch.testing.assert_close(start.s, torch.full((1, 3), 1.5))
    assert bool((start.z == 0.5).all())
    with pytest.raises(ValueError, match="holds no valid depth"):
        online.initial_estimate(depth, torch.zeros_like(mask), intrinsics)
    online.add_frame(*frames(scene)[0])
    with pytest.raises(ValueError, match="initial applies to the first frame"):
        online.add_frame(*frames(scene)[1], initial=scene.initial)
    with pytest.raises(ValueError, match="differs from the first frame"):
        online.add_frame(torch.zeros(SIZE + 1, SIZE), mask, intrinsics, torch.eye(4))
    assert math.isfinite(float(online.add_frame(*frames(scene)[1]).translation.sum()))


@pytest.mark.parametrize("spoil, message", [
    (lambda d, m, k, p: (d, torch.zeros_like(m), k, p), r"frame 1', view 0, field 'mask'"),  # was mask_box's error
    (lambda d, m, k, p: (torch.zeros_like(d), m, k, p),
     r"frame 1', view 0, field 'depth': has NaN/inf or non-positive depth at too many"),
    (lambda d, m, k, p: (d, m, torch.cat([k[:2], torch.zeros(1, 3)]), p), r"frame 1', view 0, field 'intrinsics'"),
])
def test_a_frame_the_batch_path_refuses_is_refused_before_the_trajectory_changes(setting, spoil, message):
    """The frame-by-frame path ran without the batch path's observation checks: intrinsics with last row 0 0 0
    ended in torch's LinAlgError, an empty mask in mask_box's error naming no frame, a mask without valid depth
    was used silently."""
    network, deepddf, scene = setting
    online = OnlineEstimator(network, deepddf, torch.zeros(deepddf.config.latent_dim), crop_size=SIZE)
    first, second = frames(scene)[:2]
    before = online.add_frame(*first)
    with pytest.raises(ValueError, match=message):
        online.add_frame(*spoil(*second))
    assert len(online.frames) == 1 and online.iterations == before.iterations  # nothing was added
    with pytest.raises(ValueError, match=r"scan\.png', view 0, field 'mask'"):
        OnlineEstimator.check_frame(first[0], torch.zeros_like(first[1]), first[2], first[3], "scan.png")
