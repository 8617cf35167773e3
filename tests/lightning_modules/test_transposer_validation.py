"""The validation loss is the sum of the per-iteration losses over t = 1 … T; t = 0 (the fixed
initial estimate, which the network has not touched) is not part of it (supplement B.1: the loss is
taken after every iteration)."""

import math

import pytest
import torch
from lightning.pytorch import Trainer, seed_everything

from geometry.rotations import SYMMETRY_LABELS
from lightning_modules.transposer_module import TransPoserModule


def naive_loss(estimate, batch, latent):
    """λ_p MSE(p) + (1 − cos d_g) + (1 − cos d_r) + MSE(s) + MSE(z), written out for asymmetric
    objects."""
    assert all(SYMMETRY_LABELS[int(code)] == "__SYM_NONE" for code in batch["symmetry"])
    rotation = batch["rotation"].double()
    total = 0.0
    for b in range(len(latent)):
        p, g, r, s, z = (value[b].double() for value in estimate.as_tuple())
        total += 10.0 * (p - batch["translation"][b]).pow(2).mean()
        total += 1.0 - g @ rotation[b, :, 1] / g.norm() / rotation[b, :, 1].norm()
        total += 1.0 - r @ rotation[b, :, 0] / r.norm() / rotation[b, :, 0].norm()
        total += (s - batch["scale"][b]).pow(2).mean() + (z - latent[b].double()).pow(2).mean()
    return float(total) / len(latent)


def trained_module(deepddf_checkpoint, fast):
    """A module whose update heads are random (as after training), so that every iteration moves the
    estimate."""
    seed_everything(0)
    module = TransPoserModule(deepddf_checkpoint, **fast)
    with torch.no_grad():
        for head in module.net.update_heads.mlps.values():
            torch.nn.init.normal_(head[-1].weight, std=0.05)
    return module.eval()


def test_validation_loss_sums_iterations_one_to_t(deepddf_checkpoint, fast, small_data):
    module = trained_module(deepddf_checkpoint, fast)
    data = small_data()
    data.setup("fit")
    batch = next(iter(data.val_dataloader()))
    runs = []
    original = module.run
    module.run = lambda *args, **kwargs: runs.append(original(*args, **kwargs)) or runs[-1]
    with torch.no_grad():
        module.validation_step(batch, 1)  # batch 1: no input image (that needs a trainer)
    (result,) = runs
    estimates = result.estimates
    assert len(estimates) == fast["iterations"] + 1
    initial = module.initial_estimate(batch, fixed=True)
    torch.testing.assert_close(estimates[0].p, initial.p)  # t = 0 is the initial estimate
    latent = module.latent_table[batch["latent_index"]]
    per_iteration = [naive_loss(e, batch, latent) for e in estimates]
    assert per_iteration[0] > 0.05  # the initial estimate is far off: including it would show
    # every step moves
    assert len({round(value, 6) for value in per_iteration}) == len(per_iteration)
    summary = module.evaluation.validation_summary()
    assert summary["loss"] == pytest.approx(sum(per_iteration[1:]), rel=1e-5)
    assert summary["loss"] != pytest.approx(sum(per_iteration), rel=1e-3)


def test_logged_validation_loss_excludes_the_initial_estimate(
    deepddf_checkpoint, fast, small_data, tmp_path
):
    """Through Trainer.validate: ``val/loss`` is the batch mean of Σ_{t=1..T} L_t, here for an
    untrained network (the identity update: every iteration's estimate is the initial one, so it is
    T · L_0, not (T + 1) · L_0)."""
    seed_everything(0)
    module = TransPoserModule(deepddf_checkpoint, **fast)
    data = small_data()
    trainer = Trainer(
        default_root_dir=tmp_path,
        logger=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        accelerator="cpu",
        limit_val_batches=1,
    )
    (logged,) = trainer.validate(module, datamodule=data)
    data.setup("fit")
    batch = next(iter(data.val_dataloader()))
    initial = module.initial_estimate(batch, fixed=True)
    first = naive_loss(initial, batch, module.latent_table[batch["latent_index"]])
    iterations = fast["iterations"]
    assert math.isfinite(first) and first > 0.05
    assert logged["val/loss"] == pytest.approx(iterations * first, rel=1e-4)


def test_init_rotation_turns_the_batchs_true_rotation_in_training_and_evaluation(
    deepddf_checkpoint, fast, small_data
):
    """``init_rotation=axis_angle`` with 0° starts every trajectory at its true rotation (fixed and
    training draws); ``yaw`` keeps the true up axis; the translations and scales are those of
    ``haar``."""
    data = small_data()
    data.setup("fit")
    batch = next(iter(data.val_dataloader()))
    truth = batch["rotation"]
    exact = TransPoserModule(
        deepddf_checkpoint, **fast, init_rotation="axis_angle", init_rotation_max_deg=0.0
    )
    haar = TransPoserModule(deepddf_checkpoint, **fast)
    for fixed in (True, False):
        torch.testing.assert_close(
            exact.initial_estimate(batch, fixed).rotation(), truth, atol=1e-5, rtol=0
        )
    fixed_exact, fixed_haar = (
        exact.initial_estimate(batch, True),
        haar.initial_estimate(batch, True),
    )
    assert torch.equal(fixed_exact.p, fixed_haar.p) and torch.equal(fixed_exact.s, fixed_haar.s)
    upright = haar.initial_estimate(batch, True, rotation_mode="yaw").rotation()
    torch.testing.assert_close(upright[:, :, 1], truth[:, :, 1], atol=1e-5, rtol=0)
    assert not torch.allclose(upright, truth, atol=1e-2)
    with pytest.raises(ValueError, match="init_rotation must be one of"):
        TransPoserModule(deepddf_checkpoint, **fast, init_rotation="uniform")
