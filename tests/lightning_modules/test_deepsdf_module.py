"""DeepSDF's auto-decoder training: DeepSDF's loss, code initialisation, schedules; a short overfit;
fit, resume and a self-contained checkpoint; the configs through cli.py."""

import json
import math

import pytest
import torch
from lightning.pytorch import Trainer, seed_everything
from lightning.pytorch.callbacks import ModelCheckpoint

import cli
from app.lightning_cli import transposer_cli
from datamodules.deepsdf_samples import DeepSDFDataModule
from lightning_modules.deepsdf_module import DeepSDFModule, clamped_l1, load_deepsdf
from lightning_modules.nonfinite_guard import nonfinite_tensors
from networks.deepsdf import PAPER_DEEPSDF, TINY_DEEPSDF, DeepSDFConfig
from shapes.furniture import generate
from shapes.sdf_samples import primitive_sdf_samples

SMALL_NETWORK = DeepSDFConfig(latent_dim=16, hidden_dim=64, dropout=0.0)
SMALL_CLI = [
    "--trainer.logger=false",
    "--trainer.enable_progress_bar=false",
    "--trainer.enable_model_summary=false",
    "--trainer.max_epochs=1",
    "--data.init_args.num_procedural=24",
    "--data.init_args.samples_per_instance=800",
    "--data.init_args.samples_per_item=128",
    "--data.init_args.val_samples_per_instance=128",
    "--data.init_args.batch_size=4",
]


def small_data(**overrides):
    settings = dict(
        num_procedural=24,
        samples_per_instance=1000,
        samples_per_item=128,
        val_samples_per_instance=200,
        batch_size=4,
    )
    return DeepSDFDataModule(**{**settings, **overrides})


def trainer(root, epochs, **kwargs):
    return Trainer(
        max_epochs=epochs,
        default_root_dir=root,
        logger=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        accelerator="cpu",
        **kwargs,
    )


def test_the_clamped_l1_compares_distances_clamped_to_delta():
    predicted = torch.tensor([0.3, 0.05, -0.02, 0.5, 0.0])
    target = torch.tensor([0.2, -0.3, 0.03, -0.5, 0.0])
    torch.testing.assert_close(
        clamped_l1(predicted, target, 0.1), torch.tensor([0.0, 0.15, 0.05, 0.2, 0.0])
    )


def test_codes_start_as_deepsdf_initialises_them_and_are_bounded_at_lookup():
    torch.manual_seed(0)
    module = DeepSDFModule(network=PAPER_DEEPSDF, num_instances=400, latent_max_norm=None)
    weight = module.latents.weight.detach()
    # CodeInitStdDev 1 / √Z
    assert abs(weight.std().item() - 1 / math.sqrt(256)) < 0.02 / math.sqrt(256)
    torch.testing.assert_close(module.initial_latents, weight)
    # CodeBound 1.0
    bounded = DeepSDFModule(network=SMALL_NETWORK, num_instances=50, latent_init_std=4.0)
    assert bounded.latents.weight.norm(dim=-1).min() > 1.0
    assert bounded.latents(torch.arange(50)).norm(dim=-1).max() <= 1.0 + 1e-5


def test_two_learning_rates_halved_every_500_epochs():
    module = DeepSDFModule(network=SMALL_NETWORK, num_instances=3)
    configured = module.configure_optimizers()
    optimizer, schedule = configured["optimizer"], configured["lr_scheduler"]["scheduler"]
    assert configured["lr_scheduler"]["interval"] == "epoch"
    assert [group["lr"] for group in optimizer.param_groups] == [5e-4, 1e-3]
    assert optimizer.param_groups[1]["params"] == [module.latents.weight]
    for epoch in range(1, 1001):
        schedule.step()
        if epoch in (499, 500, 1000):
            expected = {499: 1.0, 500: 0.5, 1000: 0.25}[epoch]
            assert [group["lr"] for group in optimizer.param_groups] == pytest.approx(
                [5e-4 * expected, 1e-3 * expected]
            )


