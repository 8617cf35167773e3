"""What every estimation module shares: a frozen DeepDDF and its latent table, the fixed initial
estimates, and the test and predict loops around an :class:`estimation.estimators.Estimator`.

A concrete module supplies its estimator (:meth:`EstimationModule.estimator`) and, for the test
report, its ``mode`` and ``config``; :class:`~lightning_modules.transposer_module.TransPoserModule`
adds the learned optimiser's training and validation,
:class:`~lightning_modules.classical_module.ClassicalModule` a classical optimiser.

- **The frozen DeepDDF** is read from ``deepddf_checkpoint`` when a module is first built and is
  part of the module's own checkpoint from then on (``deepddf_network``, ``num_latents`` and
  ``deepddf_data`` are filled in, so ``load_from_checkpoint`` rebuilds it from that checkpoint
  alone). Its latent table (``latent_table``, one row per DeepDDF training shape) gives the known
  shapes' true latents and the mean latent every estimate starts from.
- **Test** reports, per iteration t = 0 … T (0 = the initial estimate), the paper's metrics: T =
  translation MSE (×10⁻²), R = symmetry-aware Riemannian distance (×10⁻¹, radians), S = squared
  Chamfer distance of the estimated shape to the true mesh in the canonical frame (×10⁻³), with the
  error distributions, the scores and their calibration, the attention over views where the
  estimator has one, and for test instances with a true latent the S of that latent (the floor
  DeepDDF sets) (:class:`~lightning_modules.transposer_evaluation.TransPoserEvaluation`,
  ``summary/test_errors.json``). ``predict`` returns every trajectory's per-iteration estimates.
"""

from __future__ import annotations

import inspect
import types
from dataclasses import asdict
from pathlib import Path

import torch
from lightning.pytorch import LightningModule
from lightning.pytorch.core.mixins import HyperparametersMixin
from lightning.pytorch.utilities.parsing import collect_init_args

from datamodules.contracts import TrajectoryData, check_contract
from estimation.estimators import Estimator, Schedule
from estimation.loop import Views
from estimation.multi_start import SINGLE_START, MultiStart, ScoredResult
from estimation.observation_checks import LazySampleLabels, check_observations
from estimation.pose_refinement import NO_REFINEMENT, PoseRefinement
from estimation.shape_inference import fused_shape_errors, sample_surface
from estimation.starts import ObservedStart, SyntheticStart
from lightning_modules.frozen_deepddf import (
    check_latent_table,
    frozen_deepddf,
    load_frozen_deepddf,
    renamed_latent_table,
)
from lightning_modules.scan_objects import fitted_cad_latents, is_scan_objects, observed_start
from lightning_modules.transposer_evaluation import TransPoserEvaluation
from lightning_modules.transposer_reports import write_test_reports
from lightning_modules.transposer_settings import ShapeEvaluation
from networks.deepddf_config import DeepDDFConfig
from networks.estimate import Estimate


def record_own_arguments(module: LightningModule, frame: types.FrameType) -> None:
    """Make ``module.hparams`` the constructor arguments of the class being built, not its parents'.

    ``save_hyperparameters`` records LightningCLI's config of the class (with its class path) or,
    outside the CLI, the arguments of every ``__init__`` in the chain that starts at ``frame``.
    Kept: the outermost one's (the class itself: what its checkpoint hands back to its constructor),
    and where the config left one of them unset, the value the class's ``__init__`` gave it before
    calling its parent's (e.g. what a fine-tune reads from its pretrained checkpoint)."""
    module.save_hyperparameters(frame=frame)
    own = collect_init_args(frame, [], classes=(HyperparametersMixin,))[-1]
    for name in [name for name in module.hparams if name not in own and not name.startswith("_")]:
        del module.hparams[name]  # a parent's argument the class does not take
    module.hparams.update(
        {
            name: value
            for name, value in own.items()
            if module.hparams.get(name) is None and value is not None
        }
    )


