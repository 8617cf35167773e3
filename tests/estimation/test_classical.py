"""Classical optimisation through DeepDDF (Adam, Levenberg–Marquardt) on scenes whose observations
are an untrained tiny DeepDDF's own inverse distances at a known pose and latent: the objective
falls and the pose approaches the truth, the Jacobian is the finite differences', the scale stays
positive, iteration t sees the loop's views."""

import math
from dataclasses import replace

import pytest
import torch

from estimation.classical import (
    ClassicalSettings,
    objective,
    optimise_shape_and_pose,
    predicted_inverse,
    residual_jacobian,
    retract,
    sample_pixels,
)
from estimation.guards import SCALE_LIMITS, bounds_of_views
from estimation.loop import Views, active_views
from geometry.cameras import intrinsics_from_fov, look_at, pixel_rays
from geometry.rotations import rotation_about_y
from geometry.transforms import invert_affine, sim3_matrix
from networks.deepddf import DeepDDF
from networks.deepddf_config import TINY_DEEPDDF
from networks.deepddf_rendering import query_camera_rays
from networks.estimate import Estimate

PERTURBATION = [0.15, -0.1, 0.12, 0.1, 0.2, -0.1, 0.1, -0.1, 0.05]
"""δp (world units), δω (radians, about the object's axes), δlog s of the start away from the
truth."""


def deepddf_of(dtype=torch.float32, use_voxel_grid=True) -> DeepDDF:
    torch.manual_seed(0)
    return (
        DeepDDF(replace(TINY_DEEPDDF, use_voxel_grid=use_voxel_grid))
        .to(dtype)
        .eval()
        .requires_grad_(False)
    )


def scene(
    deepddf: DeepDDF, views: int = 3, size: int = 24, batch: int = 1
) -> tuple[Views, Estimate]:
    """``batch`` copies of ``views`` cameras 3 units from an object (so its canonical sphere is seen
    whole), on a 90° arc, world = the first camera, and the true (B, ·) estimate. The observations
    are DeepDDF's inverse distances at the truth along every pixel's ray, not thresholded (as the
    objective compares them), written as depth and mask: the truth is where the data term
    vanishes."""
    dtype = next(deepddf.parameters()).dtype
    angles = torch.deg2rad(torch.linspace(0.0, 90.0, views, dtype=dtype))
    elevation = math.radians(20.0)
    eyes = 3.0 * torch.stack(
        [
            math.cos(elevation) * angles.sin(),
            torch.full_like(angles, math.sin(elevation)),
            math.cos(elevation) * angles.cos(),
        ],
        dim=-1,
    )
    scene_from_camera = look_at(eyes, torch.zeros_like(eyes))
    cam_to_world = invert_affine(scene_from_camera[0]) @ scene_from_camera
    world_from_scene = invert_affine(scene_from_camera[0])
    rotation = world_from_scene[:3, :3] @ rotation_about_y(torch.tensor(0.4, dtype=dtype))
    translation = (
        world_from_scene[:3, :3] @ torch.tensor([0.05, 0.0, -0.05], dtype=dtype)
        + world_from_scene[:3, 3]
    )
    generator = torch.Generator().manual_seed(1)
    truth = Estimate.from_pose(
        rotation[None],
        torch.tensor([[0.9, 1.0, 1.1]], dtype=dtype),
        translation[None],
        0.1 * torch.randn(1, deepddf.config.latent_dim, generator=generator).to(dtype),
    )
    intrinsics = intrinsics_from_fov(50.0, size, size).to(dtype).expand(views, 3, 3)
    directions, z_per_distance = pixel_rays(intrinsics, size, size)
    cam_to_obj = invert_affine(sim3_matrix(truth.rotation(), truth.s, truth.p))[0] @ cam_to_world
    with torch.no_grad():
        inverse = query_camera_rays(
            deepddf, truth.z.expand(views, -1), cam_to_obj, directions.reshape(views, -1, 3)
        ).inverse.reshape(views, size, size)
    mask = inverse > 0
    depth = torch.where(mask, z_per_distance / torch.where(mask, inverse, 1.0), 0.0)

    def copies(tensor):
        return tensor[None].expand(batch, *tensor.shape).contiguous()

    observed = Views(
        copies(depth),
        copies(mask),
        copies(intrinsics),
        copies(cam_to_world),
        torch.ones(batch, views, dtype=torch.bool),
    )
    return observed, Estimate(*(value.expand(batch, -1) for value in truth.as_tuple()))


