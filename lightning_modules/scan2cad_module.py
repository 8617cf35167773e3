"""TransPoser fine-tuned and evaluated on Scan2CAD objects in ScanNet (the paper's supplement,
"Details of Experiments with Real Data"; Tables 4 and 5).

- **Start**: the network, the frozen DeepDDF and its latent table come from a TransPoser checkpoint
  trained on synthetic trajectories (``pretrained_checkpoint``); afterwards this module's own
  checkpoints hold them.
- **Targets**: the object's pose in the first camera's frame and, as its latent, DeepDDF fitted to
  its CAD (:mod:`estimation.cad_latents`, cached on disk under ``cad_latent_dir``).
- **Initial estimate** (B.4, real data): the median of the first frame's masked points, a random yaw
  about the floor normal, a bbox diagonal of 1 m (chair, display) or 2 m (cabinet, table), the
  DeepDDF training latents' mean (:class:`estimation.starts.ObservedStart`, set in ``setup`` for the
  data's category).
- **Training**: the synthetic run's loss weights and per-iteration updates, Adam at ``lr`` (1e-5
  chair and table, 5e-6 cabinet and display), the symmetry-aware rotation loss; no curriculum.
- **Test**: the synthetic test's per-iteration T, R, S (``test_errors.json``), and in
  ``summary/scan2cad/``: the benchmark's CSVs in scan coordinates for both ``center`` conventions
  (``predictions_center/``, ``predictions_no_center/``) with their side file of scores
  (``scores.csv``: ``id_scan,catid,id_cad,score``, one row per estimate, lower is better:
  docs/confidence.md), the benchmark run on them (``table5.md`` in the paper's layout,
  ``table5.json``), the paired alignment accuracy of each estimate against its own object (the
  paper's setting), the shape accuracy (``shape_accuracy.json``: :mod:`metrics.shape_accuracy`'s
  labelled stand-in for ELLIPSDF's), and the time per iteration per object.
"""

from __future__ import annotations

import time
from dataclasses import asdict
from pathlib import Path

import torch

from datamodules.contracts import ScanObjectsData, check_contract
from estimation.cad_latents import CadFitSettings, CadLatentCache
from estimation.initial_estimate import INITIAL_DIAGONAL_METRES
from estimation.multi_start import SINGLE_START, MultiStart
from estimation.shape_inference import fuse_point_cloud, sample_surface
from estimation.starts import ObservedStart
from estimation.transposer_losses import PAPER_WEIGHTS
from geometry.transforms import transform_points
from lightning_modules.run_outputs import summary_dir, write_json
from lightning_modules.transposer_module import TransPoserModule
from metrics.alignment import AlignmentAccuracy
from metrics.scan2cad_benchmark import evaluate
from metrics.scan2cad_predictions import (
    AlignmentPrediction,
    raw_to_scan_from_canonical,
    write_prediction_csvs,
)
from metrics.scan2cad_tables import table5_markdown
from metrics.shape_accuracy import ShapeAccuracy
from networks.transposer_config import TransPoserConfig
from reports.files import write_text_atomic

CONVENTIONS = {
    "with center": ("predictions_center", True),
    "no center": ("predictions_no_center", False),
}