class EstimationModule(LightningModule):
    """Test and predict with an estimator through a frozen DeepDDF (module docstring). Subclasses
    implement :meth:`estimator` and set ``mode`` (a name for the reports) and ``config`` (a
    dataclass of their settings).

    Args:
        deepddf_checkpoint: a trained :class:`DeepDDFModule` checkpoint of the category; read only
            when ``deepddf_network`` is unset.
        iterations, views_every: the estimator's schedule (10 iterations, a view added every 2).
        init_translation_noise, init_scale_range: initial estimates (±0.3, [0.7, 1.3]).
        init_rotation, init_rotation_max_deg: how the initial rotation is drawn
            (:data:`estimation.initial_estimate.INIT_ROTATIONS`: ``haar``, ``axis_angle`` up to the
            maximum, ``yaw``).
        chamfer_points, fusion_views_size: shape evaluation (points on the true mesh; DeepDDF
            views).
        multi_start: test and predict from H starts per trajectory, the best-scored kept
            (:class:`estimation.multi_start.MultiStart`; 1 start by default).
        refinement: the pose refinement after the last iteration, test and predict only
            (:class:`estimation.pose_refinement.PoseRefinement`; off by default).
        seed: seeds the fixed initial estimates of validation and test.
        deepddf_network, num_latents, deepddf_data: the frozen DeepDDF's config, latent-table size
            and what its latents were trained on (category, count, hash of the shapes' keys); filled
            in from ``deepddf_checkpoint``, leave unset.
    """

    mode: str
    config: object

    def __init__(
        self,
        deepddf_checkpoint: str | Path | None = None,
        iterations: int = 10,
        views_every: int = 2,
        init_translation_noise: float = 0.3,
        init_scale_range: tuple[float, float] = (0.7, 1.3),
        init_rotation: str = "haar",
        init_rotation_max_deg: float = 90.0,
        chamfer_points: int = 10000,
        fusion_views_size: int = 64,
        multi_start: MultiStart = SINGLE_START,
        refinement: PoseRefinement = NO_REFINEMENT,
        seed: int = 0,
        deepddf_network: DeepDDFConfig | None = None,
        num_latents: int | None = None,
        deepddf_data: dict | None = None,
    ):
        super().__init__()
        # a subclass turns paths into strings before calling
        record_own_arguments(self, inspect.currentframe())
        # else the weights come from a checkpoint (or at start)
        self.deepddf_loaded = deepddf_network is None
        deepddf, latents, identity = frozen_deepddf(
            deepddf_checkpoint, deepddf_network, num_latents
        )
        # plain values: jsonargparse writes them into config.yaml from the checkpoint
        if deepddf_network is None:
            self.hparams.deepddf_network, self.hparams.num_latents = (
                asdict(deepddf.config),
                len(latents),
            )
            self.hparams.deepddf_data = deepddf_data = identity
        self.deepddf = deepddf.requires_grad_(False).eval()
        # DeepDDF's (N, Z) latents, one row per training shape
        self.register_buffer("latent_table", latents)
        self.register_load_state_dict_pre_hook(renamed_latent_table)
        # real scans: each CAD's latent fitted to this DeepDDF (lightning_modules/scan_objects.py)
        self.register_buffer(
            "cad_latents", latents.new_zeros(0, latents.shape[-1]), persistent=False
        )
        self.deepddf_checkpoint, self.deepddf_data = deepddf_checkpoint, deepddf_data
        self.multi_start = (
            MultiStart(**multi_start) if isinstance(multi_start, dict) else multi_start
        )
        self.refinement = (
            PoseRefinement(**refinement) if isinstance(refinement, dict) else refinement
        )
        # plain dicts, as config.yaml and the CLI write them
        for name in (
            "multi_start",
            "refinement",
        ):
            if name in self.hparams:  # where the class has the argument
                self.hparams[name] = asdict(getattr(self, name))
        self.schedule = Schedule(iterations, views_every)
        self.initialisation: SyntheticStart | ObservedStart = SyntheticStart(
            init_translation_noise, init_scale_range, init_rotation, init_rotation_max_deg, seed
        )
        self.shape_evaluation = ShapeEvaluation(chamfer_points, fusion_views_size)
        self.evaluation = TransPoserEvaluation(
            iterations, views_every, int(self.refinement.enabled)
        )

    def estimator(self) -> Estimator:
        """What test and predict run (:mod:`estimation.estimators`), built on each call."""
        raise NotImplementedError(f"{type(self).__name__} must say how it estimates (estimator())")

    # ------------------------------------------------------------------------------------ set-up

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        self.deepddf_loaded = True  # the state_dict holds the frozen DeepDDF and its latents

    def setup(self, stage: str) -> None:
        """Check the data contract. Synthetic trajectories: the data's latent indices must point
        into this DeepDDF's latent table (one row per DeepDDF training instance: a DeepDDF trained
        on other instances would give wrong or out-of-range targets). Real scans
        (:mod:`lightning_modules.scan_objects`): the start becomes the observed one."""
        data = self.trainer.datamodule
        if is_scan_objects(data):  # it implements ScanObjectsData
            self.initialisation = observed_start(data, self.initialisation.seed)
            return
        check_contract(data, TrajectoryData, type(self).__name__)
        check_latent_table(data, self.latent_table, self.deepddf_data, self.deepddf_checkpoint)

    def _require_deepddf(self) -> None:
        """Before a run: without a checkpoint to restore from, the frozen DeepDDF comes from
        ``deepddf_checkpoint`` (only a config that was copied from a checkpoint's hyper-parameters
        gets here). On real scans each CAD's latent is then fitted to it, or read from the
        cache."""
        if not self.deepddf_loaded:
            deepddf, latents, _ = load_frozen_deepddf(
                self.deepddf_checkpoint, self.deepddf.config, len(self.latent_table)
            )
            self.deepddf.load_state_dict(deepddf.state_dict())
            self.latent_table.copy_(latents)
            self.deepddf_loaded = True
        data = self.trainer.datamodule
        if is_scan_objects(data):
            self.cad_latents, message = fitted_cad_latents(
                self.deepddf, data, self.latent_table.mean(0)
            )
            self.print(message)

    def on_test_start(self) -> None:
        self._require_deepddf()

    on_predict_start = on_test_start

    def views(self, batch: dict[str, torch.Tensor], stage: str | None = None) -> Views:
        """The batch's observations, checked where they enter (:mod:`estimation.observation_checks`:
        bad depth in a mask cleaned and counted, bad cameras or empty masks refused, naming sample,
        view and field); with ``stage`` the counts are logged as ``<stage>/inputs/*``."""
        valid = batch.get(
            "view_valid",
            torch.ones(batch["depth"].shape[:2], dtype=torch.bool, device=batch["depth"].device),
        )
        views, report = check_observations(
            Views(batch["depth"], batch["mask"], batch["intrinsics"], batch["cam_to_world"], valid),
            LazySampleLabels(batch),
        )
        if stage is not None and self._trainer is not None:  # benchmarks call it without a trainer
            self.log_dict(
                {f"{stage}/inputs/{k}": float(v) for k, v in report.as_dict().items()},
                batch_size=len(batch["depth"]),
                reduce_fx="sum",
                sync_dist=stage != "train",
            )
        return views

    def target(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """The batch's true pose, symmetry and latent: the latent-table row of a synthetic
        trajectory's shape (``has_latent`` False where it has none), a scanned object's CAD latent
        (``cad_index`` rows of ``cad_latents``, fitted in :meth:`_require_deepddf`)."""
        if "cad_index" in batch:
            latent = self.cad_latents[batch["cad_index"]]
            has_latent = torch.ones(len(latent), dtype=torch.bool, device=latent.device)
        else:
            index = batch["latent_index"]
            latent, has_latent = self.latent_table[index.clamp_min(0)], index >= 0
        return {
            "translation": batch["translation"],
            "rotation": batch["rotation"],
            "scale": batch["scale"],
            "latent": latent,
            "symmetry": batch["symmetry"],
            "has_latent": has_latent,
        }

    def initial_estimate(
        self,
        batch: dict[str, torch.Tensor],
        fixed: bool,
        rotation_mode: str | None = None,
        rotation_max_deg: float | None = None,
        starts: int = 1,
    ) -> Estimate:
        """The batch's initial estimates from this module's start (``initialisation``,
        :mod:`estimation.starts`), ``starts`` per trajectory (trajectory-major rows), the rotation
        drawn by ``rotation_mode`` and ``rotation_max_deg`` (None: the start's own); ``fixed`` seeds
        them by (seed, instance, trajectory)."""
        return self.initialisation(
            batch, self.latent_table.mean(0), fixed, starts, rotation_mode, rotation_max_deg
        )

    def scored_run(self, batch: dict[str, torch.Tensor], views: Views) -> ScoredResult:
        """Test and predict: :meth:`estimator` from ``multi_start.starts`` fixed starts per
        trajectory, the best-scored kept, with each estimate's score."""
        initial = self.initial_estimate(batch, fixed=True, starts=self.multi_start.starts)
        return self.estimator().estimate(self.deepddf, views, initial)

    # ------------------------------------------------------------------------------------ test and
    # predict

    def shape_error(self, latent: torch.Tensor, truth: list[torch.Tensor]) -> torch.Tensor:
        """(B,) S of each (B, Z) latent against ``truth``
        (:func:`estimation.shape_inference.fused_shape_errors`)."""
        return fused_shape_errors(
            self.deepddf, latent, truth, self.shape_evaluation.fusion_views_size
        )

    def test_step(self, batch: dict[str, torch.Tensor], batch_idx: int):
        """Per-iteration T, R, S of the batch (and attention) and the final estimates' scores;
        returns the scored result (:meth:`scored_run`) for subclasses."""
        views = self.views(batch, "test")
        scored = self.scored_run(batch, views)
        result = scored.result
        data = self.trainer.datamodule
        truth = [
            sample_surface(
                data.test_mesh(int(i)), self.shape_evaluation.chamfer_points, seed=int(i)
            )
            for i in batch["instance"]
        ]
        # one fusion per latent: an unchanged latent (e.g. the pose refinement's) reuses its S
        shape_errors = []
        for t, estimate in enumerate(result.estimates):
            unchanged = t > 0 and torch.equal(estimate.z, result.estimates[t - 1].z)
            shape_errors.append(
                shape_errors[-1] if unchanged else self.shape_error(estimate.z, truth)
            )
        target = self.target(batch)
        floor = self.shape_error(target["latent"], truth) if target["has_latent"].any() else None
        self.evaluation.update_test(
            result.estimates, shape_errors, batch, target, floor, scored.score
        )
        self.evaluation.update_attention(result.attention, views.valid, batch["depth"])
        return scored

    def on_test_epoch_end(self) -> None:
        example, summary = self.evaluation.attention_example, self.evaluation.test_summary()
        self.evaluation.attention_example = None
        curves = summary["per_iteration"]
        self.log_dict({f"test/{m}": values[-1] for m, values in curves.items()})
        self.log_dict({f"test/{m}_initial": values[0] for m, values in curves.items()})
        start = {
            **self.initialisation.description(),
            "multi_start": asdict(self.multi_start),
            "refinement": asdict(self.refinement),
        }
        write_test_reports(
            self,
            {
                "category": self.trainer.datamodule.category,
                "mode": self.mode,
                "network": asdict(self.config),
                "start": start,
                **summary,
            },
            example,
        )

    def predict_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> dict:
        """The estimates of a batch of trajectories from the fixed initial estimates: ``key`` (B
        strings), ``instance``, ``trajectory`` (B,); per iteration t = 0 … T (0 = the initial
        estimate) ``translation`` (B, T+1, 3), ``rotation`` (B, T+1, 3, 3) and ``scale`` (B, T+1, 3)
        of ``T_world_obj`` (world = the first camera); ``latent`` (B, Z) after the last iteration;
        the final estimate's ``score`` (B,) and the ``start`` (B,) it came from
        (:meth:`scored_run`). :class:`~lightning_modules.estimate_writer.EstimateWriter` writes
        them."""
        scored = self.scored_run(batch, self.views(batch))
        estimates = scored.result.estimates
        return {
            "key": batch["key"],
            "instance": batch["instance"],
            "trajectory": batch["trajectory"],
            "score": scored.score,
            "start": scored.start,
            "translation": torch.stack([e.p for e in estimates], dim=1),
            "rotation": torch.stack([e.rotation() for e in estimates], dim=1),
            "scale": torch.stack([e.s for e in estimates], dim=1),
            "latent": estimates[-1].z,
        }
