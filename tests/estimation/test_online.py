"""OnlineEstimator: frames fed one by one give the batch loop's estimates, in the caller's world
frame."""

import math

import pytest
import torch

from benchmarks.synthetic_scene import build_networks, synthetic_scene
from estimation.loop import Views, estimate_shape_and_pose
from estimation.multi_start import MultiStart
from estimation.online import UPRIGHT_IN_CAMERA, OnlineEstimator
from geometry.rotations import rotation_about_y
from geometry.transforms import sim3_matrix
from networks.estimate import Estimate

VIEWS, SIZE, PER_FRAME = 3, 32, 2


@pytest.fixture(scope="module")
def setting():
    """Tiny networks whose update heads are random (untrained ones return the identity update) and
    one trajectory rendered by the DeepDDF."""
    network, deepddf = build_networks("tiny", torch.device("cpu"), seed=1)
    torch.manual_seed(2)
    with torch.no_grad():
        for head in network.update_heads.mlps.values():
            torch.nn.init.normal_(head[-1].weight, std=0.05)
    return network.eval(), deepddf.eval(), synthetic_scene(deepddf, VIEWS, SIZE, batch=1)


def frames(scene):
    views = scene.views
    return [
        (views.depth[0, k], views.mask[0, k], views.intrinsics[0, k], views.cam_to_world[0, k])
        for k in range(VIEWS)
    ]


def test_frame_by_frame_equals_the_batch_loop(setting):
    network, deepddf, scene = setting
    with torch.no_grad():
        batch = estimate_shape_and_pose(
            network,
            deepddf,
            scene.views,
            scene.initial,
            iterations=VIEWS * PER_FRAME,
            views_every=PER_FRAME,
            crop_size=SIZE,
        ).estimates
    online = OnlineEstimator(
        network, deepddf, torch.zeros(deepddf.config.latent_dim), PER_FRAME, crop_size=SIZE
    )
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
    world = sim3_matrix(
        rotation_about_y(torch.tensor([0.7])), torch.ones(1, 3), torch.tensor([[0.3, -1.0, 2.0]])
    )[0]
    initial = scene.initial
    moved_initial = Estimate.from_pose(
        world[:3, :3] @ initial.rotation(),
        initial.s,
        (world[:3, :3] @ initial.p[0] + world[:3, 3])[None],
        initial.z,
    )
    plain = OnlineEstimator(
        network, deepddf, torch.zeros(deepddf.config.latent_dim), PER_FRAME, crop_size=SIZE
    )
    moved = OnlineEstimator(
        network, deepddf, torch.zeros(deepddf.config.latent_dim), PER_FRAME, crop_size=SIZE
    )
    for k, (depth, mask, intrinsics, pose) in enumerate(frames(scene)):
        a = plain.add_frame(depth, mask, intrinsics, pose, initial=initial if k == 0 else None)
        b = moved.add_frame(
            depth, mask, intrinsics, world @ pose, initial=moved_initial if k == 0 else None
        )
        torch.testing.assert_close(
            b.translation, world[:3, :3] @ a.translation + world[:3, 3], rtol=1e-4, atol=1e-5
        )
        torch.testing.assert_close(b.rotation, world[:3, :3] @ a.rotation, rtol=1e-4, atol=1e-5)
        torch.testing.assert_close(b.latent, a.latent, rtol=1e-4, atol=1e-5)


def test_the_default_start_is_the_median_of_the_first_frames_points(setting):
    network, deepddf, scene = setting
    depth, mask, intrinsics, _ = frames(scene)[0]
    online = OnlineEstimator(
        network,
        deepddf,
        torch.full((deepddf.config.latent_dim,), 0.5),
        crop_size=SIZE,
        initial_scale=1.5,
    )
    start = online.initial_estimate(depth, mask, intrinsics)
    rows, columns = torch.nonzero(mask & (depth > 0), as_tuple=True)
    z = depth[rows, columns]
    fx, fy, cx, cy = intrinsics[0, 0], intrinsics[1, 1], intrinsics[0, 2], intrinsics[1, 2]
    # pinhole by hand
    points = torch.stack([(columns - cx) * z / fx, (rows - cy) * z / fy, z], dim=-1)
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


