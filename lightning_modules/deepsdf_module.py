"""DeepSDF's auto-decoder training (Park et al. 2019), the shape model of the DIST baseline (Table
2).

- **fit**: one latent per training instance in an ``nn.Embedding`` (initialised N(0, (1/√Z)²):
  DeepSDF's ``CodeInitStdDev`` 1.0 over √Z; ``max_norm`` 1.0, its ``CodeBound``; the initial codes
  are kept in the checkpoint as ``initial_latents``), optimised jointly with the network by Adam
  with two learning rates (5e-4 network, 1e-3 latents), both halved every 500 epochs. Loss: the
  clamped L1 distance (:func:`clamped_l1`, δ = 0.1) plus ``λ · min(1, epoch / 100) · mean ‖z‖`` over
  the batch's codes (λ = 1e-4; DeepSDF's ramp, its epochs counted from 1, so Lightning's epoch e is
  DeepSDF's e + 1).
- **validate**: the clamped L1 distance on held-out samples of the training instances, with their
  latents and, as the baseline, with the mean latent ("mean shape"): the gap shows that the latents
  carry shape.

A checkpoint holds everything a benchmark needs (:func:`load_deepsdf`): the network config in the
hyper-parameters, the latent table in the state dict, what the latents were trained on
(``data_identity``).
"""

from __future__ import annotations

from pathlib import Path

import torch
from lightning.pytorch import LightningModule
from torch import nn
from torchmetrics import MeanMetric

from lightning_modules.latent_table import LatentTable
from lightning_modules.nonfinite_guard import NonFiniteGuard, SkipNonFiniteSteps
from lightning_modules.run_outputs import append_json_line
from lightning_modules.validation_images import LatentPCAImage
from networks.deepsdf import PAPER_DEEPSDF, DeepSDF, DeepSDFConfig


def clamped_l1(predicted: torch.Tensor, target: torch.Tensor, clamp: float) -> torch.Tensor:
    """DeepSDF's loss: ``|clamp(predicted, ±clamp) − clamp(target, ±clamp)|``, same shape as the
    inputs."""
    return (predicted.clamp(-clamp, clamp) - target.clamp(-clamp, clamp)).abs()


