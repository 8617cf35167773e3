"""TransPoser's training (the learned optimiser unrolled with a curriculum) and validation; its test
and predict are every estimation module's
(:class:`~lightning_modules.estimation_module.EstimationModule`), run by the learned estimator
(:class:`estimation.estimators.LearnedEstimator`).

Supplement B: the frozen DeepDDF renders the current estimate; the loss is taken after **every**
iteration and the network is updated after each one (manual optimisation, the estimate detached
between iterations); Adam 1e-4; 5 iterations for the first 80 epochs, then 10 (the schedule is a
function of the epoch, which a checkpoint restores, so a resumed run follows it). Initial estimates
(B.4): translation = truth + U[−0.3, 0.3] per axis, scale U[0.7, 1.3] per axis, a rotation drawn by
``init_rotation`` (uniform on SO(3) by default), the mean training latent. Ground-truth latents are
the rows of DeepDDF's latent table.

Validation reports, per iteration t = 0 … T (0 = the initial estimate), T and R as the test does and
the mean squared error of the estimated latent to the true one (``latent_mse_per_iteration``, raw
units: validation chairs are DeepDDF training shapes), writes ``val_history.jsonl`` and logs an
image of the last iteration's inputs. The test adds the per-iteration attention over views (the
paper's attended-views figure).
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import torch

from estimation.estimators import Estimator, LearnedEstimator
from estimation.loop import Views, estimate_shape_and_pose
from estimation.multi_start import SINGLE_START, MultiStart
from estimation.online import OnlineEstimator
from estimation.pose_refinement import NO_REFINEMENT, PoseRefinement
from estimation.synthetic_shapes import synthetic_shape_views
from estimation.transposer_losses import PAPER_WEIGHTS, LossWeights, transposer_loss
from lightning_modules.estimation_module import EstimationModule
from lightning_modules.network_start import load_network_start, read_network_start
from lightning_modules.nonfinite_guard import (
    NonFiniteGuard,
    check_finite_state,
    guarded_manual_step,
)
from lightning_modules.run_outputs import append_json_line
from lightning_modules.scan_objects import is_scan_objects
from lightning_modules.settings_checks import check_learning_rates, check_per_iteration_strategy
from lightning_modules.transposer_settings import Curriculum
from lightning_modules.validation_images import TransPoserInputPanel
from networks.deepddf_config import DeepDDFConfig
from networks.estimate import Estimate
from networks.learned_optimisers import MODES, build_network
from networks.transposer_config import TransPoserConfig

logger = logging.getLogger(__name__)
PAPER_SIZES = TransPoserConfig()
"""The paper's network with the latent size left to the DeepDDF."""
PAPER_CROP_SIZE = 128
"""The paper's side of the cropped, resampled surface maps."""