@pytest.mark.parametrize(
    "spoil, message",
    [
        (
            lambda d, m, k, p: (d, torch.zeros_like(m), k, p),
            r"frame 1', view 0, field 'mask'",
        ),  # was mask_box's error
        (
            lambda d, m, k, p: (torch.zeros_like(d), m, k, p),
            r"frame 1', view 0, field 'depth': has NaN/inf or non-positive depth at too many",
        ),
        (
            lambda d, m, k, p: (d, m, torch.cat([k[:2], torch.zeros(1, 3)]), p),
            r"frame 1', view 0, field 'intrinsics'",
        ),
    ],
)
def test_a_frame_the_batch_path_refuses_is_refused_before_the_trajectory_changes(
    setting, spoil, message
):
    """The frame-by-frame path ran without the batch path's observation checks: intrinsics with last
    row 0 0 0 ended in torch's LinAlgError, an empty mask in mask_box's error naming no frame, a
    mask without valid depth was used silently."""
    network, deepddf, scene = setting
    online = OnlineEstimator(
        network, deepddf, torch.zeros(deepddf.config.latent_dim), crop_size=SIZE
    )
    first, second = frames(scene)[:2]
    before = online.add_frame(*first)
    with pytest.raises(ValueError, match=message):
        online.add_frame(*spoil(*second))
    assert len(online.frames) == 1 and online.iterations == before.iterations  # nothing was added
    with pytest.raises(ValueError, match=r"scan\.png', view 0, field 'mask'"):
        OnlineEstimator.check_frame(
            first[0], torch.zeros_like(first[1]), first[2], first[3], "scan.png"
        )


def hypotheses(scene, count: int) -> Estimate:
    """``count`` starts: the scene's initial estimate turned about its own up axis by 0°, 90°, …"""
    turns = rotation_about_y(torch.arange(count) * (2 * math.pi / count))
    initial = scene.initial
    rotation = initial.rotation() @ turns
    return Estimate.from_pose(
        rotation,
        initial.s.expand(count, -1),
        initial.p.expand(count, -1),
        initial.z.expand(count, -1),
    )


@pytest.mark.parametrize(
    "schedule", [MultiStart(3, scored_after=None), MultiStart(3, scored_after=2, kept=1)]
)
def test_multi_start_reports_the_best_scored_hypothesis_as_if_it_ran_alone(setting, schedule):
    """Each report is the best-scored of the running hypotheses (each run alone by a single-start
    estimator: the reference); with pruning after the first frame only its best hypothesis goes
    on."""
    network, deepddf, scene = setting
    mean = torch.zeros(deepddf.config.latent_dim)
    starts = hypotheses(scene, 3)
    many = OnlineEstimator(network, deepddf, mean, PER_FRAME, crop_size=SIZE, multi_start=schedule)
    alone = [OnlineEstimator(network, deepddf, mean, PER_FRAME, crop_size=SIZE) for _ in range(3)]
    running = [0, 1, 2]
    for k, frame in enumerate(frames(scene)):
        result = many.add_frame(*frame, initial=starts if k == 0 else None)
        reports = {
            h: alone[h].add_frame(
                *frame, initial=starts.rows(torch.tensor([h])) if k == 0 else None
            )
            for h in running
        }
        best = min(running, key=lambda h: reports[h].score)
        assert result.score == pytest.approx(reports[best].score, rel=1e-4, abs=1e-6)
        torch.testing.assert_close(result.rotation, reports[best].rotation, rtol=1e-4, atol=1e-4)
        torch.testing.assert_close(
            result.translation, reports[best].translation, rtol=1e-4, atol=1e-4
        )
        if schedule.scored_after is not None:
            running = [best]
        assert result.hypotheses == len(running)
    with pytest.raises(ValueError, match="give 1 estimate or 3"):
        OnlineEstimator(network, deepddf, mean, crop_size=SIZE, multi_start=schedule).add_frame(
            *frames(scene)[0], initial=hypotheses(scene, 2)
        )


