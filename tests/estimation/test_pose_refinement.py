"""The pose refinement after the learned iterations (estimation/pose_refinement.py), on the
classical optimisers' scene: observations that are an untrained tiny DeepDDF's own inverse distances
at a known pose and latent, so the truth is where the objective vanishes. Started off the truth in
rotation, translation and scale, the refinement moves the pose towards it and leaves the latent
alone."""

from dataclasses import fields

import pytest
import torch

from estimation.classical import ClassicalSettings, objective, sample_pixels
from estimation.loop import Views
from estimation.pose_refinement import NO_REFINEMENT, PoseRefinement, refine_pose
from metrics.functional.rotation import rotation_error
from networks.estimate import Estimate
from tests.estimation.test_classical import deepddf_of, perturbed, scene


@pytest.fixture(scope="module")
def setting():
    deepddf = deepddf_of()
    views, truth = scene(deepddf, batch=2)
    return deepddf, views, truth


def test_the_pose_approaches_the_truth_and_the_latent_stays(setting):
    deepddf, views, truth = setting
    start = perturbed(truth)
    # a latent that is not the truth's
    start = Estimate(start.p, start.d_g, start.d_r, start.s, start.z + 0.01)
    settings = PoseRefinement(steps=60, lr=0.01, rays_per_view=128)  # 30 sat at the bar on one CPU
    with torch.inference_mode():  # as Lightning's test and predict loops run it
        refined = refine_pose(deepddf, views, start, settings)
    torch.testing.assert_close(refined.z, start.z, rtol=0, atol=0)
    sample = sample_pixels(views, settings.rays_per_view, settings.seed, per_view_position=True)
    # the data term alone
    terms = ClassicalSettings(pixels_per_view=settings.rays_per_view, lambda_latent=0.0)
    with torch.no_grad():
        before, after = (
            objective(deepddf, e, views, sample, views.valid, terms) for e in (start, refined)
        )
    assert (after < 0.5 * before).all(), (before, after)
    for name, error in (
        ("rotation", lambda e: rotation_error(e.rotation(), truth.rotation(), reduction="none")),
        ("translation", lambda e: (e.p - truth.p).norm(dim=1)),
        ("scale", lambda e: (e.s.log() - truth.s.log()).norm(dim=1)),
    ):
        assert (error(refined) < 0.6 * error(start)).all(), (name, error(start), error(refined))


def test_no_steps_return_the_estimate_unchanged(setting):
    deepddf, views, truth = setting
    start = perturbed(truth)
    assert not NO_REFINEMENT.enabled
    unchanged = refine_pose(deepddf, views, start, NO_REFINEMENT)
    for value, original in zip(unchanged.as_tuple(), start.as_tuple(), strict=True):
        torch.testing.assert_close(value, original, rtol=0, atol=0)


@pytest.mark.parametrize(("field", "value"), [("steps", -1), ("lr", 0.0), ("rays_per_view", 0)])
def test_settings_name_the_wrong_field(field, value):
    with pytest.raises(
        ValueError, match=field.replace("_", " ") if field != "rays_per_view" else field
    ):
        PoseRefinement(**{field: value})


def test_a_trajectory_is_refined_alike_whatever_its_batch(setting):
    """The rays are drawn per view position, not per row of the batch: two copies of one trajectory
    refined together end where it ends refined alone."""
    deepddf, views, truth = setting
    start = perturbed(truth)
    settings = PoseRefinement(steps=3, rays_per_view=64)
    together = refine_pose(deepddf, views, start, settings)
    alone = refine_pose(
        deepddf,
        Views(*(getattr(views, f.name)[:1] for f in fields(Views))),
        start.rows(torch.tensor([0])),
        settings,
    )
    for pair, single in zip(together.as_tuple(), alone.as_tuple(), strict=True):
        torch.testing.assert_close(pair, single.expand_as(pair))


def test_rotation_only_keeps_the_translation_and_scale(setting):
    deepddf, views, truth = setting
    start = perturbed(truth)
    refined = refine_pose(
        deepddf, views, start, PoseRefinement(steps=10, rays_per_view=128, rotation_only=True)
    )
    torch.testing.assert_close(refined.p, start.p, rtol=0, atol=0)
    torch.testing.assert_close(refined.s, start.s, rtol=0, atol=1e-6)
    error = [
        rotation_error(e.rotation(), truth.rotation(), reduction="none") for e in (start, refined)
    ]
    assert (error[1] < error[0]).all(), error


def test_latent_rounds_fit_the_views_better_than_the_pose_alone(setting):
    """With a latent that is not the truth's, rounds of latent then pose steps explain every pixel
    of the views better than the pose phase alone, which keeps the latent."""
    deepddf, views, truth = setting
    start = perturbed(truth)
    start = Estimate(start.p, start.d_g, start.d_r, start.s, truth.z + 0.05)
    pose_only = PoseRefinement(steps=10, lr=0.01, rays_per_view=64)
    with_rounds = PoseRefinement(
        steps=10, lr=0.01, rays_per_view=64, latent_rounds=1, latent_steps=10, latent_lr=0.01
    )
    with torch.inference_mode():
        first, rounds = (refine_pose(deepddf, views, start, s) for s in (pose_only, with_rounds))
    torch.testing.assert_close(first.z, start.z, rtol=0, atol=0)
    assert not torch.equal(rounds.z, start.z)
    sample = sample_pixels(views, None, 0)  # every pixel: not the rays either phase drew
    terms = ClassicalSettings(pixels_per_view=None, lambda_latent=0.0)
    with torch.no_grad():
        fit = [
            objective(deepddf, e, views, sample, views.valid, terms) for e in (start, first, rounds)
        ]
    assert (fit[2] < fit[1]).all() and (fit[1] < fit[0]).all(), fit