class TransPoserModule(EstimationModule):
    """TransPoser (or the Ma-et-al. baseline) trained on synthetic trajectories.

    Args:
        deepddf_checkpoint: a trained :class:`DeepDDFModule` checkpoint of the category; read only
            when the frozen DeepDDF is not already part of this module's own checkpoint (to start a
            ``fit``).
        network: TransPoser's sizes and ablation switches (:class:`TransPoserConfig`: the only place
            they are set; ``latent_dim`` unset takes the DeepDDF's). None: the paper's, or
            ``init_weights``' when the fit starts from that checkpoint alone (below).
        mode: ``"transposer"`` or ``"baseline_ma"`` (Table 3's "Baseline based on Ma et al."); None:
            ``"transposer"``, or ``init_weights``'.
        iterations, views_every: 10 iterations, a view added every 2.
        warmup_iterations, warmup_epochs: the curriculum (5 iterations for the first 80 epochs).
        lr: Adam (1e-4). lambda_p … lambda_z: loss weights (10, 1, 1, 1, 1; λ_r 0.1 for tables).
        crop_size: side of the cropped, resampled surface maps (None: 128, or ``init_weights``').
        init_translation_noise, init_scale_range: initial estimates (±0.3, [0.7, 1.3]).
        init_rotation, init_rotation_max_deg: how the initial rotation is drawn, in training and
            evaluation alike (:data:`estimation.initial_estimate.INIT_ROTATIONS`): ``haar`` (uniform
            on SO(3), today's reading of the paper), ``axis_angle`` (the truth turned about a random
            axis by U[0, max] degrees; 90 is the authors' code, 0 starts at the true rotation) or
            ``yaw`` (upright, random yaw).
        chamfer_points, fusion_views_size: shape evaluation (points on the true mesh; DeepDDF
            views).
        synthetic_shape_fraction: the fraction of training trajectories whose shape is a latent mix
            seen through DeepDDF (:mod:`estimation.synthetic_shapes`; not in the paper, 0 = off).
        multi_start: test and predict from H starts per trajectory, the best-scored kept
            (:class:`estimation.multi_start.MultiStart`: ``starts``, ``scored_after``, ``kept``; 1
            start by default, e.g. ``--model.init_args.multi_start.starts=16``); every test and
            predict estimate comes with its score (:mod:`estimation.estimate_score`). Training and
            validation run one start.
        refinement: test and predict only: Adam steps on the pose alone through DeepDDF after the
            last iteration (:class:`estimation.pose_refinement.PoseRefinement`; 0 steps, off, by
            default, e.g. ``--model.init_args.refinement.steps=60``); the refined estimate is
            appended after the last iteration's (the per-iteration errors get one more entry) and
            its score replaces the loop's.
        seed: seeds the fixed initial estimates of validation and test.
        max_nonfinite_steps: optimiser steps with a non-finite loss or gradient are skipped (and
            counted); this many in a row stop the run (:mod:`lightning_modules.nonfinite_guard`).
        deepddf_network, num_latents, deepddf_data: the frozen DeepDDF's config, latent-table size
            and what its latents were trained on (category, count, hash of the shapes' keys). Filled
            in from ``deepddf_checkpoint`` and stored in this module's checkpoint, so
            ``test``/``predict`` (and ``load_from_checkpoint``) rebuild the DeepDDF from the
            TransPoser checkpoint alone, and data of another category or shape set is refused; leave
            unset.
        init_weights: fine-tuning: a TransPoser checkpoint of the same mode, sizes and DeepDDF whose
            network weights start this fit (read when a fit starts without ``--ckpt_path``; the
            optimiser, epochs and curriculum start afresh, so set ``warmup_epochs`` for the new
            run). None: a fresh network. Without ``deepddf_checkpoint`` the fit starts from this
            checkpoint alone: its frozen DeepDDF and latent table, and its ``network``, ``mode``
            and ``crop_size`` where those are unset (the real-data fine-tune,
            ``configs/finetune_scan2cad_*.yaml``).
    """

    def __init__(
        self,
        deepddf_checkpoint: str | Path | None = None,
        network: TransPoserConfig | None = None,
        mode: str | None = None,
        iterations: int = 10,
        views_every: int = 2,
        warmup_iterations: int = 5,
        warmup_epochs: int = 80,
        lr: float = 1e-4,
        lambda_p: float = PAPER_WEIGHTS.p,
        lambda_g: float = PAPER_WEIGHTS.g,
        lambda_r: float = PAPER_WEIGHTS.r,
        lambda_s: float = PAPER_WEIGHTS.s,
        lambda_z: float = PAPER_WEIGHTS.z,
        crop_size: int | None = None,
        init_translation_noise: float = 0.3,
        init_scale_range: tuple[float, float] = (0.7, 1.3),
        init_rotation: str = "haar",
        init_rotation_max_deg: float = 90.0,
        chamfer_points: int = 10000,
        fusion_views_size: int = 64,
        synthetic_shape_fraction: float = 0.0,
        multi_start: MultiStart = SINGLE_START,
        refinement: PoseRefinement = NO_REFINEMENT,
        seed: int = 0,
        deepddf_network: DeepDDFConfig | None = None,
        num_latents: int | None = None,
        deepddf_data: dict | None = None,
        max_nonfinite_steps: int = 10,
        init_weights: str | Path | None = None,
    ):
        if init_weights is not None and deepddf_checkpoint is None and deepddf_network is None:
            # a fine-tune from a TransPoser checkpoint alone: its DeepDDF, sizes, mode and crops
            pretrained = read_network_start(init_weights)
            saved = pretrained["hyper_parameters"]
            network = saved["network"] if network is None else network
            mode = saved.get("mode", "transposer") if mode is None else mode
            crop_size = saved["crop_size"] if crop_size is None else crop_size
            deepddf_network, num_latents, deepddf_data = (
                saved["deepddf_network"],
                saved["num_latents"],
                saved.get("deepddf_data"),
            )
        else:
            pretrained = None
        network = PAPER_SIZES if network is None else network
        network = TransPoserConfig(**network) if isinstance(network, dict) else network
        mode = "transposer" if mode is None else mode
        crop_size = PAPER_CROP_SIZE if crop_size is None else crop_size
        if mode not in MODES:  # before the DeepDDF is read
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        check_learning_rates(lr=lr)
        if not 0.0 <= synthetic_shape_fraction <= 1.0:
            raise ValueError(
                f"synthetic_shape_fraction must lie in [0, 1], got {synthetic_shape_fraction}"
            )
        # plain strings in the checkpoint's hyper-parameters (the parent records this frame's
        # arguments too)
        deepddf_checkpoint, init_weights = (
            None if path is None else str(path) for path in (deepddf_checkpoint, init_weights)
        )
        super().__init__(
            deepddf_checkpoint,
            iterations,
            views_every,
            init_translation_noise,
            init_scale_range,
            init_rotation,
            init_rotation_max_deg,
            chamfer_points,
            fusion_views_size,
            multi_start,
            refinement,
            seed,
            deepddf_network,
            num_latents,
            deepddf_data,
        )
        self.automatic_optimization = False
        self.training_rows: torch.Tensor | None = (
            None  # TransPoser's training instances' rows, set in setup
        )
        self.mode, self.lr, self.crop_size, self.init_weights = mode, lr, crop_size, init_weights
        self.curriculum = Curriculum(warmup_iterations, warmup_epochs)
        self.synthetic_shape_fraction = synthetic_shape_fraction
        self.net, self.config = build_network(mode, network, self.deepddf.config.latent_dim)
        self.weights = LossWeights(lambda_p, lambda_g, lambda_r, lambda_s, lambda_z)
        self.nonfinite = NonFiniteGuard(max_nonfinite_steps)
        # optimiser steps of init_weights when its network is already loaded here (else None)
        self.started_steps: int | None = None
        if pretrained is not None:
            self.load_state_dict(pretrained["state_dict"])  # the network and the frozen DeepDDF
            self.deepddf_loaded = True
            self.started_steps = int(pretrained.get("global_step", 0))

    # ------------------------------------------------------------------------------------ set-up

    def setup(self, stage: str) -> None:
        """The data checks (:meth:`EstimationModule.setup`) and DDP's for fit; synthetic shapes mix
        only the latents of TransPoser's training instances, and only on synthetic data.

        Raises:
            ValueError: ``synthetic_shape_fraction`` > 0 on real scans.
        """
        self.check_strategy(stage)
        super().setup(stage)
        data = self.trainer.datamodule
        if not is_scan_objects(data):
            self.training_rows = torch.as_tensor(data.training_latent_rows)
        elif self.synthetic_shape_fraction > 0:
            raise ValueError(
                f"model.init_args.synthetic_shape_fraction {self.synthetic_shape_fraction}: "
                f"synthetic shapes are a synthetic-data option, {type(data).__name__} holds scans"
            )

    def check_strategy(self, stage: str) -> None:
        check_per_iteration_strategy(self.trainer.strategy, stage)

    def on_fit_start(self) -> None:
        self._require_deepddf()
        if self.init_weights is not None and self.trainer.ckpt_path is None:
            steps = self.started_steps  # read with the DeepDDF when the module was built
            if steps is None:
                steps = load_network_start(
                    self.net, self.init_weights, self.mode, self.deepddf_data
                )
            logger.info(
                "network weights from %s (%d optimiser steps); the optimiser starts afresh",
                self.init_weights,
                steps,
            )

    def on_validation_start(self) -> None:
        self._require_deepddf()

    def online_estimator(
        self,
        iterations_per_frame: int | None = None,
        initial_scale: float = 1.0,
        multi_start: MultiStart | None = None,
        up: torch.Tensor | None = None,
    ) -> OnlineEstimator:
        """An :class:`estimation.online.OnlineEstimator` with this module's network, frozen DeepDDF,
        mean latent and crop size; ``iterations_per_frame`` defaults to ``views_every`` (the
        training curriculum's view interval), ``multi_start`` to this module's, ``up`` (the world's
        up direction) to the first camera's. E.g.
        ``TransPoserModule.load_from_checkpoint(path).online_estimator()``."""
        iterations = (
            self.schedule.views_every if iterations_per_frame is None else iterations_per_frame
        )
        return OnlineEstimator(
            self.net,
            self.deepddf,
            self.latent_table.mean(0),
            iterations,
            self.crop_size,
            initial_scale,
            self.multi_start if multi_start is None else multi_start,
            up,
        )

    def mixing_latents(self) -> torch.Tensor:
        """(N, Z) the partners of synthetic shapes: the TransPoser-training instances' latents (all
        rows when no datamodule says which), so validation chairs' shapes never leak into
        training."""
        rows = self.training_rows
        return (
            self.latent_table
            if rows is None
            else self.latent_table[rows.to(self.latent_table.device)]
        )

    def configure_callbacks(self) -> list:
        """The validation image: the first trajectory's last network inputs."""
        return [TransPoserInputPanel()]

    def configure_optimizers(self):
        return torch.optim.Adam(self.net.parameters(), lr=self.lr)

    def iterations_now(self) -> int:
        """The curriculum: ``warmup_iterations`` during the first ``warmup_epochs`` epochs of
        fit."""
        return self.curriculum.iterations(self.current_epoch, self.schedule)

    def run(
        self,
        batch: dict[str, torch.Tensor],
        fixed: bool,
        iterations: int,
        on_iteration=None,
        views: Views | None = None,
    ):
        """The estimation loop on ``views`` (default: the batch's own observations)."""
        views = self.views(batch) if views is None else views
        return estimate_shape_and_pose(
            self.net,
            self.deepddf,
            views,
            self.initial_estimate(batch, fixed),
            iterations,
            self.schedule.views_every,
            self.crop_size,
            on_iteration,
        )

    def estimator(self) -> Estimator:
        """What test and predict run (:mod:`estimation.estimators`): the learned loop with this
        module's network, schedule, multi-start and refinement, built on each call (a benchmark may
        swap any of them)."""
        return LearnedEstimator(
            self.net, self.schedule, self.crop_size, self.multi_start, self.refinement
        )

    # ------------------------------------------------------------------------------------ fit

    def training_inputs(
        self, batch: dict[str, torch.Tensor]
    ) -> tuple[dict[str, torch.Tensor], Views, torch.Tensor]:
        """``(target, views, replaced)`` of a training batch: with ``synthetic_shape_fraction`` > 0
        some trajectories' views and target latents are synthetic shapes (the (B,) bool
        ``replaced``)."""
        target, views = self.target(batch), self.views(batch, "train")
        replaced = torch.zeros(
            len(target["latent"]), dtype=torch.bool, device=target["latent"].device
        )
        if self.synthetic_shape_fraction > 0:
            truth = Estimate.from_pose(
                target["rotation"], target["scale"], target["translation"], target["latent"]
            )
            views, target["latent"], replaced = synthetic_shape_views(
                self.deepddf, views, truth, self.mixing_latents(), self.synthetic_shape_fraction
            )
        return target, views, replaced

    def training_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> None:
        optimizer = self.optimizers()
        target, views, replaced = self.training_inputs(batch)
        size = len(batch["translation"])
        if self.synthetic_shape_fraction > 0:
            self.log("train/synthetic_shapes", replaced.float().mean(), batch_size=size)
        totals: dict[str, float] = {}
        taken = 0  # optimiser steps taken in this batch
        # BatchNorm statistics before the batch
        good_buffers = [b.detach().clone() for b in self.net.buffers()]

        def step(t: int, estimate: Estimate) -> None:
            nonlocal taken
            terms = transposer_loss(estimate, target, self.weights)
            if guarded_manual_step(
                self,
                optimizer,
                terms["loss"],
                self.net,
                good_buffers,
                lambda: (
                    f"epoch {self.current_epoch}, batch {batch_idx}, iteration {t}, instances "
                    f"{batch['instance'].tolist()}"
                ),
            ):
                taken += 1
                for name, value in terms.items():
                    totals[name] = totals.get(name, 0.0) + float(value.detach())

        iterations = self.iterations_now()
        self.run(batch, fixed=False, iterations=iterations, on_iteration=step, views=views)
        self.log_dict({f"train/{k}": v / max(taken, 1) for k, v in totals.items()}, batch_size=size)
        self.log("train/iterations", float(iterations), batch_size=size)
        self.log("train/skipped_steps", float(self.nonfinite.skipped), batch_size=size)

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        check_finite_state(checkpoint)

    # ------------------------------------------------------------------------------------
    # evaluation

    def validation_step(self, batch: dict[str, torch.Tensor], batch_idx: int):
        target = self.target(batch)
        result = self.run(
            batch, fixed=True, iterations=self.schedule.iterations, views=self.views(batch, "val")
        )
        loss = sum(transposer_loss(e, target, self.weights)["loss"] for e in result.estimates[1:])
        self.evaluation.update_validation(result.estimates, batch, target["latent"], loss)
        return result  # its last network inputs: validation_images.TransPoserInputPanel

    def on_validation_epoch_end(self) -> None:
        summary = self.evaluation.validation_summary()
        curves, latent_errors = summary["per_iteration"], summary["latent_mse_per_iteration"]
        self.log("val/loss", summary["loss"], prog_bar=True)
        # the checkpoint choice: the validation loss only once training runs the final iteration
        # count
        full = self.curriculum.finished(self.current_epoch)
        self.log("val/loss_after_curriculum", summary["loss"] if full else math.inf)
        self.log_dict(
            {
                "val/R_median": summary["median_per_iteration"]["R"][-1],
                "val/R_within_15deg": summary["success_per_iteration"]["R_within_15deg"][-1],
            }
        )
        self.log_dict({f"val/{m}": values[-1] for m, values in curves.items()}, prog_bar=True)
        self.log_dict({f"val/{m}_initial": values[0] for m, values in curves.items()})
        self.log_dict(
            {"val/latent_mse": latent_errors[-1], "val/latent_mse_initial": latent_errors[0]}
        )
        if not self.trainer.sanity_checking:
            append_json_line(
                self,
                "val_history.jsonl",
                {"epoch": self.current_epoch, "step": self.global_step, **summary},
            )
