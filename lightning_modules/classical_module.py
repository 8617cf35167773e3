"""Classical joint shape and pose optimisation through the frozen DeepDDF
(:mod:`estimation.classical`: Adam, the authors' baseline, or Levenberg–Marquardt), evaluated as
TransPoser is: the fallback and reference that the paper's speed claim (0.06 s per learned
iteration) is measured against.

- **The same evaluation.** :class:`ClassicalModule` is an estimation module, as TransPoser's is
  (:class:`~lightning_modules.estimation_module.EstimationModule`), whose estimator is
  :class:`estimation.estimators.ClassicalEstimator`: the same data
  (:class:`datamodules.contracts.TrajectoryData`), fixed initial estimates (``seed``, supplement
  B.4), view schedule (``iterations``, ``views_every``), per-iteration T, R (symmetry-aware) and S
  in ``summary/test_errors.json`` and ``summary/test_convergence.{md,png}``, and ``predict``
  estimates (:class:`~lightning_modules.estimate_writer.EstimateWriter`). ``test_errors.json``'s
  ``mode`` is ``classical_<method>`` and its ``network`` entry holds the
  :class:`~estimation.classical.ClassicalSettings`.
- **Timing.** ``summary/test_timing.json``: the wall-clock seconds of each iteration per trajectory
  (the batch's time over its trajectories; mean over this process's test batches, and the median of
  all), the method and the device. The first batch also pays one-time start-up costs (e.g.
  ``torch.func``'s first call).
- **No network.** Nothing is trained: it has no training or validation step, so ``cli.py`` refuses
  ``fit`` and ``validate`` (:mod:`app.subcommand_checks`), and no checkpoint is written. The
  frozen DeepDDF and its latent table (the mean latent starts every estimate) come from
  ``deepddf_checkpoint``: a DeepDDF checkpoint, or a TransPoser (or Scan2CAD) checkpoint, whose
  frozen DeepDDF is used.
"""

from __future__ import annotations

import statistics
from pathlib import Path

import torch

from estimation.classical import DEFAULT_SETTINGS, ClassicalSettings
from estimation.estimators import ClassicalEstimator
from estimation.multi_start import SINGLE_START, MultiStart
from lightning_modules.estimation_module import EstimationModule
from lightning_modules.frozen_deepddf import LATENT_TABLE_NAMES
from lightning_modules.run_outputs import write_json


class ClassicalModule(EstimationModule):
    """Test and predict with a classical optimiser through DeepDDF (module docstring).

    Args:
        deepddf_checkpoint: a trained :class:`DeepDDFModule` checkpoint of the category, or a
            TransPoser (or Scan2CAD) checkpoint: its frozen DeepDDF and latent table are used.
        settings: the method and its numbers (:class:`~estimation.classical.ClassicalSettings`).
        iterations, views_every: TransPoser's schedule (10 iterations, a view added every 2).
        init_translation_noise, init_scale_range, seed: TransPoser's fixed initial estimates (±0.3,
            [0.7, 1.3]).
        multi_start: the same H starts as TransPoser's
            (:class:`~estimation.multi_start.MultiStart`); all H run to the end and the best-scored
            is kept (``scored_after`` and ``kept`` do not apply).
        chamfer_points, fusion_views_size: shape evaluation (points on the true mesh; DeepDDF
            views).
        deepddf_network, num_latents, deepddf_data: the frozen DeepDDF's config, latent-table size
            and what its latents were trained on; filled in from ``deepddf_checkpoint``, leave
            unset.
    """

    def __init__(
        self,
        deepddf_checkpoint: str | None = None,
        settings: ClassicalSettings = DEFAULT_SETTINGS,
        iterations: int = 10,
        views_every: int = 2,
        init_translation_noise: float = 0.3,
        init_scale_range: tuple[float, float] = (0.7, 1.3),
        chamfer_points: int = 10000,
        fusion_views_size: int = 64,
        multi_start: MultiStart = SINGLE_START,
        seed: int = 0,
        deepddf_network: dict | None = None,
        num_latents: int | None = None,
        deepddf_data: dict | None = None,
    ):
        # a plain string
        deepddf_checkpoint = None if deepddf_checkpoint is None else str(deepddf_checkpoint)
        transposer_state = None
        if (
            deepddf_network is None
            and deepddf_checkpoint is not None
            and Path(deepddf_checkpoint).is_file()
        ):
            saved = torch.load(deepddf_checkpoint, map_location="cpu", weights_only=True, mmap=True)
            hyper = saved.get("hyper_parameters", {})
            if "deepddf_network" in hyper:  # a TransPoser checkpoint: it holds the frozen DeepDDF
                transposer_state = saved["state_dict"]
                deepddf_network, num_latents = hyper["deepddf_network"], hyper["num_latents"]
                deepddf_data = hyper.get("deepddf_data")
        parent = dict(
            deepddf_checkpoint=deepddf_checkpoint,
            iterations=iterations,
            views_every=views_every,
            init_translation_noise=init_translation_noise,
            init_scale_range=init_scale_range,
            chamfer_points=chamfer_points,
            fusion_views_size=fusion_views_size,
            multi_start=multi_start,
            seed=seed,
            deepddf_network=deepddf_network,
            num_latents=num_latents,
            deepddf_data=deepddf_data,
        )
        super().__init__(**parent)
        if self.multi_start.keep_up:
            raise ValueError(
                "multi_start.keep_up: the classical optimisers (estimation/classical.py) do not "
                "keep an up axis; set it false for them"
            )
        self.mode = f"classical_{settings.method}"
        self.settings = self.config = settings
        if transposer_state is not None:
            self.load_state_dict(
                {
                    name: value
                    for name, value in transposer_state.items()
                    if name.startswith("deepddf.") or name in LATENT_TABLE_NAMES
                }
            )
            self.deepddf_loaded = True
        self.iteration_seconds: list[list[float]] = []

    def estimator(self) -> ClassicalEstimator:
        """The classical optimiser (:class:`estimation.estimators.ClassicalEstimator`: every start
        runs to the end, the best-scored kept), recording its seconds per iteration per trajectory
        for ``test_timing.json``."""
        return ClassicalEstimator(
            self.settings, self.schedule, self.multi_start, self.iteration_seconds
        )

    def on_test_epoch_start(self) -> None:
        self.iteration_seconds = []

    def on_test_epoch_end(self) -> None:
        super().on_test_epoch_end()
        per_iteration = [
            statistics.fmean(values) for values in zip(*self.iteration_seconds, strict=True)
        ]
        every = [seconds for batch in self.iteration_seconds for seconds in batch]
        write_json(
            self,
            "test_timing.json",
            {
                "method": self.settings.method,
                "device": str(self.device),
                "batches": len(self.iteration_seconds),
                "seconds_per_iteration_per_trajectory": per_iteration,
                "seconds_per_iteration_per_trajectory_mean": statistics.fmean(every)
                if every
                else None,
                "seconds_per_iteration_per_trajectory_median": statistics.median(every)
                if every
                else None,
            },
        )
        self.iteration_seconds = []