def test_an_up_vector_starts_every_hypothesis_upright_in_the_callers_world(setting):
    network, deepddf, scene = setting
    depth, mask, intrinsics, _ = frames(scene)[0]
    world_from_camera = sim3_matrix(
        torch.tensor([[[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]]),
        torch.ones(1, 3),
        torch.tensor([[0.5, 0.2, 1.4]]),
    )[0]  # camera y down = world -z
    online = OnlineEstimator(
        network,
        deepddf,
        torch.zeros(deepddf.config.latent_dim),
        crop_size=SIZE,
        multi_start=MultiStart(4, scored_after=None),
        up=torch.tensor([0.0, 0.0, 2.0]),
    )
    start = online.initial_estimate(depth, mask, intrinsics, world_from_camera)
    in_world = world_from_camera[:3, :3] @ start.rotation()
    torch.testing.assert_close(
        in_world[:, :, 1], torch.tensor([[0.0, 0.0, 1.0]]).expand(4, 3), atol=1e-6, rtol=0
    )
    red = in_world[:, :, 0]  # the four red axes: 90° apart about up
    torch.testing.assert_close((red[:-1] * red[1:]).sum(-1), torch.zeros(3), atol=1e-6, rtol=0)
    result = online.add_frame(depth, mask, intrinsics, world_from_camera)
    assert result.hypotheses == 4 and 0 < result.score <= 1
    with pytest.raises(ValueError, match="up must be"):
        OnlineEstimator(network, deepddf, torch.zeros(deepddf.config.latent_dim), up=torch.zeros(3))


def test_keep_up_keeps_every_estimate_upright_in_the_callers_world(setting):
    network, deepddf, scene = setting
    world_up = torch.tensor([0.0, 0.0, 1.0])
    online = OnlineEstimator(
        network,
        deepddf,
        torch.zeros(deepddf.config.latent_dim),
        PER_FRAME,
        crop_size=SIZE,
        multi_start=MultiStart(3, scored_after=None, keep_up=True),
        up=world_up,
    )
    free = OnlineEstimator(
        network,
        deepddf,
        torch.zeros(deepddf.config.latent_dim),
        PER_FRAME,
        crop_size=SIZE,
        multi_start=MultiStart(3, scored_after=None),
        up=world_up,
    )
    for frame in frames(scene):
        kept, moved = online.add_frame(*frame), free.add_frame(*frame)
        torch.testing.assert_close(kept.rotation[:, 1], world_up, atol=1e-5, rtol=0)
    assert (moved.rotation[:, 1] - world_up).norm() > 1e-3  # the random heads tilt it otherwise


def test_the_refined_estimate_is_the_batch_refinement_and_later_frames_go_on_from_the_learned_one(
    setting,
):
    """``refined`` equals :func:`estimation.pose_refinement.refine_pose` of the batch loop's
    estimate on the same frames, and refining does not change where the next frame starts."""
    from estimation.pose_refinement import PoseRefinement, refine_pose

    network, deepddf, scene = setting
    settings = PoseRefinement(steps=5, rays_per_view=64)
    online = OnlineEstimator(
        network, deepddf, torch.zeros(deepddf.config.latent_dim), PER_FRAME, crop_size=SIZE
    )
    with pytest.raises(ValueError, match="no frame has been added yet"):
        online.refined(settings)
    plain = OnlineEstimator(
        network, deepddf, torch.zeros(deepddf.config.latent_dim), PER_FRAME, crop_size=SIZE
    )
    first, second = frames(scene)[:2]
    online.add_frame(*first, initial=scene.initial)
    plain.add_frame(*first, initial=scene.initial)
    refined = online.refined(settings)
    one_view = Views(
        *(
            getattr(scene.views, name)[:, :1]
            for name in ("depth", "mask", "intrinsics", "cam_to_world", "valid")
        )
    )
    with torch.no_grad():
        learned = estimate_shape_and_pose(
            network,
            deepddf,
            one_view,
            scene.initial,
            iterations=PER_FRAME,
            views_every=PER_FRAME,
            crop_size=SIZE,
        ).estimates[-1]
    expected = refine_pose(deepddf, one_view, learned, settings)
    torch.testing.assert_close(refined.rotation, expected.rotation()[0], rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(refined.translation, expected.p[0], rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(refined.latent, learned.z[0])
    assert not torch.allclose(refined.rotation, learned.rotation()[0], atol=1e-6)  # it did move
    after, reference = online.add_frame(*second), plain.add_frame(*second)
    torch.testing.assert_close(after.rotation, reference.rotation, rtol=0, atol=0)