def perturbed(truth: Estimate) -> Estimate:
    delta = torch.zeros(len(truth.p), 9 + truth.z.shape[1], dtype=truth.p.dtype)
    delta[:, :9] = torch.tensor(PERTURBATION, dtype=truth.p.dtype)
    return retract(truth, delta)


@pytest.fixture(scope="module")
def setting():
    deepddf = deepddf_of()
    views, truth = scene(deepddf)
    return deepddf, views, truth


@pytest.mark.parametrize(("method", "steps"), [("adam", 8), ("lm", 2)])
def test_the_objective_falls_and_the_translation_approaches_the_truth(setting, method, steps):
    deepddf, views, truth = setting
    settings = ClassicalSettings(method=method, steps_per_iteration=steps, pixels_per_view=128)
    initial = perturbed(truth)
    result = optimise_shape_and_pose(
        deepddf, views, initial, iterations=6, views_every=2, settings=settings
    )
    assert (
        len(result.estimates) == 7 and len(result.seconds) == 6 and result.attention == [None] * 6
    )
    torch.testing.assert_close(result.estimates[0].p, initial.p)
    every = active_views(views, 5, 2)
    sample = sample_pixels(views, settings.pixels_per_view, settings.seed)
    with torch.no_grad():
        start, end = (
            objective(deepddf, e, views, sample, every, settings)
            for e in (initial, result.estimates[-1])
        )
    assert float(end) < 0.2 * float(start)
    error = [float((e.p - truth.p).norm()) for e in (initial, result.estimates[-1])]
    assert error[1] < error[0] / 5  # 0.22 → 0.011 with either
    assert all(bool((e.s > 0).all()) for e in result.estimates)


def test_levenberg_marquardt_takes_only_steps_that_lower_the_objective(setting):
    """With the views fixed (one view throughout) and a damping that starts far too low, some steps
    overshoot: those are refused (the estimate stays), the others lower Eq. 6, so it never rises."""
    deepddf, views, truth = setting
    settings = ClassicalSettings(
        method="lm", steps_per_iteration=1, pixels_per_view=64, damping=1e-6
    )
    result = optimise_shape_and_pose(
        deepddf, views, perturbed(truth), iterations=6, views_every=100, settings=settings
    )
    sample = sample_pixels(views, settings.pixels_per_view, settings.seed)
    with torch.no_grad():
        values = [
            float(objective(deepddf, e, views, sample, active_views(views, 0, 100), settings))
            for e in result.estimates
        ]
    assert all(after <= before for before, after in zip(values, values[1:], strict=False))
    assert values[-1] < values[0]
    assert any(
        torch.equal(a.p, b.p) for a, b in zip(result.estimates, result.estimates[1:], strict=False)
    )


@pytest.mark.parametrize("use_voxel_grid", [True, False])
def test_the_jacobian_is_the_finite_differences(use_voxel_grid):
    """Two trajectories, the second view of the first inactive (its rows are 0); float64 central
    differences."""
    deepddf = deepddf_of(torch.float64, use_voxel_grid)
    views, truth = scene(deepddf, views=2, size=10, batch=2)
    start = Estimate(*(value.clone() for value in perturbed(truth).as_tuple()))
    start.z[1] = start.z[1] + 0.2
    active = torch.tensor([[True, False], [True, True]])
    sample = sample_pixels(views, 12, seed=3)
    residual, jacobian = residual_jacobian(deepddf, start, views, sample, active)
    assert residual.shape == (2, 24) and jacobian.shape == (2, 24, 9 + deepddf.config.latent_dim)
    differences = torch.zeros_like(jacobian)
    with torch.no_grad():
        base = predicted_inverse(deepddf, start, views, sample, active) - sample.target
        for j in range(jacobian.shape[2]):
            # the latent moves the untrained DeepDDF's output far less
            step = 1e-6 if j < 9 else 1e-5
            delta = torch.zeros(2, jacobian.shape[2], dtype=torch.float64)
            delta[:, j] = step
            plus, minus = (
                predicted_inverse(
                    deepddf, retract(start, s * delta), views, sample, active
                ).reshape(2, -1)
                for s in (1, -1)
            )
            differences[..., j] = (plus - minus) / (2 * step)
    torch.testing.assert_close(
        residual, (base * active[..., None]).reshape(2, -1), rtol=0, atol=1e-12
    )
    assert (jacobian[0, 12:] == 0).all() and jacobian[0, :12, :9].abs().max() > 1e-2
    # the latent's derivatives are far smaller than the pose's
    for block in (
        slice(0, 9),
        slice(9, None),
    ):
        scale = float(differences[..., block].abs().max())
        assert scale > 0
        torch.testing.assert_close(
            jacobian[..., block], differences[..., block], rtol=0, atol=1e-4 * scale
        )


