"""Fine-tuning from another TransPoser checkpoint's network (``init_weights``)."""

from dataclasses import replace

import pytest
import torch
from lightning.pytorch import Trainer, seed_everything
from lightning.pytorch.callbacks import ModelCheckpoint

from lightning_modules.transposer_module import TransPoserModule
from tests.fixtures.checkpoints import save_checkpoint

LR = 1e-4


def save_module(module, path):
    return save_checkpoint(module, path, global_step=7)


def network(module) -> torch.Tensor:
    """The learned parameters, flattened (not buffers such as batch-norm counters, which training
    advances)."""
    return torch.cat([value.detach().flatten() for value in module.net.parameters()])


def one_epoch(module, root, data, **fit):
    trainer = Trainer(
        max_epochs=fit.pop("epochs", 1),
        default_root_dir=root,
        logger=False,
        accelerator="cpu",
        enable_progress_bar=False,
        enable_model_summary=False,
        limit_train_batches=1,
        limit_val_batches=0,
        callbacks=[ModelCheckpoint(dirpath=root / "checkpoints", save_last=True)],
    )
    trainer.fit(module, datamodule=data, **fit)


def test_a_fit_starts_from_the_init_weights_network_and_a_resumed_fit_does_not_reload_it(
    deepddf_checkpoint, tmp_path, fast, small_data
):
    settings = {**fast, "lr": LR, "warmup_epochs": 0}
    seed_everything(1)
    source = save_module(TransPoserModule(deepddf_checkpoint, **settings), tmp_path / "source.ckpt")
    other = save_module(TransPoserModule(deepddf_checkpoint, **settings), tmp_path / "other.ckpt")
    source_net = network(TransPoserModule.load_from_checkpoint(source))
    tuned = TransPoserModule(deepddf_checkpoint, init_weights=source, **settings)
    assert (network(tuned) - source_net).abs().max() > 0.01  # a fresh network until the fit starts
    one_epoch(tuned, tmp_path / "run", small_data())
    moved = (network(tuned) - source_net).abs().max()
    # Adam moves each weight by at most ~lr per step, one step per iteration (4)
    assert 0 < moved <= fast["iterations"] * LR * 1.05
    last = network(
        TransPoserModule.load_from_checkpoint(tmp_path / "run" / "checkpoints" / "last.ckpt")
    )
    resumed = TransPoserModule(deepddf_checkpoint, init_weights=other, **settings)
    one_epoch(
        resumed,
        tmp_path / "run",
        small_data(),
        epochs=2,
        ckpt_path=tmp_path / "run" / "checkpoints" / "last.ckpt",
    )
    assert (network(resumed) - last).abs().max() <= fast[
        "iterations"
    ] * LR * 1.05  # went on from last.ckpt


def test_init_weights_that_do_not_fit_are_refused_naming_the_field(
    deepddf_checkpoint, tmp_path, fast, small_data
):
    with pytest.raises(FileNotFoundError, match="init_weights .*missing.ckpt: no such file"):
        one_epoch(
            TransPoserModule(deepddf_checkpoint, init_weights=tmp_path / "missing.ckpt", **fast),
            tmp_path,
            small_data(),
        )
    wider = save_module(
        TransPoserModule(
            deepddf_checkpoint,
            **{**fast, "network": replace(fast["network"], d_ff=2 * fast["network"].d_ff)},
        ),
        tmp_path / "wider.ckpt",
    )
    with pytest.raises(
        ValueError, match="init_weights .*wider.ckpt: its network differs .*other shape"
    ):
        one_epoch(
            TransPoserModule(deepddf_checkpoint, init_weights=wider, **fast), tmp_path, small_data()
        )
    baseline = save_module(
        TransPoserModule(deepddf_checkpoint, mode="baseline_ma", **fast), tmp_path / "ma.ckpt"
    )
    with pytest.raises(
        ValueError, match="a 'baseline_ma' checkpoint, this fit trains mode 'transposer'"
    ):
        one_epoch(
            TransPoserModule(deepddf_checkpoint, init_weights=baseline, **fast),
            tmp_path,
            small_data(),
        )
