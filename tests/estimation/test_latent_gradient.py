"""The latent descent direction (estimation.latent_gradient) against an objective assembled view by
view, and the loop's gradient-informed latent step (TransPoserConfig.latent_gradient_step) end to
end."""

from dataclasses import replace

import pytest
import torch
from torch.utils.data import default_collate

from datamodules.trajectories import TrajectoryDataModule
from estimation.latent_gradient import latent_descent_direction
from estimation.loop import Views, estimate_shape_and_pose
from geometry.cameras import pixel_rays
from networks.deepddf import DeepDDF
from networks.deepddf_config import TINY_DEEPDDF
from networks.deepddf_rendering import query_camera_rays
from networks.estimate import Estimate
from networks.transposer import TransPoser
from networks.transposer_config import TINY_TRANSPOSER


@pytest.fixture(scope="module")
def setting():
    """A random tiny DeepDDF in float64 and 2 procedural trajectories of 3 views at a perturbed
    pose."""
    torch.manual_seed(0)
    data = TrajectoryDataModule(
        num_procedural=12, image_size=24, views_per_trajectory=3, val_trajectories_per_instance=1
    )
    data.setup("fit")
    batch = default_collate([data.val_set[0], data.val_set[1]])
    batch = {
        k: v.double() if torch.is_tensor(v) and torch.is_floating_point(v) else v
        for k, v in batch.items()
    }
    deepddf = DeepDDF(replace(TINY_DEEPDDF, latent_dim=8)).double().requires_grad_(False)
    estimate = Estimate.from_pose(
        batch["rotation"],
        batch["scale"] * 1.1,
        batch["translation"] + 0.05,
        torch.randn(2, 8, dtype=torch.float64) * 0.3,
    )
    active = torch.tensor([[True, True, False], [True, False, False]])
    return deepddf, estimate, batch, active


def reference_objective(deepddf, estimate, batch, active, latent, stride=1, lambda_latent=0.0):
    """A.4's objective per trajectory, view by view: 10 · mean over its active views of the mean
    |predicted − observed| inverse ray distance over the pixels (every ``stride``-th of each row and
    column), + λ_r ‖z‖ (camera → object by a plain matrix inverse)."""
    height, width = batch["depth"].shape[-2:]
    pixels = torch.zeros(height, width, dtype=torch.bool)
    pixels[::stride, ::stride] = True
    pixels = pixels.reshape(-1)
    totals = []
    for b in range(len(latent)):
        world_obj = torch.eye(4, dtype=torch.float64)
        world_obj[:3, :3] = estimate.rotation()[b] * estimate.s[b]
        world_obj[:3, 3] = estimate.p[b]
        errors = []
        for k in torch.nonzero(active[b])[:, 0]:
            cam_to_obj = torch.linalg.inv(world_obj) @ batch["cam_to_world"][b, k]
            directions, _ = pixel_rays(batch["intrinsics"][b, k], height, width)
            directions = directions.reshape(1, -1, 3)[:, pixels]
            observed_distance = batch["depth"][b, k].reshape(-1)[pixels] / directions[0, :, 2]
            mask = batch["mask"][b, k].reshape(-1)[pixels]
            observed = torch.where(mask, 1.0 / torch.where(mask, observed_distance, 1.0), 0.0)
            predicted = query_camera_rays(
                deepddf, latent[b][None], cam_to_obj[None], directions
            ).inverse[0]
            errors.append((predicted - observed).abs().mean())
        totals.append(10.0 * torch.stack(errors).mean() + lambda_latent * latent[b].norm())
    return torch.stack(totals)