class DeepSDFModule(LatentTable, SkipNonFiniteSteps, LightningModule):
    """Auto-decoder training of :class:`networks.deepsdf.DeepSDF` on SDF samples
    (:class:`datamodules.deepsdf_samples.DeepSDFDataModule`).

    Args:
        network: the network's sizes (:class:`DeepSDFConfig`; DeepSDF's published chair network by
            default).
        num_instances: latent codes; None takes the datamodule's ``num_train_instances`` at setup
            (the checkpoint records it).
        lr_network, lr_latents: Adam learning rates (5e-4, 1e-3). lr_step_epochs, lr_factor: both
            multiplied by ``lr_factor`` (0.5) every ``lr_step_epochs`` (500) epochs.
        clamp_distance: δ of the clamped L1 loss (0.1, canonical units).
        lambda_latent: code regulariser weight (1e-4). latent_ramp_epochs: its ramp (100).
        latent_init_std: the codes' initial standard deviation times √Z (1.0). latent_max_norm: the
            Embedding's ``max_norm`` (codes renormalised to this length at lookup; 1.0); None leaves
            them free.
        max_nonfinite_steps: steps with a non-finite loss or gradient are skipped (and counted);
            this many in a row stop the run (:mod:`lightning_modules.nonfinite_guard`).
        data_identity: what the latents were trained on, recorded at fit and stored in the
            checkpoint; leave unset.
    """

    def __init__(
        self,
        network: DeepSDFConfig = PAPER_DEEPSDF,
        num_instances: int | None = None,
        lr_network: float = 5e-4,
        lr_latents: float = 1e-3,
        lr_step_epochs: int = 500,
        lr_factor: float = 0.5,
        clamp_distance: float = 0.1,
        lambda_latent: float = 1e-4,
        latent_ramp_epochs: int = 100,
        latent_init_std: float = 1.0,
        latent_max_norm: float | None = 1.0,
        max_nonfinite_steps: int = 10,
        data_identity: dict | None = None,
    ):
        super().__init__()
        if not clamp_distance > 0:
            raise ValueError(
                f"model.init_args.clamp_distance must be positive, got {clamp_distance}"
            )
        self.save_hyperparameters()
        self.network = DeepSDF(network)
        self.latents: nn.Embedding | None = None
        self.initial_latents: torch.Tensor | None = None  # (N, Z) the codes before training
        if num_instances is not None:
            self.make_latents(num_instances)
        self.val_error = MeanMetric()
        self.val_error_mean_shape = MeanMetric()
        self.nonfinite = NonFiniteGuard(max_nonfinite_steps)

    def setup(self, stage: str) -> None:
        """The latent table for the data's training shapes
        (:meth:`LatentTable.setup_latent_table`)."""
        self.setup_latent_table(stage)

    def configure_optimizers(self):
        h = self.hparams
        optimizer = torch.optim.Adam(
            [
                {"params": self.network.parameters(), "lr": h.lr_network},
                {"params": self.latents.parameters(), "lr": h.lr_latents},
            ]
        )
        schedule = torch.optim.lr_scheduler.StepLR(
            optimizer, step_size=h.lr_step_epochs, gamma=h.lr_factor
        )
        return {
            "optimizer": optimizer,
            "lr_scheduler": {"scheduler": schedule, "interval": "epoch"},
        }

    def mean_latent(self) -> torch.Tensor:
        """(Z,) mean of the training latents: the "mean shape"."""
        return self.latents.weight.detach().mean(0)

    def training_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> torch.Tensor:
        h = self.hparams
        latent = self.latents(batch["instance"])
        distance = clamped_l1(
            self.network(latent, batch["points"]), batch["sdf"], h.clamp_distance
        ).mean()
        latent_norm = torch.linalg.vector_norm(latent, dim=-1).mean()
        ramp = min(1.0, (self.current_epoch + 1) / max(h.latent_ramp_epochs, 1))
        loss = distance + h.lambda_latent * ramp * latent_norm
        count = len(latent)
        self.log_dict(
            {
                "train/clamped_l1": distance,
                "train/latent_norm": latent_norm,
                "train/skipped_steps": float(self.nonfinite.skipped),
            },
            batch_size=count,
        )
        self.log("train/loss_total", loss, prog_bar=True, batch_size=count)
        self.remember_step(loss, batch_idx, batch["instance"])
        return loss

    def validation_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> None:
        clamp = self.hparams.clamp_distance
        predicted = self.network(self.latents(batch["instance"]), batch["points"])
        mean_shape = self.network(self.mean_latent().expand(len(predicted), -1), batch["points"])
        self.val_error.update(clamped_l1(predicted, batch["sdf"], clamp).mean(-1))
        self.val_error_mean_shape.update(clamped_l1(mean_shape, batch["sdf"], clamp).mean(-1))

    def on_validation_epoch_end(self) -> None:
        values = {
            "val/clamped_l1": self.val_error.compute(),
            "val/clamped_l1_mean_shape": self.val_error_mean_shape.compute(),
        }
        self.log_dict(values, prog_bar=True)
        self.val_error.reset()
        self.val_error_mean_shape.reset()
        if not self.trainer.sanity_checking:
            append_json_line(
                self,
                "val_history.jsonl",
                {
                    "epoch": self.current_epoch,
                    "step": self.global_step,
                    **{k: float(v) for k, v in values.items()},
                },
            )

    def configure_callbacks(self) -> list:
        """The validation image: the latents' PCA."""
        return [LatentPCAImage()]


def load_deepsdf(checkpoint: str | Path) -> tuple[DeepSDF, torch.Tensor, dict]:
    """``(network, latents, identity)`` from a :class:`DeepSDFModule` checkpoint alone: the DeepSDF
    in eval mode (no dropout), its (N, Z) latent table (row i: training shape i,
    ``DeepSDFDataModule.train_keys[i]``) and what the latents were trained on
    (:func:`datamodules.contracts.latent_table_identity`).

    Raises:
        FileNotFoundError: no such file.
    """
    if not Path(checkpoint).is_file():
        raise FileNotFoundError(
            f"DeepSDF checkpoint {checkpoint}: no such file (python cli.py fit --config "
            "configs/deepsdf_tiny.yaml writes one)"
        )
    module = DeepSDFModule.load_from_checkpoint(checkpoint, map_location="cpu")
    return (
        module.network.eval(),
        module.latents.weight.detach().clone(),
        dict(module.hparams.data_identity or {}),
    )