@pytest.mark.parametrize(("epoch", "ramp"), [(0, 0.01), (49, 0.5), (99, 1.0), (300, 1.0)])
def test_the_code_regulariser_ramps_in_over_100_epochs(epoch, ramp, monkeypatch):
    monkeypatch.setattr(DeepSDFModule, "current_epoch", property(lambda self: epoch))
    torch.manual_seed(1)
    module = DeepSDFModule(network=SMALL_NETWORK, num_instances=4, lambda_latent=0.5)
    batch = {
        "instance": torch.tensor([0, 2]),
        "points": torch.randn(2, 10, 3) * 0.3,
        "sdf": torch.zeros(2, 10),
    }
    loss = module.training_step(batch, 0)
    latent = module.latents(batch["instance"])
    distance = clamped_l1(
        module.network(latent, batch["points"]), batch["sdf"], 0.1
    ).mean()  # no dropout
    torch.testing.assert_close(loss, distance + 0.5 * ramp * latent.norm(dim=-1).mean())


def test_a_short_run_overfits_two_chairs():
    """150 Adam steps on 2 × 1,024 fixed samples: the clamped L1 falls below a quarter of its start
    (6.8× measured)."""
    torch.manual_seed(0)
    chairs = [generate("chair", index, 0) for index in (0, 1)]
    samples = [
        primitive_sdf_samples(chair.primitives, chair.mesh(), 1024, seed=i)
        for i, chair in enumerate(chairs)
    ]
    batch = {
        "instance": torch.tensor([0, 1]),
        "points": torch.stack([torch.from_numpy(s.points) for s in samples]),
        "sdf": torch.stack([torch.from_numpy(s.sdf) for s in samples]),
    }
    module = DeepSDFModule(network=SMALL_NETWORK, num_instances=2, lr_network=1e-3, lr_latents=1e-2)
    optimizer = module.configure_optimizers()["optimizer"]

    def error():
        with torch.no_grad():
            latent = module.latents(batch["instance"])
            return (
                clamped_l1(module.network.eval()(latent, batch["points"]), batch["sdf"], 0.1)
                .mean()
                .item()
            )

    before = error()
    module.network.train()
    for step in range(150):
        loss = module.training_step(batch, step)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    assert error() < before / 4


def test_fit_resume_and_a_self_contained_checkpoint(tmp_path):
    seed_everything(0)
    module = DeepSDFModule(network=SMALL_NETWORK, lr_network=1e-3, lr_latents=1e-2)
    fit = trainer(
        tmp_path, 2, callbacks=[ModelCheckpoint(dirpath=tmp_path / "checkpoints", save_last=True)]
    )
    data = small_data()
    fit.fit(module, datamodule=data)
    assert module.latents.num_embeddings == data.num_train_instances
    assert {"val/clamped_l1", "val/clamped_l1_mean_shape", "train/loss_total"} <= set(
        fit.callback_metrics
    )
    history = [
        json.loads(line)
        for line in (tmp_path / "summary" / "val_history.jsonl").read_text().splitlines()
    ]
    assert [record["epoch"] for record in history] == [0, 1]
    last = tmp_path / "checkpoints" / "last.ckpt"
    # the config is an allowed global
    saved = torch.load(last, map_location="cpu", weights_only=True)
    torch.testing.assert_close(saved["initial_latents"], module.initial_latents)
    assert (
        saved["initial_latents"] - module.latents.weight.detach()
    ).abs().max() > 0  # training moved them

    network, latents, identity = load_deepsdf(last)  # the checkpoint alone
    assert network.config == SMALL_NETWORK and not network.training
    torch.testing.assert_close(latents, saved["state_dict"]["latents.weight"])
    assert identity["instances"] == data.num_train_instances and identity["category"] == "chair"
    points = torch.rand(1, 16, 3) - 0.5
    torch.testing.assert_close(
        network(latents[:1], points), module.network.eval()(latents[:1], points)
    )
    torch.testing.assert_close(
        network.sdf_of(latents[0])(points[0]), network(latents[:1], points)[0]
    )

    steps_after_two = module.global_step
    resumed = DeepSDFModule(network=SMALL_NETWORK)
    trainer(
        tmp_path, 3, callbacks=[ModelCheckpoint(dirpath=tmp_path / "checkpoints", save_last=True)]
    ).fit(resumed, datamodule=small_data(), ckpt_path=last)
    assert resumed.global_step == steps_after_two * 3 // 2  # one more epoch, not three
    torch.testing.assert_close(resumed.initial_latents, saved["initial_latents"])
    with pytest.raises(ValueError, match="latents belong to .* the data's training shapes are"):
        trainer(tmp_path / "other", 4).fit(
            DeepSDFModule.load_from_checkpoint(last), datamodule=small_data(seed=5)
        )
    with pytest.raises(FileNotFoundError, match="no such file"):
        load_deepsdf(tmp_path / "none.ckpt")


