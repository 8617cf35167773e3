"""DeepDDF's auto-decoder training, validation and shape-inference test (main text + supplement A).

- **fit**: one latent per training instance in an ``nn.Embedding`` (initialised N(0, 1/√Z) as
  DeepSDF does; ``latent_max_norm`` optional, off as in the paper; the initial codes are kept in the
  checkpoint as ``initial_latents``, to measure how far training moved them), optimised jointly with
  the network by Adam (1e-4 network, 5e-4 latents) on importance-sampled rays of one random view per
  instance per epoch. The latent regulariser ramps in as ``min(1, epoch / latent_ramp_epochs)``
  (DeepSDF's schedule).
- **validate**: full inverse-distance images of held-out views of the training instances, rendered
  with their learned latents and, as the baseline, with the mean latent ("mean shape"): both mean
  absolute inverse-distance errors are logged, with predicted vs ground-truth depth and normal
  images, the mean angle between DeepDDF's neighbour-ray normals and the renderer's on the logged
  views, and the latent PCA plot.
- **test**: shape inference on the test instances from one view (supplement A.4), a point cloud
  fused from 6 DeepDDF views, and its Chamfer distance to points sampled on the true mesh (the
  paper's Table 2), per instance and as a mean, in ``summary/test_chamfer.json``; reconstructions as
  PLY files.
"""

from __future__ import annotations

from dataclasses import asdict

import torch
from lightning.pytorch import LightningModule
from torch import nn
from torchmetrics import CatMetric, MeanMetric

from estimation.deepddf_losses import deepddf_loss, inverse_ray_distance, sample_view_rays
from estimation.observation_checks import ObservationPolicy, check_batch
from estimation.shape_inference import fuse_point_cloud, infer_latent, sample_surface
from geometry.cameras import pixel_rays
from lightning_modules.latent_table import LatentTable
from lightning_modules.nonfinite_guard import NonFiniteGuard, SkipNonFiniteSteps
from lightning_modules.run_outputs import (
    append_json_line,
    summary_dir,
    write_json,
    write_ply_atomic,
)
from lightning_modules.settings_checks import check_learning_rates
from lightning_modules.validation_images import DeepDDFViewImages, LatentPCAImage
from metrics.chamfer import ChamferDistance
from networks.deepddf import DeepDDF
from networks.deepddf_config import PAPER_DEEPDDF, DeepDDFConfig
from networks.deepddf_rendering import (
    RayDistances,
    normals_from_neighbours,
    query_camera_rays,
    render_depth,
)


