"""TransPoser's training (the learned optimiser unrolled with a curriculum), validation and test.

Supplement B: a frozen DeepDDF (loaded from ``deepddf_checkpoint``) renders the current estimate; the loss
is taken after **every** iteration and the network is updated after each one (manual optimisation, the
estimate detached between iterations); Adam 1e-4; 5 iterations for the first 80 epochs, then 10 (the
schedule is a function of the epoch, which a checkpoint restores, so a resumed run follows it). Initial
estimates (B.3): translation = truth + U[−0.3, 0.3] per axis, scale U[0.7, 1.3] per axis, a uniformly random
rotation, the mean training latent. Ground-truth latents are the DeepDDF embedding's rows.

Validation and test report, per iteration t = 0 … T (0 = the initial estimate), the paper's metrics:
T = translation MSE (×10⁻²), R = symmetry-aware Riemannian distance (×10⁻¹, radians), and at test also
S = squared Chamfer distance of the estimated shape to the true mesh in the canonical frame (×10⁻³).
Test also writes the per-iteration attention over views (the paper's attended-views figure) and, for test
instances with a true latent, the S of that latent (the floor DeepDDF sets) and, per iteration, the mean
squared error of the estimated latent to it (``latent_mse_per_iteration``, raw units); validation writes
``val_history.jsonl`` (with the per-iteration latent error: validation chairs are DeepDDF training shapes)
and an image of the last iteration's inputs. ``predict`` returns every trajectory's
per-iteration estimates (:meth:`TransPoserModule.predict_step`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import torch
from lightning.pytorch import LightningModule
from torch import nn
from torchmetrics import MeanMetric

from geometry.rotations import SYMMETRY_LABELS, random_rotations
from lightning_modules.deepddf_module import DeepDDFModule
from lightning_modules.estimation_loop import Views, estimate_shape_and_pose
from lightning_modules.run_outputs import append_json_line, log_images, write_json
from lightning_modules.shape_inference import fuse_point_cloud, sample_surface
from lightning_modules.synthetic_shapes import synthetic_shape_views
from lightning_modules.transposer_losses import LossWeights, transposer_loss
from lightning_modules.transposer_reports import input_panel, write_attention_report, write_convergence_report
from metrics.functional.chamfer import chamfer_distance
from metrics.functional.rotation import rotation_error
from metrics.functional.translation import translation_error
from networks.baseline_ma import BaselineMA, BaselineMAConfig
from networks.transposer import PAPER_TRANSPOSER, Estimate, TransPoser, TransPoserConfig, view_attention

MODES = ("transposer", "baseline_ma")
METRIC_SCALES = {"T": 1e-2, "R": 1e-1, "S": 1e-3}
"""The paper's reporting units: values are divided by these (T ×10⁻², R ×10⁻¹, S ×10⁻³)."""


def per_iteration_curves(metrics: nn.ModuleDict, names: tuple[str, ...], steps: int) -> dict[str, list[float]]:
    """``{name: [metric "<name>_<t>" for t < steps]}`` computed and in the paper's units (METRIC_SCALES)."""
    return {m: [float(metrics[f"{m}_{t}"].compute()) / METRIC_SCALES[m] for t in range(steps)] for m in names}