class Scan2CADModule(TransPoserModule):
    """TransPoser on Scan2CAD objects (module docstring); the data implement
    :class:`datamodules.contracts.ScanObjectsData`
    (:class:`datamodules.scan2cad.Scan2CADDataModule`).

    Args:
        pretrained_checkpoint: the synthetic TransPoser checkpoint of the category to start from
            (read only when the network's sizes are not already given, i.e. to start a fine-tune).
        lr: Adam (1e-5 chair/table, 5e-6 cabinet/display).
        iterations, views_every: 10, a view every 2.
        lambda_p … lambda_z: the synthetic run's loss weights (10, 1, 1, 1, 1; λ_r 0.1 for tables).
        chamfer_points, fusion_views_size: shape evaluation (points on the CAD, DeepDDF views).
        cad_latent_dir, cad_fit_steps: the fitted CAD latents' cache folder and Adam steps per CAD.
        shape_points: points per cloud of the shape accuracy (scan coordinates).
        seed: seeds the fixed initial yaws of validation and test.
        multi_start: test and predict from H evenly spaced yaws per object, the best-scored kept
            (:class:`estimation.multi_start.MultiStart`; one start by default).
        network, mode, crop_size, deepddf_network, num_latents, deepddf_data: taken from
            ``pretrained_checkpoint`` and stored in this module's checkpoints; leave unset.
    """

    def __init__(
        self,
        pretrained_checkpoint: str | None = None,
        lr: float = 1e-5,
        iterations: int = 10,
        views_every: int = 2,
        lambda_p: float = PAPER_WEIGHTS.p,
        lambda_g: float = PAPER_WEIGHTS.g,
        lambda_r: float = PAPER_WEIGHTS.r,
        lambda_s: float = PAPER_WEIGHTS.s,
        lambda_z: float = PAPER_WEIGHTS.z,
        chamfer_points: int = 10000,
        fusion_views_size: int = 64,
        cad_latent_dir: str = "outputs/cad_latents",
        cad_fit_steps: int = 200,
        shape_points: int = 5000,
        seed: int = 0,
        max_nonfinite_steps: int = 10,
        multi_start: MultiStart = SINGLE_START,
        network: TransPoserConfig | None = None,
        mode: str | None = None,
        crop_size: int | None = None,
        deepddf_network: dict | None = None,
        num_latents: int | None = None,
        deepddf_data: dict | None = None,
    ):
        pretrained = None
        if deepddf_network is None or network is None:
            if pretrained_checkpoint is None or not Path(pretrained_checkpoint).is_file():
                raise FileNotFoundError(
                    f"model.init_args.pretrained_checkpoint {pretrained_checkpoint}: no such file. "
                    "Fine-tuning starts "
                    "from a TransPoser checkpoint trained on synthetic trajectories of the "
                    "category "
                    f"(python cli.py fit --config configs/transposer_<category>.yaml)"
                )
            # read directly: inside LightningCLI, load_from_checkpoint would take this config's
            # hyper-parameters
            pretrained = torch.load(pretrained_checkpoint, map_location="cpu", weights_only=True)
            saved = pretrained["hyper_parameters"]
            network, mode, crop_size = saved["network"], saved["mode"], saved["crop_size"]
            deepddf_network, num_latents, deepddf_data = (
                saved["deepddf_network"],
                saved["num_latents"],
                saved.get("deepddf_data"),
            )
        if isinstance(network, dict):
            network = TransPoserConfig(**network)
        parent = dict(
            deepddf_checkpoint=None,
            network=network,
            mode=mode,
            iterations=iterations,
            views_every=views_every,
            warmup_iterations=iterations,
            warmup_epochs=0,
            lr=lr,
            lambda_p=lambda_p,
            lambda_g=lambda_g,
            lambda_r=lambda_r,
            lambda_s=lambda_s,
            lambda_z=lambda_z,
            crop_size=crop_size,
            chamfer_points=chamfer_points,
            fusion_views_size=fusion_views_size,
            seed=seed,
            deepddf_network=deepddf_network,
            num_latents=num_latents,
            deepddf_data=deepddf_data,
            max_nonfinite_steps=max_nonfinite_steps,
            multi_start=multi_start if isinstance(multi_start, dict) else asdict(multi_start),
        )
        super().__init__(**parent)
        self.cad_latent_dir, self.cad_fit = cad_latent_dir, CadFitSettings(steps=cad_fit_steps)
        self.shape_points = shape_points
        if pretrained is not None:
            self.load_state_dict(pretrained["state_dict"])
            self.deepddf_loaded = True
        self.register_buffer(
            "cad_latents", torch.zeros(0, self.deepddf.config.latent_dim), persistent=False
        )
        self.alignment = AlignmentAccuracy()
        self.shape_accuracy = ShapeAccuracy()
        self.predictions: list[tuple[AlignmentPrediction, float]] = []  # with each estimate's score
        self.iteration_seconds: list[float] = []

    # ------------------------------------------------------------------------------------ set-up

    def setup(self, stage: str) -> None:
        """The data contract, DDP's check for fit, and the real-data start of the data's
        category."""
        self.check_strategy(stage)
        data = self.trainer.datamodule
        check_contract(data, ScanObjectsData, "Scan2CADModule")
        self.initialisation = ObservedStart(
            INITIAL_DIAGONAL_METRES[data.category], self.initialisation.seed
        )

    def _require_deepddf(self) -> None:
        """The frozen DeepDDF is part of the state from the start (pretrained or restored); then
        each CAD's latent is fitted to it, or read from the cache."""
        data = self.trainer.datamodule
        cache = CadLatentCache(self.cad_latent_dir, self.deepddf, self.cad_fit)
        mean = self.latent_table.mean(0)
        latents = [
            cache.latent(key, data.cad_mesh(row), mean) for row, key in enumerate(data.cad_keys)
        ]
        self.cad_latents = (
            torch.stack(latents).to(self.latent_table) if latents else self.cad_latents
        )
        self.print(f"CAD latents: {cache.fitted} fitted, {cache.reused} from {cache.folder}")

    def mixing_latents(self) -> torch.Tensor:
        raise NotImplementedError(
            "synthetic shapes (synthetic_shape_fraction) are a synthetic-data option"
        )

    # ------------------------------------------------------------------------------------ targets

    def target(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        latent = self.cad_latents[batch["cad_index"]]
        return {
            "translation": batch["translation"],
            "rotation": batch["rotation"],
            "scale": batch["scale"],
            "latent": latent,
            "symmetry": batch["symmetry"],
            "has_latent": torch.ones(len(latent), dtype=torch.bool, device=latent.device),
        }

    # ------------------------------------------------------------------------------------ test

    def test_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> None:
        started = time.perf_counter()
        scored = super().test_step(batch, batch_idx)
        self.iteration_seconds.append(
            (time.perf_counter() - started) / (self.schedule.iterations * len(batch["up"]))
        )
        final = scored.result.estimates[-1]
        world_to_scan = batch["world_to_scan"].double()
        rotation = world_to_scan[:, :3, :3] @ final.rotation().double()
        translation = transform_points(world_to_scan, final.p.double()[:, None])[:, 0]
        target_rotation = world_to_scan[:, :3, :3] @ batch["rotation"].double()
        target_translation = transform_points(
            world_to_scan, batch["translation"].double()[:, None]
        )[:, 0]
        self.alignment.update(
            {"translation": translation, "rotation": rotation, "scale": final.s.double()},
            {
                "translation": target_translation,
                "rotation": target_rotation,
                "scale": batch["scale"].double(),
            },
            list(batch["catid"]),
        )
        self._update_shape_accuracy(
            batch, final, rotation, translation, target_rotation, target_translation
        )
        for b in range(len(rotation)):
            raw_to_scan = raw_to_scan_from_canonical(
                rotation[b],
                final.s[b].double(),
                translation[b],
                batch["center"][b].double(),
                float(batch["scale_factor"][b]),
            )
            self.predictions.append(
                (
                    AlignmentPrediction(
                        batch["id_scan"][b],
                        batch["catid"][b],
                        batch["id_cad"][b],
                        raw_to_scan.cpu(),
                        batch["center"][b].double().cpu(),
                    ),
                    float(scored.score[b]),
                )
            )

    def _update_shape_accuracy(
        self, batch, final, rotation, translation, target_rotation, target_translation
    ):
        """The estimated shape (DeepDDF's fused cloud at the final latent, placed by the final pose)
        against the CAD's surface placed by the true pose, both in scan coordinates (metres)."""
        data = self.trainer.datamodule
        clouds = fuse_point_cloud(self.deepddf, final.z, self.shape_evaluation.fusion_views_size)
        estimated, truth = [], []
        for b, cloud in enumerate(clouds):
            points = cloud[torch.randperm(len(cloud))[: self.shape_points]] if len(cloud) else cloud
            estimated.append(
                (points.double() * final.s[b].double()) @ rotation[b].T + translation[b]
            )
            surface = sample_surface(
                data.test_mesh(int(batch["instance"][b])), self.shape_points, seed=b
            )
            surface = surface.to(rotation) * batch["scale"][b].double()
            truth.append(surface @ target_rotation[b].T + target_translation[b])
        self.shape_accuracy.update(estimated, truth, list(batch["catid"]))

    def on_test_epoch_end(self) -> None:
        super().on_test_epoch_end()
        predictions = self._gathered_predictions()
        alignment, shape = self.alignment.compute(), self.shape_accuracy.compute()
        if self.trainer.is_global_zero:
            self._write_benchmark(predictions)
            seconds = sum(self.iteration_seconds) / max(len(self.iteration_seconds), 1)
            write_json(self, "scan2cad/paired_alignment.json", _plain(alignment))
            write_json(
                self,
                "scan2cad/shape_accuracy.json",
                {
                    **_plain(shape),
                    "definition": "metrics.shape_accuracy: F-score at 5 cm >= 0.5 in scan "
                    "coordinates "
                    "(a stand-in: ELLIPSDF's definition was not found)",
                },
            )
            write_json(
                self,
                "scan2cad/timing.json",
                {"seconds_per_iteration_per_object": seconds, "device": str(self.device)},
            )
        self.log_dict(
            {
                "test/scan2cad_paired_accuracy": alignment["instance_average"],
                "test/shape_accuracy": shape["instance_average"],
            }
        )
        self.alignment.reset()
        self.shape_accuracy.reset()
        self.predictions, self.iteration_seconds = [], []

    def _gathered_predictions(self) -> list[tuple[AlignmentPrediction, float]]:
        """Every process's predictions with their scores (one list under DDP)."""
        if not torch.distributed.is_available() or not torch.distributed.is_initialized():
            return self.predictions
        gathered: list = [None] * torch.distributed.get_world_size()
        torch.distributed.all_gather_object(gathered, self.predictions)
        return [prediction for part in gathered for prediction in part]

    def _write_benchmark(self, scored: list[tuple[AlignmentPrediction, float]]) -> None:
        """The benchmark's CSVs for both conventions and the scores' side file, scored by the
        benchmark, as the paper's Table 5."""
        folder = summary_dir(self) / "scan2cad"
        predictions = [prediction for prediction, _ in scored]
        lines = ["id_scan,catid,id_cad,score"] + [
            f"{p.id_scan},{p.catid},{p.id_cad},{score:.6g}" for p, score in scored
        ]
        write_text_atomic(folder / "scores.csv", "\n".join(lines) + "\n")
        annotations, appearances = self.trainer.datamodule.benchmark_files
        results = {}
        for label, (name, use_center) in CONVENTIONS.items():
            write_prediction_csvs(predictions, folder / name, use_center)
            results[label] = evaluate(
                annotations, appearances, folder / name, use_center=use_center
            )
        (folder / "table5.md").write_text(table5_markdown(results))
        write_json(
            self,
            "scan2cad/table5.json",
            {label: result.to_dict() for label, result in results.items()},
        )


def _plain(values: dict) -> dict:
    """Tensors as floats / lists (NaN kept as None) for JSON."""

    def plain(value):
        if isinstance(value, torch.Tensor):
            value = value.tolist()
        if isinstance(value, list):
            return [plain(v) for v in value]
        return None if isinstance(value, float) and value != value else value

    return {name: plain(value) for name, value in values.items()}
