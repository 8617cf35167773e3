"""The latent-step probe's parts on a tiny untrained DeepDDF and TransPoser: the trained weights
kept and only the gate added, steps of exactly η along the unit-rms direction at the true pose,
mismatched data refused."""

import math
from dataclasses import replace

import pytest
import torch

from benchmarks import latent_step_probe
from estimation.latent_gradient import latent_descent_direction
from estimation.loop import active_views
from geometry.rotations import geodesic_angle
from lightning_modules.transposer_module import TransPoserModule
from networks.transposer_config import TINY_TRANSPOSER
from tests.benchmarks.test_latent_learning import SMALL_DATA, small_data, untrained_deepddf


@pytest.fixture(scope="module")
def module(tmp_path_factory):
    data = small_data()
    checkpoint = tmp_path_factory.mktemp("probe") / "deepddf.ckpt"
    untrained_deepddf(checkpoint, data)
    torch.manual_seed(0)
    module = TransPoserModule(
        checkpoint,
        network=TINY_TRANSPOSER,
        iterations=3,
        crop_size=32,
        chamfer_points=200,
        fusion_views_size=16,
    ).eval()
    with torch.no_grad():  # a "trained" Δz head: not the identity update
        module.net.update_heads.mlps["z"][-1].weight.normal_(0.0, 0.1)
    return module


def test_the_gradient_step_is_added_to_the_trained_network(module):
    batch, truth = latent_step_probe.probe_data(module, SMALL_DATA, "val", 2)
    assert len(truth) == 2 and truth[0].shape == (200, 3)
    stepped = latent_step_probe.with_gradient_step(module, 0.2)
    trained = dict(module.net.state_dict())
    assert all(torch.equal(stepped.state_dict()[name], value) for name, value in trained.items())
    assert set(stepped.state_dict()) - set(trained) == {
        "update_heads.latent_step_gate.weight",
        "update_heads.latent_step_gate.bias",
    }
    with torch.no_grad():
        plain = latent_step_probe.estimate_with(module, module.net, batch)
        added = latent_step_probe.estimate_with(module, stepped, batch)
    views = module.views(batch)
    start = plain[0]
    direction = latent_descent_direction(
        module.deepddf,
        start,
        views.depth,
        views.mask,
        views.intrinsics,
        views.cam_to_world,
        active_views(views, 0, module.hparams.views_every),
    )
    # the first iteration: same pose, same Δz
    torch.testing.assert_close(added[1].z, plain[1].z + 0.2 * direction)
    assert module.net is not stepped  # estimate_with puts the module's own network back


def test_true_pose_steps_move_the_latent_by_eta_and_keep_the_pose(module):
    batch, _ = latent_step_probe.probe_data(module, SMALL_DATA, "val", 2)
    estimates = latent_step_probe.true_pose_steps(module, batch, 0.05)
    assert len(estimates) == module.hparams.iterations + 1
    torch.testing.assert_close(estimates[0].z, module.latent_table.mean(0).expand(2, -1))
    for before, after in zip(estimates[:-1], estimates[1:], strict=True):
        rms = (after.z - before.z).square().mean(-1).sqrt()
        torch.testing.assert_close(rms, torch.full_like(rms, 0.05))
        torch.testing.assert_close(after.p, batch["translation"])


def test_a_rotation_error_turns_the_true_pose_by_that_angle(module):
    batch, _ = latent_step_probe.probe_data(module, SMALL_DATA, "val", 2)
    estimates = latent_step_probe.true_pose_steps(module, batch, 0.05, rotation_error=30.0)
    angle = geodesic_angle(estimates[-1].rotation(), batch["rotation"])
    torch.testing.assert_close(angle, torch.full_like(angle, math.radians(30.0)), rtol=0, atol=1e-4)
    estimates[-1] = replace(estimates[-1], z=module.target(batch)["latent"].clone())
    estimates[-1].z[1] += 1.0  # the second trajectory's latent off by 1 in every entry
    groups = latent_step_probe.summarise(module, estimates, batch, [torch.rand(50, 3)] * 2)[
        "by_final_rotation"
    ]
    assert list(groups) == ["20-60 deg"] and groups["20-60 deg"]["trajectories"] == 2
    assert groups["20-60 deg"]["latent_mse_first_last"][1] == pytest.approx(0.5)


def test_data_of_another_deepddf_is_refused(module):
    with pytest.raises(
        ValueError,
        match=r"the data \(num_procedural 16\) has 15 DeepDDF training chairs, the "
        "checkpoint's DeepDDF 11 latents",
    ):
        latent_step_probe.probe_data(module, {**SMALL_DATA, "num_procedural": 16}, "val", 2)