class TransPoserModule(LightningModule):
    """TransPoser (or the Ma-et-al. baseline) trained on synthetic trajectories.

    Args:
        deepddf_checkpoint: a trained :class:`DeepDDFModule` checkpoint of the category.
        network: TransPoser's sizes (:class:`TransPoserConfig`); its ablation fields are set by the flags
            below and its latent size by the DeepDDF.
        mode: ``"transposer"`` or ``"baseline_ma"`` (Table 3's "Baseline based on Ma et al.").
        use_decoder, use_nocs, use_camera_pe, use_current_view_token: the ablations ("w/o Dec.", "w/o NOCS",
            "w/o Camera PE", "w/o m^t_{K^t}"); a switched-off part is not built.
        iterations, views_every: 10 iterations, a view added every 2.
        warmup_iterations, warmup_epochs: the curriculum (5 iterations for the first 80 epochs).
        lr: Adam (1e-4). lambda_p … lambda_z: loss weights (10, 1, 1, 1, 1; λ_r 0.1 for tables).
        crop_size: side of the cropped, resampled surface maps (128).
        init_translation_noise, init_scale_range: initial estimates (±0.3, [0.7, 1.3]).
        chamfer_points, fusion_views_size: shape evaluation (points on the true mesh; DeepDDF views).
        synthetic_shape_fraction: the fraction of training trajectories whose shape is a latent mix seen
            through DeepDDF (:mod:`lightning_modules.synthetic_shapes`; not in the paper, 0 = off).
        seed: seeds the fixed initial estimates of validation and test.
    """

    def __init__(self, deepddf_checkpoint: str | Path, network: TransPoserConfig = PAPER_TRANSPOSER,
                 mode: str = "transposer", use_decoder: bool = True, use_nocs: bool = True,
                 use_camera_pe: bool = True, use_current_view_token: bool = True, iterations: int = 10,
                 views_every: int = 2, warmup_iterations: int = 5, warmup_epochs: int = 80, lr: float = 1e-4,
                 lambda_p: float = 10.0, lambda_g: float = 1.0, lambda_r: float = 1.0, lambda_s: float = 1.0,
                 lambda_z: float = 1.0, crop_size: int = 128, init_translation_noise: float = 0.3,
                 init_scale_range: tuple[float, float] = (0.7, 1.3), chamfer_points: int = 10000,
                 fusion_views_size: int = 64, synthetic_shape_fraction: float = 0.0, seed: int = 0):
        super().__init__()
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        if not 0.0 <= synthetic_shape_fraction <= 1.0:
            raise ValueError(f"synthetic_shape_fraction must lie in [0, 1], got {synthetic_shape_fraction}")
        deepddf_checkpoint = str(deepddf_checkpoint)  # a plain string in the checkpoint's hyper-parameters
        self.save_hyperparameters()
        self.automatic_optimization = False
        deepddf = DeepDDFModule.load_from_checkpoint(deepddf_checkpoint, map_location="cpu")
        self.deepddf = deepddf.network.requires_grad_(False).eval()
        self.register_buffer("gt_latents", deepddf.latents.weight.detach().clone())
        self.training_rows: torch.Tensor | None = None  # TransPoser's training instances' rows, set in setup
        latent_dim = self.deepddf.config.latent_dim
        if mode == "transposer":
            self.config = replace(network, latent_dim=latent_dim, use_decoder=use_decoder, use_nocs=use_nocs,
                                  use_camera_pe=use_camera_pe, use_current_view_token=use_current_view_token)
            self.net = TransPoser(self.config)
        else:
            self.config = BaselineMAConfig(latent_dim=latent_dim, backbone_width=network.backbone_width,
                                           head_hidden=network.head_hidden, use_nocs=use_nocs)
            self.net = BaselineMA(self.config)
        self.weights = LossWeights(lambda_p, lambda_g, lambda_r, lambda_s, lambda_z)
        steps = iterations + 1
        self.val_metrics = nn.ModuleDict({f"{m}_{t}": MeanMetric() for m in ("T", "R") for t in range(steps)})
        self.val_loss = MeanMetric()
        self.val_latent_error = nn.ModuleDict({str(t): MeanMetric() for t in range(steps)})  # MSE(z, z_true)
        self.test_metrics = nn.ModuleDict({f"{m}_{t}": MeanMetric() for m in ("T", "R", "S") for t in range(steps)})
        self.max_views = 1 + (iterations - 1) // views_every  # the most views the loop ever uses
        self.test_attention = nn.ModuleDict({f"{t}_{k}": MeanMetric() for t in range(iterations)
                                             for k in range(self.max_views)})
        self.attention_example: tuple[np.ndarray, np.ndarray] | None = None
        self.test_shape_floor = MeanMetric()  # S of the true latents, for test instances that have one
        self.test_latent_error = nn.ModuleDict({str(t): MeanMetric() for t in range(steps)})  # MSE(z, z_true)

    # ------------------------------------------------------------------------------------ set-up

    def setup(self, stage: str) -> None:
        """Check that the data's latent indices point into this DeepDDF's latent table (one row per DeepDDF
        training instance): a DeepDDF trained on other instances would give wrong or out-of-range targets.
        Synthetic shapes mix only the latents of TransPoser's training instances (:meth:`mixing_latents`)."""
        data = getattr(self.trainer, "datamodule", None)
        expected = getattr(data, "num_latents", None)
        if expected is not None and expected != len(self.gt_latents):
            raise ValueError(
                f"deepddf_checkpoint {self.hparams.deepddf_checkpoint} holds {len(self.gt_latents)} latents, but the "
                f"data has {expected} DeepDDF training instances: data.num_procedural, data.seed and "
                f"data.shapenet_root must be those of the DeepDDF run")
        train_set = getattr(data, "train_set", None)
        self.training_rows = None if train_set is None else torch.as_tensor(train_set.instances)

    def mixing_latents(self) -> torch.Tensor:
        """(N, Z) the partners of synthetic shapes: the TransPoser-training instances' latents (all rows when
        no datamodule says which), so validation chairs' shapes never leak into training."""
        rows = self.training_rows
        return self.gt_latents if rows is None else self.gt_latents[rows.to(self.gt_latents.device)]

    def configure_optimizers(self):
        return torch.optim.Adam(self.net.parameters(), lr=self.hparams.lr)

    def iterations_now(self) -> int:
        """The curriculum: ``warmup_iterations`` during the first ``warmup_epochs`` epochs of fit."""
        h = self.hparams
        return h.warmup_iterations if self.current_epoch < h.warmup_epochs else h.iterations

    @staticmethod
    def views(batch: dict[str, torch.Tensor]) -> Views:
        valid = batch.get("view_valid", torch.ones(batch["depth"].shape[:2], dtype=torch.bool,
                                                   device=batch["depth"].device))
        return Views(batch["depth"], batch["mask"], batch["intrinsics"], batch["cam_to_world"], valid)

    def target(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        index = batch["latent_index"]
        latent = self.gt_latents[index.clamp_min(0)]
        return {"translation": batch["translation"], "rotation": batch["rotation"], "scale": batch["scale"],
                "latent": latent, "symmetry": batch["symmetry"], "has_latent": index >= 0}

    def initial_estimate(self, batch: dict[str, torch.Tensor], fixed: bool) -> Estimate:
        """Supplement B.3's initialisation; ``fixed`` seeds it by (seed, instance, trajectory)."""
        h = self.hparams
        size = len(batch["translation"])
        device, dtype = batch["translation"].device, batch["translation"].dtype
        noise, scale, rotation = [], [], []
        for i in range(size):
            generator = None
            if fixed:
                generator = torch.Generator().manual_seed(
                    hash((h.seed, int(batch["instance"][i]), int(batch["trajectory"][i]))) % (2**63))
            noise.append((torch.rand(3, generator=generator) * 2 - 1) * h.init_translation_noise)
            low, high = h.init_scale_range
            scale.append(torch.rand(3, generator=generator) * (high - low) + low)
            rotation.append(random_rotations(1, generator=generator)[0])
        latent = self.gt_latents.mean(0).expand(size, -1)
        return Estimate.from_pose(torch.stack(rotation).to(device, dtype), torch.stack(scale).to(device, dtype),
                                  batch["translation"] + torch.stack(noise).to(device, dtype), latent)

    def run(self, batch: dict[str, torch.Tensor], fixed: bool, iterations: int, on_iteration=None,
            views: Views | None = None):
        """The estimation loop on ``views`` (default: the batch's own observations)."""
        views = self.views(batch) if views is None else views
        return estimate_shape_and_pose(self.net, self.deepddf, views, self.initial_estimate(batch, fixed),
                                       iterations, self.hparams.views_every, self.hparams.crop_size, on_iteration)

    # ------------------------------------------------------------------------------------ fit

    def training_inputs(self, batch: dict[str, torch.Tensor]) -> tuple[dict[str, torch.Tensor], Views, torch.Tensor]:
        """``(target, views, replaced)`` of a training batch: with ``synthetic_shape_fraction`` > 0 some
        trajectories' views and target latents are synthetic shapes (the (B,) bool ``replaced``)."""
        target, views = self.target(batch), self.views(batch)
        replaced = torch.zeros(len(target["latent"]), dtype=torch.bool, device=target["latent"].device)
        if self.hparams.synthetic_shape_fraction > 0:
            truth = Estimate.from_pose(target["rotation"], target["scale"], target["translation"], target["latent"])
            views, target["latent"], replaced = synthetic_shape_views(
                self.deepddf, views, truth, self.mixing_latents(), self.hparams.synthetic_shape_fraction)
        return target, views, replaced

    def training_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> None:
        optimizer = self.optimizers()
        target, views, replaced = self.training_inputs(batch)
        size = len(batch["translation"])
        if self.hparams.synthetic_shape_fraction > 0:
            self.log("train/synthetic_shapes", replaced.float().mean(), batch_size=size)
        totals: dict[str, float] = {}

        def step(t: int, estimate: Estimate) -> None:
            terms = transposer_loss(*estimate.as_tuple(), target, self.weights)
            optimizer.zero_grad()
            self.manual_backward(terms["loss"])
            optimizer.step()
            for name, value in terms.items():
                totals[name] = totals.get(name, 0.0) + float(value.detach())

        iterations = self.iterations_now()
        self.run(batch, fixed=False, iterations=iterations, on_iteration=step, views=views)
        self.log_dict({f"train/{k}": v / iterations for k, v in totals.items()}, batch_size=size)
        self.log("train/iterations", float(iterations), batch_size=size)

    # ------------------------------------------------------------------------------------ evaluation

    def _pose_errors(self, estimate: Estimate, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        labels = [SYMMETRY_LABELS[int(code)] for code in batch["symmetry"]]
        return {"T": translation_error(estimate.p, batch["translation"], reduction="none"),
                "R": rotation_error(estimate.rotation(), batch["rotation"], labels, reduction="none")}

    def validation_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> None:
        target = self.target(batch)
        result = self.run(batch, fixed=True, iterations=self.hparams.iterations)
        loss = sum(transposer_loss(*e.as_tuple(), target, self.weights)["loss"] for e in result.estimates[1:])
        if batch_idx == 0 and not self.trainer.sanity_checking:
            inputs, active = result.inputs, result.inputs.view_mask[0]
            crops = [images[0, active].float().cpu().numpy()
                     for images in (inputs.observed, inputs.predicted, inputs.difference)]
            log_images(self, "val/inputs", [input_panel(*crops)],
                       [f"epoch {self.current_epoch}: observed | DeepDDF at the estimate | difference, last iteration"])
        self.val_loss.update(loss)
        for t, estimate in enumerate(result.estimates):
            self.val_latent_error[str(t)].update((estimate.z - target["latent"]).pow(2).mean(-1))
            for name, values in self._pose_errors(estimate, batch).items():
                self.val_metrics[f"{name}_{t}"].update(values)

    def on_validation_epoch_end(self) -> None:
        last = self.hparams.iterations
        self.log("val/loss", self.val_loss.compute(), prog_bar=True)
        self.log_dict({f"val/{m}": self.val_metrics[f"{m}_{last}"].compute() / METRIC_SCALES[m] for m in ("T", "R")},
                      prog_bar=True)
        self.log_dict({f"val/{m}_initial": self.val_metrics[f"{m}_0"].compute() / METRIC_SCALES[m]
                       for m in ("T", "R")})
        latent_errors = [float(self.val_latent_error[str(t)].compute()) for t in range(last + 1)]
        self.log_dict({"val/latent_mse": latent_errors[-1], "val/latent_mse_initial": latent_errors[0]})
        if not self.trainer.sanity_checking:
            append_json_line(self, "val_history.jsonl", {
                "epoch": self.current_epoch, "step": self.global_step, "loss": float(self.val_loss.compute()),
                "per_iteration": per_iteration_curves(self.val_metrics, ("T", "R"), last + 1),
                "latent_mse_per_iteration": latent_errors})
        for metric in (self.val_loss, *self.val_metrics.values(), *self.val_latent_error.values()):
            metric.reset()

    def _true_surfaces(self, batch: dict[str, torch.Tensor]) -> list[torch.Tensor]:
        """(chamfer_points, 3) samples of each trajectory's true mesh (canonical frame), one per batch item."""
        source = self.trainer.datamodule.test_set.source
        return [sample_surface(source.mesh(int(i)), self.hparams.chamfer_points, seed=int(i))
                for i in batch["instance"]]

    def _shape_error(self, latent: torch.Tensor, truth: list[torch.Tensor]) -> torch.Tensor:
        """(B,) Chamfer distance of DeepDDF's fused shape for each (B, Z) latent to ``truth``; NaN where
        DeepDDF predicts no surface."""
        clouds = fuse_point_cloud(self.deepddf, latent, self.hparams.fusion_views_size)
        truth = [points.to(latent) for points in truth]
        empty = torch.tensor([c.shape[0] == 0 for c in clouds])
        clouds = [c if c.shape[0] else torch.zeros(1, 3, dtype=latent.dtype) for c in clouds]
        errors = chamfer_distance(clouds, truth, reduction="none")
        return torch.where(empty.to(errors.device), torch.full_like(errors, math.nan), errors)

    def test_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> None:
        result = self.run(batch, fixed=True, iterations=self.hparams.iterations)
        truth = self._true_surfaces(batch)
        for t, estimate in enumerate(result.estimates):
            errors = self._pose_errors(estimate, batch)
            errors["S"] = self._shape_error(estimate.z, truth)
            for name, values in errors.items():
                self.test_metrics[f"{name}_{t}"].update(values[torch.isfinite(values)])
        self._update_attention(result.attention, batch)
        target = self.target(batch)
        known = target["has_latent"]
        if known.any():  # the floor of S (DeepDDF's own shape for the true latent) and the latent's error
            floor = self._shape_error(target["latent"], truth)
            self.test_shape_floor.update(floor[known & torch.isfinite(floor)])
            for t, estimate in enumerate(result.estimates):
                self.test_latent_error[str(t)].update((estimate.z - target["latent"])[known].pow(2).mean(-1))

    def _update_attention(self, attention: list[torch.Tensor | None], batch: dict[str, torch.Tensor]) -> None:
        """Accumulate the per-view attention of every iteration; keep the first trajectory as the example."""
        if attention[0] is None:  # the baseline has no attention
            return
        per_view = torch.stack([view_attention(a) for a in attention], dim=1)  # (B, T, K)
        valid = self.views(batch).valid
        views = min(per_view.shape[2], self.max_views)
        for t in range(per_view.shape[1]):
            for k in range(views):
                self.test_attention[f"{t}_{k}"].update(per_view[valid[:, k], t, k])
        if self.attention_example is None:
            self.attention_example = (batch["depth"][0, :views].float().cpu().numpy(),
                                      per_view[0, :, :views].float().cpu().numpy())

    def predict_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> dict:
        """The estimates of a batch of trajectories from the fixed initial estimates: ``key`` (B strings),
        ``instance``, ``trajectory`` (B,); per iteration t = 0 … T (0 = the initial estimate) ``translation``
        (B, T+1, 3), ``rotation`` (B, T+1, 3, 3) and ``scale`` (B, T+1, 3) of ``T_world_obj`` (world = the
        first camera); ``latent`` (B, Z) after the last iteration.
        :class:`~lightning_modules.estimate_writer.EstimateWriter` writes them."""
        estimates = self.run(batch, fixed=True, iterations=self.hparams.iterations).estimates
        return {"key": batch["key"], "instance": batch["instance"], "trajectory": batch["trajectory"],
                "translation": torch.stack([e.p for e in estimates], dim=1),
                "rotation": torch.stack([e.rotation() for e in estimates], dim=1),
                "scale": torch.stack([e.s for e in estimates], dim=1), "latent": estimates[-1].z}

    def on_test_epoch_end(self) -> None:
        steps = self.hparams.iterations + 1
        curves = per_iteration_curves(self.test_metrics, ("T", "R", "S"), steps)
        self.log_dict({f"test/{m}": values[-1] for m, values in curves.items()})
        self.log_dict({f"test/{m}_initial": values[0] for m, values in curves.items()})
        category = getattr(self.trainer.datamodule.hparams, "category", "?")
        summary = {"category": category, "mode": self.hparams.mode, "network": asdict(self.config),
                   "units": "T: translation MSE x1e-2, R: Riemannian distance x1e-1 rad, S: Chamfer x1e-3",
                   "per_iteration": curves}
        if self.test_shape_floor.update_called:
            summary["S_true_latent"] = float(self.test_shape_floor.compute()) / METRIC_SCALES["S"]
            summary["latent_mse_per_iteration"] = [float(self.test_latent_error[str(t)].compute())
                                                   for t in range(steps)]
        title = f"{category}: {self.hparams.mode}"
        write_convergence_report(self, curves, title=title)
        if self.attention_example is not None:
            depth, example = self.attention_example
            views = depth.shape[0]
            summary["attention_per_iteration"] = [
                [float(self.test_attention[f"{t}_{k}"].compute()) for k in range(views)]
                for t in range(self.hparams.iterations)]
            write_attention_report(self, summary["attention_per_iteration"], depth, example, title)
        write_json(self, "test_errors.json", summary)
        for metric in (*self.test_metrics.values(), *self.test_attention.values(), self.test_shape_floor,
                       *self.test_latent_error.values()):
            metric.reset()
        self.attention_example = None