@pytest.mark.parametrize(("stride", "lambda_latent"), [(1, 0.0), (2, 0.0), (3, 0.0), (2, 1.0)])
def test_the_direction_is_the_normalised_negative_gradient_of_the_objective(
    setting, stride, lambda_latent
):
    deepddf, estimate, batch, active = setting
    direction = latent_descent_direction(
        deepddf,
        estimate,
        batch["depth"],
        batch["mask"],
        batch["intrinsics"],
        batch["cam_to_world"],
        active,
        lambda_latent=lambda_latent,
        ray_stride=stride,
    )
    latent = estimate.z.clone().requires_grad_(True)
    objective = reference_objective(deepddf, estimate, batch, active, latent, stride, lambda_latent)
    (gradient,) = torch.autograd.grad(objective.sum(), latent)
    expected = -gradient / gradient.square().mean(-1, keepdim=True).sqrt()
    torch.testing.assert_close(direction, expected, rtol=1e-9, atol=1e-9)
    with torch.no_grad():  # a small step along it lowers every trajectory's objective
        before = reference_objective(
            deepddf, estimate, batch, active, estimate.z, stride, lambda_latent
        )
        after = reference_objective(
            deepddf, estimate, batch, active, estimate.z + 1e-4 * direction, stride, lambda_latent
        )
    assert (after < before).all()


def test_only_active_views_count_and_inference_mode_gives_the_same(setting):
    deepddf, estimate, batch, active = setting
    arguments = (batch["mask"], batch["intrinsics"], batch["cam_to_world"], active)
    direction = latent_descent_direction(deepddf, estimate, batch["depth"], *arguments)
    depth = batch["depth"].clone()
    depth[0, 2] *= 1.5  # an inactive view
    depth[1, 1:] = 0.3
    torch.testing.assert_close(
        latent_descent_direction(deepddf, estimate, depth, *arguments), direction
    )
    depth[0, 1] *= 1.5  # an active one
    assert not torch.allclose(
        latent_descent_direction(deepddf, estimate, depth, *arguments)[0], direction[0]
    )
    with torch.inference_mode():  # Lightning's validation and test
        inferred = latent_descent_direction(deepddf, estimate, batch["depth"], *arguments)
    torch.testing.assert_close(inferred, direction)


def test_no_signal_gives_no_direction(setting):
    deepddf, estimate, batch, active = setting
    # far behind camera 0
    behind = replace(estimate, p=estimate.p - 100.0 * batch["cam_to_world"][:, 0, :3, 2])
    only_first = torch.tensor([[True, False, False]] * 2)
    direction = latent_descent_direction(
        deepddf,
        behind,
        batch["depth"],
        batch["mask"],
        batch["intrinsics"],
        batch["cam_to_world"],
        only_first,
    )
    assert torch.equal(direction, torch.zeros_like(direction))
    regularised = latent_descent_direction(
        deepddf,
        behind,
        batch["depth"],
        batch["mask"],
        batch["intrinsics"],
        batch["cam_to_world"],
        only_first,
        lambda_latent=1.0,
    )
    torch.testing.assert_close(
        regularised, -behind.z / behind.z.square().mean(-1, keepdim=True).sqrt()
    )


def test_the_loop_moves_an_untrained_network_s_latent_by_the_step_along_the_direction(setting):
    deepddf, estimate, batch, active = setting
    torch.manual_seed(1)
    step = 0.1
    network = (
        TransPoser(replace(TINY_TRANSPOSER, latent_dim=8, latent_gradient_step=step))
        .double()
        .eval()
    )
    views = Views(
        batch["depth"],
        batch["mask"],
        batch["intrinsics"],
        batch["cam_to_world"],
        torch.ones(2, 3, dtype=torch.bool),
    )
    with torch.no_grad():
        result = estimate_shape_and_pose(
            network, deepddf, views, estimate, iterations=1, views_every=2, crop_size=16
        )
    first = torch.tensor([[True, False, False]] * 2)  # iteration 0 uses the first view
    direction = latent_descent_direction(
        deepddf,
        estimate,
        batch["depth"],
        batch["mask"],
        batch["intrinsics"],
        batch["cam_to_world"],
        first,
    )
    moved = result.estimates[1]
    # the untrained heads add nothing else
    torch.testing.assert_close(moved.z, estimate.z + step * direction)
    torch.testing.assert_close(moved.p, estimate.p)
