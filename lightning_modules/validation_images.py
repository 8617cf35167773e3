"""The images a validation logs, as Lightning callbacks: each module returns its own from
``configure_callbacks`` (so every run has them without a config listing them), and its
``validation_step`` returns what they draw. Every image is also written under
``<run folder>/summary/`` (:func:`lightning_modules.run_outputs.log_images`).
"""

from __future__ import annotations

import numpy as np
import torch
from lightning.pytorch import Callback, LightningModule, Trainer

from lightning_modules.run_outputs import log_images, log_latent_pca
from reports.figures import input_panel
from shapes.contact_sheet import depth_to_rgb, normals_to_rgb


class DeepDDFViewImages(Callback):
    """Each validation: truth against DeepDDF of the first batch's first ``views`` views
    (:func:`log_deepddf_views`), from what ``DeepDDFModule.validation_step`` returns."""

    def __init__(self, views: int = 4):
        self.views = views

    def on_validation_batch_end(
        self, trainer: Trainer, pl_module, outputs: dict, batch, batch_idx, dataloader_idx=0
    ) -> None:
        if batch_idx == 0:
            log_deepddf_views(
                pl_module,
                self.views,
                outputs["batch"],
                outputs["predicted"],
                outputs["normals"],
                outputs["valid"],
            )


class LatentPCAImage(Callback):
    """Each validation: the module's latent codes (``latents``, an ``nn.Embedding``) on their first
    two principal components (:func:`lightning_modules.run_outputs.log_latent_pca`)."""

    def on_validation_epoch_end(self, trainer: Trainer, pl_module) -> None:
        log_latent_pca(pl_module, pl_module.latents.weight)


class TransPoserInputPanel(Callback):
    """Each validation (not the sanity check): the first trajectory's last network inputs
    (:func:`log_input_panel`), from the loop result ``TransPoserModule.validation_step``
    returns."""

    def on_validation_batch_end(
        self, trainer: Trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0
    ) -> None:
        if batch_idx == 0 and not trainer.sanity_checking:
            log_input_panel(pl_module, outputs.inputs)


def log_input_panel(module: LightningModule, inputs) -> None:
    """Log the first trajectory's last network inputs (``inputs``: the loop's ``NetworkInputs``; its
    active views' observed, predicted and difference crops) as one image, ``val/inputs``."""
    active = inputs.view_mask[0]
    crops = [
        images[0, active].float().cpu().numpy()
        for images in (inputs.observed, inputs.predicted, inputs.difference)
    ]
    log_images(
        module,
        "val/inputs",
        [input_panel(*crops)],
        [
            f"epoch {module.current_epoch}: observed | DeepDDF at the estimate | difference, last "
            "iteration"
        ],
    )


def log_deepddf_views(
    module: LightningModule, views: int, batch: dict, predicted, normals: torch.Tensor, valid
) -> None:
    """Truth against DeepDDF, depth above and normals below, of the batch's first ``views`` views,
    as ``val/views`` (rank 0 writes them)."""
    count = min(views, len(batch["depth"]))
    images, captions = [], []
    for i in range(count):
        truth_depth, truth_mask = (
            batch["depth"][i].cpu().numpy(),
            batch["mask"][i].cpu().numpy(),
        )
        depth, mask = predicted.depth[i].cpu().numpy(), predicted.mask[i].cpu().numpy()
        near_far = (
            (float(truth_depth[truth_mask].min()), float(truth_depth[truth_mask].max()))
            if truth_mask.any()
            else None
        )
        shape = truth_mask.shape
        row_depth = np.concatenate(
            [
                depth_to_rgb(truth_depth, truth_mask, near_far),
                depth_to_rgb(depth, mask, near_far),
            ],
            axis=1,
        )
        row_normals = np.concatenate(
            [
                normals_to_rgb(batch["normals"][i].cpu().numpy(), truth_mask),
                normals_to_rgb(
                    normals[i].reshape(*shape, 3).cpu().numpy(),
                    valid[i].reshape(shape).cpu().numpy(),
                ),
            ],
            axis=1,
        )
        images.append(np.concatenate([row_depth, row_normals], axis=0))
        captions.append(
            f"instance {int(batch['instance'][i])}: truth | DeepDDF (depth above, normals below)"
        )
    log_images(module, "val/views", images, captions)