def test_the_scale_stays_positive_and_within_the_loops_limits():
    estimate = Estimate.from_pose(
        torch.eye(3)[None], torch.ones(1, 3), torch.zeros(1, 3), torch.zeros(1, 4)
    )
    delta = torch.zeros(1, 13)
    # a linear step s + δs would turn the first scale negative
    delta[0, 6:9] = torch.tensor([-50.0, 0.0, 50.0])
    assert retract(estimate, delta).s[0].tolist() == pytest.approx(
        [SCALE_LIMITS[0], 1.0, SCALE_LIMITS[1]]
    )


def test_a_runaway_translation_is_kept_in_the_box_of_the_active_views(setting):
    """Adam at lr 30 throws the estimate several object sizes per step: each reported p lies in the
    loop's guard box of the views active at that iteration, and it reaches the box's wall."""
    deepddf, views, truth = setting
    settings = ClassicalSettings(method="adam", steps_per_iteration=3, pixels_per_view=64, lr=30.0)
    estimates = optimise_shape_and_pose(
        deepddf, views, perturbed(truth), iterations=4, views_every=2, settings=settings
    ).estimates
    at_the_wall = False
    for t, estimate in enumerate(estimates[1:]):
        lower, upper = bounds_of_views(views.boxes, active_views(views, t, 2))[0]
        assert bool(((estimate.p[0] >= lower) & (estimate.p[0] <= upper)).all())
        at_the_wall |= bool(((estimate.p[0] == lower) | (estimate.p[0] == upper)).any())
    assert at_the_wall


@pytest.mark.parametrize("method", ["adam", "lm"])
def test_iteration_t_uses_the_active_views_of_the_loop(method):
    """Changing view k's observation leaves every estimate before the first iteration whose
    :func:`active_views` holds k as it was, and changes the last; an invalid view never matters."""
    deepddf = deepddf_of()
    views, truth = scene(deepddf, views=3, size=12)
    settings = ClassicalSettings(method=method, steps_per_iteration=1, pixels_per_view=24)
    initial = perturbed(truth)

    def run(observed):
        return optimise_shape_and_pose(
            deepddf, observed, initial, iterations=6, views_every=2, settings=settings
        ).estimates

    def with_view_changed(observed, k):
        depth = observed.depth.clone()
        depth[:, k] *= 1.3
        return Views(
            depth, observed.mask, observed.intrinsics, observed.cam_to_world, observed.valid
        )

    plain = run(views)
    for k in (1, 2):
        first = min(t for t in range(6) if active_views(views, t, 2)[0, k])
        assert first == 2 * k
        changed = run(with_view_changed(views, k))
        for t in range(first + 1):  # estimates[t] follows iteration t − 1
            torch.testing.assert_close(changed[t].p, plain[t].p, rtol=0, atol=0)
        assert not torch.equal(changed[-1].p, plain[-1].p)
    invalid = Views(
        views.depth,
        views.mask,
        views.intrinsics,
        views.cam_to_world,
        torch.tensor([[True, True, False]]),
    )
    for mine, theirs in zip(run(invalid), run(with_view_changed(invalid, 2)), strict=True):
        torch.testing.assert_close(mine.p, theirs.p, rtol=0, atol=0)


def test_settings_name_the_wrong_argument():
    for arguments, name in [
        ({"method": "sgd"}, "method"),
        ({"steps_per_iteration": 0}, "steps_per_iteration"),
        ({"pixels_per_view": 0}, "pixels_per_view"),
        ({"damping_floor": 2.0}, "damping_floor"),
        ({"damping_down": 1.5}, "damping_down"),
        ({"lambda_latent": -1.0}, "lambda_latent"),
        ({"residual_floor": 0.0}, "residual_floor"),
    ]:
        with pytest.raises(ValueError, match=name):
            ClassicalSettings(**arguments)