class DeepDDFModule(LatentTable, SkipNonFiniteSteps, LightningModule):
    """Auto-decoder training of :class:`networks.deepddf.DeepDDF` on rendered views.

    Args:
        network: the network's sizes (:class:`DeepDDFConfig`; the paper's by default,
            ``TINY_DEEPDDF``-like values in ``configs/deepddf_tiny.yaml``).
            ``network.use_voxel_grid: false`` is the ablation.
        num_instances: latent codes; None takes the datamodule's ``num_train_instances`` at setup
            (the checkpoint records it).
        lr_network, lr_latents: Adam learning rates (1e-4, 5e-4).
        lambda_normal, lambda_latent: loss weights (1e-2, 1e-4). latent_ramp_epochs: regulariser
            ramp (1000).
        latent_max_norm: the Embedding's ``max_norm`` (codes renormalised to this length at lookup,
            as DeepSDF's code optionally does); None (the paper's, which names none) leaves them
            free.
        rays_per_view: rays drawn per view and step. inside_probability, outside_probability:
            importance weights inside the dilated mask and outside it (0.2, 2e-3). mask_dilation:
            pixels.
        use_normal_loss: False drops the normal term (and its two extra ray queries per ray).
        normal_rays_per_view: how many of the sampled rays also get the normal term (None: all). The
            first rays drawn are mostly inside the mask (importance sampling draws heavy pixels
            first), where the term applies; fewer rays make a step cheaper.
        logged_views: validation views shown as images.
        inference_steps, inference_lr, inference_lambda_depth, inference_lambda_latent: test-time
            latent inference (200, 1e-3, 10, 1). fusion_views_size: image size of the 6 fusion
            views.
        chamfer_points: points sampled on the true mesh. export_ply: reconstructions written as PLY.
        max_nonfinite_steps: steps with a non-finite loss or gradient are skipped (and counted);
            this many in a row stop the run (:mod:`lightning_modules.nonfinite_guard`).
        data_identity: what the latents were trained on (category, instance count, hash of the
            keys), recorded at fit and stored in the checkpoint; leave unset.
    """

    def __init__(
        self,
        network: DeepDDFConfig = PAPER_DEEPDDF,
        num_instances: int | None = None,
        lr_network: float = 1e-4,
        lr_latents: float = 5e-4,
        lambda_normal: float = 1e-2,
        lambda_latent: float = 1e-4,
        latent_ramp_epochs: int = 1000,
        rays_per_view: int = 8192,
        inside_probability: float = 0.2,
        outside_probability: float = 2e-3,
        mask_dilation: int = 2,
        use_normal_loss: bool = True,
        normal_rays_per_view: int | None = None,
        logged_views: int = 4,
        inference_steps: int = 200,
        inference_lr: float = 1e-3,
        inference_lambda_depth: float = 10.0,
        inference_lambda_latent: float = 1.0,
        fusion_views_size: int = 128,
        chamfer_points: int = 30000,
        export_ply: int = 8,
        max_nonfinite_steps: int = 10,
        data_identity: dict | None = None,
        latent_max_norm: float | None = None,
    ):
        super().__init__()
        check_learning_rates(
            lr_network=lr_network, lr_latents=lr_latents, inference_lr=inference_lr
        )
        self.save_hyperparameters()
        self.network = DeepDDF(network)
        self.latents: nn.Embedding | None = None
        self.initial_latents: torch.Tensor | None = None  # (N, Z) the codes before training
        if num_instances is not None:
            self.make_latents(num_instances)
        self.val_error = MeanMetric()
        self.val_error_mean_shape = MeanMetric()
        self.val_normal_error = MeanMetric()
        self.test_chamfer = ChamferDistance(reduction="none")
        self.test_instances = CatMetric()
        self.nonfinite = NonFiniteGuard(max_nonfinite_steps)

    def setup(self, stage: str) -> None:
        """The latent table for the data's training shapes (:meth:`LatentTable.setup_latent_table`):
        a TransPoser run checks its data against the recorded ``data_identity``."""
        self.setup_latent_table(stage, checked_stages=("fit", "test"))

    def configure_optimizers(self):
        return torch.optim.Adam(
            [
                {"params": self.network.parameters(), "lr": self.hparams.lr_network},
                {"params": self.latents.parameters(), "lr": self.hparams.lr_latents},
            ]
        )

    def mean_latent(self) -> torch.Tensor:
        """(Z,) mean of the training latents: the "mean shape" and TransPoser's initial shape."""
        return self.latents.weight.detach().mean(0)

    def training_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> torch.Tensor:
        h = self.hparams
        batch = self.checked(batch, "train")
        rays = sample_view_rays(
            batch, h.rays_per_view, h.inside_probability, h.outside_probability, h.mask_dilation
        )
        latent = self.latents(batch["instance"])
        grid = self.network.voxel_grid(latent) if self.network.config.use_voxel_grid else None
        predicted = query_camera_rays(
            self.network, latent, batch["cam_to_world"], rays.directions, grid
        )
        normals, valid = torch.zeros_like(rays.target_normals), torch.zeros_like(rays.inside)
        if h.use_normal_loss:
            count = h.normal_rays_per_view or h.rays_per_view
            centre = RayDistances(
                predicted.inverse[:, :count],
                predicted.distance[:, :count],
                predicted.hit[:, :count],
            )
            normals[:, :count], valid[:, :count] = normals_from_neighbours(
                self.network,
                latent,
                batch["cam_to_world"],
                rays.directions[:, :count],
                grid,
                centre=centre,
            )
        ramp = min(1.0, self.current_epoch / max(h.latent_ramp_epochs, 1))
        terms = deepddf_loss(
            predicted.inverse,
            rays,
            normals,
            valid,
            latent,
            h.lambda_normal if h.use_normal_loss else 0.0,
            h.lambda_latent * ramp,
        )
        self.log_dict(
            {f"train/{name}": value for name, value in terms.items()},
            prog_bar=False,
            batch_size=latent.shape[0],
        )
        self.log("train/loss_total", terms["loss"], prog_bar=True, batch_size=latent.shape[0])
        self.log("train/skipped_steps", float(self.nonfinite.skipped), batch_size=latent.shape[0])
        self.remember_step(terms["loss"], batch_idx, batch["instance"])
        return terms["loss"]

    def _render(self, latent: torch.Tensor, batch: dict[str, torch.Tensor]):
        height, width = batch["depth"].shape[-2:]
        return render_depth(
            self.network, latent, batch["intrinsics"], batch["cam_to_world"], height, width
        )

    def checked(self, batch: dict[str, torch.Tensor], stage: str) -> dict[str, torch.Tensor]:
        """The batch's views checked where they enter
        (:func:`estimation.observation_checks.check_batch`; empty masks allowed: a view may miss the
        object), counts logged as ``<stage>/inputs/*``: validation's and test's summed over every
        process's batches; training's per step, of rank 0's batch (no collective per step)."""
        batch, report = check_batch(batch, ObservationPolicy(require_mask=False))
        self.log_dict(
            {f"{stage}/inputs/{k}": float(v) for k, v in report.as_dict().items()},
            batch_size=len(batch["depth"]),
            reduce_fx="sum",
            sync_dist=stage != "train",
        )
        return batch

    def validation_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> dict:
        """The batch's validation errors; returns the checked batch, DeepDDF's rendering at the
        learned latents and its neighbour-ray normals (with their validity) for the image
        callbacks."""
        batch = self.checked(batch, "val")
        target = inverse_ray_distance(batch["depth"], batch["mask"], batch["intrinsics"])
        predicted = self._render(self.latents(batch["instance"]), batch)
        mean_shape = self._render(self.mean_latent().expand(len(target), -1), batch)
        self.val_error.update((predicted.inverse_distance - target).abs().mean((-1, -2)))
        self.val_error_mean_shape.update(
            (mean_shape.inverse_distance - target).abs().mean((-1, -2))
        )
        count = len(batch["depth"])
        directions = _pixel_directions(batch, count)
        with torch.no_grad():
            normals, valid = normals_from_neighbours(
                self.network, self.latents(batch["instance"]), batch["cam_to_world"], directions
            )
        truth_normals = batch["normals"].reshape(count, -1, 3)
        both = valid & batch["mask"].reshape(count, -1)
        cosine = (normals[both] * truth_normals[both]).sum(-1).clamp(-1.0, 1.0)
        # every view of every batch and rank
        self.val_normal_error.update(torch.rad2deg(torch.acos(cosine)))
        # the first batch's images: lightning_modules/validation_images.py's DeepDDFViewImages
        return {"batch": batch, "predicted": predicted, "normals": normals, "valid": valid}

    def on_validation_epoch_end(self) -> None:
        values = {
            "val/inverse_depth_l1": self.val_error.compute(),
            "val/inverse_depth_l1_mean_shape": self.val_error_mean_shape.compute(),
            "val/normal_error_deg": self.val_normal_error.compute(),
        }
        self.log_dict(values, prog_bar=True)
        for metric in (self.val_error, self.val_error_mean_shape, self.val_normal_error):
            metric.reset()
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
        """The validation images: truth against DeepDDF of the first views, the latents' PCA."""
        return [DeepDDFViewImages(self.hparams.logged_views), LatentPCAImage()]

    def test_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> None:
        batch = self.checked(batch, "test")
        h = self.hparams
        start = self.mean_latent().expand(len(batch["depth"]), -1)
        views = {
            key: batch[key][:, None] for key in ("depth", "mask", "intrinsics", "cam_to_world")
        }
        latent = infer_latent(
            self.network,
            start,
            views["depth"],
            views["mask"],
            views["intrinsics"],
            views["cam_to_world"],
            h.inference_steps,
            h.inference_lr,
            h.inference_lambda_depth,
            h.inference_lambda_latent,
        )
        clouds = fuse_point_cloud(self.network, latent, h.fusion_views_size)
        data = self.trainer.datamodule
        truth = [
            sample_surface(data.test_mesh(int(i)), h.chamfer_points, seed=int(i)).to(latent)
            for i in batch["instance"]
        ]
        empty = [c.shape[0] == 0 for c in clouds]
        if any(empty):
            raise ValueError(
                "DeepDDF predicts no surface for test instances "
                f"{batch['instance'][empty].tolist()}: the model is untrained or the hit threshold "
                "too high"
            )
        self.test_chamfer.update(clouds, truth)
        self.test_instances.update(batch["instance"].float())
        for cloud, instance in zip(clouds, batch["instance"].tolist(), strict=True):
            if instance < h.export_ply:  # each process its own instances
                write_ply_atomic(
                    cloud, summary_dir(self) / "reconstructions" / f"test_{instance:04d}.ply"
                )

    def on_test_epoch_end(self) -> None:
        chamfer = self.test_chamfer.compute()
        instances = self.test_instances.compute().long()
        data = self.trainer.datamodule
        # one value per instance: a distributed sampler repeats a few test views to even out the
        # processes
        per_instance = {
            data.test_key(i): float(c)
            for i, c in zip(instances.tolist(), chamfer.tolist(), strict=True)
        }
        mean = sum(per_instance.values()) / len(per_instance)
        self.log("test/chamfer", mean)
        write_json(
            self,
            "test_chamfer.json",
            {
                "metric": "squared Chamfer distance, normalised by the true bbox diagonal (the "
                "paper's Table 2, x1e-3)",
                "mean": mean,
                "per_instance": per_instance,
                "network": asdict(self.network.config),
            },
        )
        self.test_chamfer.reset()
        self.test_instances.reset()


def _pixel_directions(batch: dict[str, torch.Tensor], count: int) -> torch.Tensor:
    """(count, H·W, 3) camera-frame pixel ray directions of the batch's first ``count`` views."""
    height, width = batch["depth"].shape[-2:]
    directions, _ = pixel_rays(batch["intrinsics"][:count], height, width)
    return directions.reshape(count, -1, 3)
