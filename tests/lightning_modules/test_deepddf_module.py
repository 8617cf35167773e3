"""DeepDDF's LightningModule end to end on a few procedural chairs (one Lightning process for
all)."""

import json
from dataclasses import replace

import pytest
import torch
from lightning.pytorch import Trainer, seed_everything
from lightning.pytorch.callbacks import ModelCheckpoint
from torch.utils.data import default_collate

from app.lightning_cli import transposer_cli
from datamodules.deepddf_views import DeepDDFDataModule
from lightning_modules.deepddf_module import DeepDDFModule
from networks.deepddf_config import TINY_DEEPDDF

FAST = dict(
    network=TINY_DEEPDDF,
    rays_per_view=96,
    logged_views=2,
    inference_steps=3,
    fusion_views_size=24,
    chamfer_points=500,
    export_ply=1,
)


def small_data(**overrides):
    settings = dict(
        num_procedural=24,
        image_size=24,
        test_image_size=24,
        views_per_instance=6,
        val_views_per_instance=1,
        batch_size=4,
    )
    return DeepDDFDataModule(**{**settings, **overrides})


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


def test_training_steps_fit_a_batch():
    seed_everything(0)
    data = small_data()
    data.setup("fit")
    module = DeepDDFModule(
        num_instances=data.num_train_instances,
        lr_network=3e-3,
        lr_latents=3e-3,
        latent_max_norm=1.0,
        **FAST,
    )
    batch = default_collate([data.train_views[i * 6] for i in range(4)])
    optimizer = module.configure_optimizers()
    losses = []
    for _ in range(40):
        loss = module.training_step(batch, 0)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    assert sum(losses[-5:]) / 5 < 0.7 * sum(losses[:5]) / 5
    looked_up = module.latents(torch.arange(module.latents.num_embeddings))
    # latent_max_norm applies at lookup, as in DeepSDF's option
    assert looked_up.norm(dim=-1).max() <= 1.0 + 1e-5
    free = DeepDDFModule(num_instances=200, **FAST)  # the paper's default: no bound
    assert free.latents(torch.arange(200)).norm(dim=-1).max() > 1.0


def test_fit_resume_and_test_write_their_outputs(tmp_path):
    seed_everything(0)
    checkpoint = ModelCheckpoint(dirpath=tmp_path / "checkpoints", save_last=True)
    module = DeepDDFModule(**FAST)
    trainer(tmp_path, 2, callbacks=[checkpoint]).fit(module, datamodule=small_data())
    assert module.latents.num_embeddings == small_data().num_train_instances
    assert (tmp_path / "summary" / "val_views_0.png").is_file()
    assert (tmp_path / "summary" / "latent_pca.png").is_file()
    last = tmp_path / "checkpoints" / "last.ckpt"
    steps_after_two = module.global_step
    saved_initial = torch.load(last, weights_only=True)["initial_latents"]
    torch.testing.assert_close(saved_initial, module.initial_latents)
    assert (saved_initial - module.latents.weight.detach()).abs().max() > 0  # training moved them

    resumed = DeepDDFModule(**FAST)
    resumed_trainer = trainer(
        tmp_path, 3, callbacks=[ModelCheckpoint(dirpath=tmp_path / "checkpoints", save_last=True)]
    )
    resumed_trainer.fit(resumed, datamodule=small_data(), ckpt_path=last)
    assert resumed.global_step == steps_after_two * 3 // 2  # one more epoch, not three
    # not the resumed run's fresh draw
    torch.testing.assert_close(resumed.initial_latents, saved_initial)

    loaded = DeepDDFModule.load_from_checkpoint(last)
    saved = torch.load(last, weights_only=True)["state_dict"]  # the config is an allowed global
    torch.testing.assert_close(loaded.latents.weight, saved["latents.weight"])
    data = small_data()
    trainer(tmp_path, 1).test(loaded, datamodule=data)
    result = json.loads((tmp_path / "summary" / "test_chamfer.json").read_text())
    assert (
        sorted(result["per_instance"]) == sorted(data.test_views.source.keys)
        and len(data.test_views.source) > 0
    )
    assert all(value > 0 for value in result["per_instance"].values())
    assert result["mean"] == pytest.approx(
        sum(result["per_instance"].values()) / len(result["per_instance"])
    )
    assert list((tmp_path / "summary" / "reconstructions").glob("*.ply"))


def test_cli_builds_the_tiny_config_and_the_voxel_grid_ablation(tmp_path):
    args = [
        "--config",
        "configs/deepddf_tiny.yaml",
        f"--trainer.default_root_dir={tmp_path}",
        "--trainer.logger=false",
        "--model.init_args.network.use_voxel_grid=false",
    ]
    built = transposer_cli()(args=args, run=False)
    assert built.model.network.decoder is None
    assert not any(name.startswith("network.decoder") for name, _ in built.model.named_parameters())
    assert built.model.network.config == replace(TINY_DEEPDDF, use_voxel_grid=False)
    assert built.datamodule.hparams.image_size == 64


@pytest.mark.parametrize("category", ["chair", "table", "cabinet", "display"])
def test_paper_configs_use_the_papers_network_and_the_users_shapenet(
    category, tmp_path, monkeypatch
):
    monkeypatch.setenv("SHAPENET_ROOT", str(tmp_path))
    args = ["--config", f"configs/deepddf_{category}.yaml", "--trainer.logger=false"]
    built = transposer_cli()(args=args, run=False)
    assert built.model.network.config == DeepDDFModule().network.config  # the paper's defaults
    assert str(built.datamodule.hparams.shapenet_root) == str(tmp_path)
    assert built.datamodule.hparams.image_size == 512 and built.datamodule.hparams.batch_size == 15
    assert built.trainer.max_epochs == (3000 if category == "table" else 10000)