def test_a_nan_loss_stops_the_run_and_saves_nothing_non_finite(tmp_path):
    with pytest.raises(
        FloatingPointError, match=r"non-finite loss at epoch 0, batch \d, instances \[.*stopping"
    ):
        cli.main(
            [
                "fit",
                "--config",
                "configs/deepsdf_tiny.yaml",
                *SMALL_CLI,
                "--model.init_args.lambda_latent=.nan",
                "--model.init_args.max_nonfinite_steps=2",
                f"--trainer.default_root_dir={tmp_path}",
            ]
        )
    for path in tmp_path.rglob("*.ckpt"):
        checkpoint = torch.load(path, map_location="cpu", weights_only=False)
        assert not nonfinite_tensors({"state_dict": checkpoint["state_dict"]}), path


def test_the_tiny_config_fits_one_epoch_through_the_cli(tmp_path):
    cli.main(
        [
            "fit",
            "--config",
            "configs/deepsdf_tiny.yaml",
            *SMALL_CLI,
            "--trainer.check_val_every_n_epoch=1",
            f"--trainer.default_root_dir={tmp_path}",
        ]
    )
    network, latents, identity = load_deepsdf(tmp_path / "checkpoints" / "last.ckpt")
    assert network.config == TINY_DEEPSDF
    assert latents.shape == (identity["instances"], 64)
    assert (tmp_path / "summary" / "val_history.jsonl").is_file()


def test_the_tiny_config_reads_deepddfs_chairs_and_the_paper_config_shapenet(tmp_path, monkeypatch):
    monkeypatch.setenv("SHAPENET_ROOT", str(tmp_path))
    tiny = transposer_cli()(
        args=[
            "--config",
            "configs/deepsdf_tiny.yaml",
            "--trainer.logger=false",
            f"--trainer.default_root_dir={tmp_path / 'tiny'}",
        ],
        run=False,
    )
    ddf = transposer_cli()(
        args=[
            "--config",
            "configs/deepddf_tiny.yaml",
            "--trainer.logger=false",
            f"--trainer.default_root_dir={tmp_path / 'ddf'}",
        ],
        run=False,
    )
    for field in ("category", "num_procedural", "seed"):
        assert tiny.datamodule.hparams[field] == ddf.datamodule.hparams[field], field
    assert tiny.datamodule.source == ddf.datamodule.source == "procedural"
    paper = transposer_cli()(
        args=[
            "--config",
            "configs/deepsdf_chair.yaml",
            "--trainer.logger=false",
            f"--trainer.default_root_dir={tmp_path / 'paper'}",
        ],
        run=False,
    )
    assert paper.model.network.config == PAPER_DEEPSDF
    assert str(paper.datamodule.hparams.shapenet_root) == str(tmp_path)
    h = paper.model.hparams
    assert (h.lr_network, h.lr_latents, h.lr_step_epochs, h.clamp_distance, h.lambda_latent) == (
        5e-4,
        1e-3,
        500,
        0.1,
        1e-4,
    )
    assert (
        paper.datamodule.hparams.samples_per_item == 16384
        and paper.datamodule.hparams.batch_size == 8
    )
