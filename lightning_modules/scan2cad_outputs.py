"""The Scan2CAD benchmark's outputs of a ``test`` on real scans, as a Lightning callback (the
paper's supplement, "Details of Experiments with Real Data"; Tables 4 and 5).

Added to a test's trainer (``configs/finetune_scan2cad_*.yaml`` list it), it writes into
``summary/scan2cad/``: the benchmark's CSVs in scan coordinates for both ``center`` conventions
(``predictions_center/``, ``predictions_no_center/``) with their side file of scores
(``scores.csv``: ``id_scan,catid,id_cad,score``, one row per estimate, lower is better:
docs/confidence.md), the benchmark run on them (``table5.md`` in the paper's layout,
``table5.json``), the paired alignment accuracy of each estimate against its own object
(``paired_alignment.json``, the paper's setting), the shape accuracy (``shape_accuracy.json``:
:mod:`metrics.shape_accuracy`'s labelled stand-in for ELLIPSDF's), and the time per iteration per
object (``timing.json``). The estimation module's own test report (``test_errors.json``) is written
as on synthetic data.
"""

from __future__ import annotations

import time

import torch
from lightning.pytorch import Callback, LightningModule, Trainer

from estimation.multi_start import ScoredResult
from estimation.shape_inference import fuse_point_cloud, sample_surface
from geometry.transforms import transform_points
from lightning_modules.run_outputs import summary_dir, write_json
from lightning_modules.scan_objects import is_scan_objects
from metrics.alignment import AlignmentAccuracy
from metrics.scan2cad_benchmark import evaluate
from metrics.scan2cad_predictions import (
    AlignmentPrediction,
    raw_to_scan_from_canonical,
    write_prediction_csvs,
)
from metrics.scan2cad_tables import table5_markdown
from metrics.shape_accuracy import ShapeAccuracy
from reports.files import write_text_atomic

CONVENTIONS = {
    "with center": ("predictions_center", True),
    "no center": ("predictions_no_center", False),
}
"""Table 5's column → (the CSV folder, whether the CAD's ``center`` is applied)."""


class Scan2CADBenchmarkWriter(Callback):
    """Test on real scans: the Scan2CAD benchmark's files (module docstring).

    Args:
        shape_points: points per cloud of the shape accuracy (scan coordinates).
    """

    def __init__(self, shape_points: int = 5000):
        self.shape_points = shape_points
        self.alignment = AlignmentAccuracy()
        self.shape_accuracy = ShapeAccuracy()
        self.predictions: list[tuple[AlignmentPrediction, float]] = []  # with each estimate's score
        self.iteration_seconds: list[float] = []
        self._batch_started = 0.0

    def setup(self, trainer: Trainer, pl_module: LightningModule, stage: str) -> None:
        """Refuse data other than real scans for a test (it needs their scan frames and CADs)."""
        if stage == "test" and not is_scan_objects(trainer.datamodule):
            raise TypeError(
                "Scan2CADBenchmarkWriter needs a datamodule implementing "
                f"datamodules.contracts.ScanObjectsData; {type(trainer.datamodule).__name__} is "
                "not one"
            )

    def on_test_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        self.alignment.to(pl_module.device).reset()
        self.shape_accuracy.to(pl_module.device).reset()
        self.predictions, self.iteration_seconds = [], []

    def on_test_batch_start(self, trainer, pl_module, batch, batch_idx, dataloader_idx=0) -> None:
        self._batch_started = time.perf_counter()

    def on_test_batch_end(
        self,
        trainer: Trainer,
        pl_module: LightningModule,
        outputs: ScoredResult,
        batch: dict,
        batch_idx: int,
        dataloader_idx: int = 0,
    ) -> None:
        """Score the batch's final estimates (the test step's ``outputs``) against their objects,
        in scan coordinates, and keep them for the benchmark's CSVs."""
        self.iteration_seconds.append(
            (time.perf_counter() - self._batch_started)
            / (pl_module.schedule.iterations * len(batch["up"]))
        )
        final = outputs.result.estimates[-1]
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
            trainer,
            pl_module,
            batch,
            final,
            (rotation, translation),
            (target_rotation, target_translation),
        )
        for b in range(len(rotation)):
            raw_to_scan = raw_to_scan_from_canonical(
                rotation[b],
                final.s[b].double(),
                translation[b],
                batch["center"][b].double(),
                float(batch["scale_factor"][b]),
            )
            prediction = AlignmentPrediction(
                batch["id_scan"][b],
                batch["catid"][b],
                batch["id_cad"][b],
                raw_to_scan.cpu(),
                batch["center"][b].double().cpu(),
            )
            self.predictions.append((prediction, float(outputs.score[b])))

    def _update_shape_accuracy(self, trainer, pl_module, batch, final, estimated_pose, true_pose):
        """The estimated shape (DeepDDF's fused cloud at the final latent, placed by the final pose)
        against the CAD's surface placed by the true pose, both in scan coordinates (metres)."""
        data = trainer.datamodule
        clouds = fuse_point_cloud(
            pl_module.deepddf, final.z, pl_module.shape_evaluation.fusion_views_size
        )
        (rotation, translation), (target_rotation, target_translation) = estimated_pose, true_pose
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

    def on_test_epoch_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        predictions = self._gathered_predictions()
        alignment, shape = self.alignment.compute(), self.shape_accuracy.compute()
        if trainer.is_global_zero:
            self._write_benchmark(trainer, pl_module, predictions)
            seconds = sum(self.iteration_seconds) / max(len(self.iteration_seconds), 1)
            write_json(pl_module, "scan2cad/paired_alignment.json", _plain(alignment))
            write_json(
                pl_module,
                "scan2cad/shape_accuracy.json",
                {
                    **_plain(shape),
                    "definition": "metrics.shape_accuracy: F-score at 5 cm >= 0.5 in scan "
                    "coordinates (a stand-in: ELLIPSDF's definition was not found)",
                },
            )
            write_json(
                pl_module,
                "scan2cad/timing.json",
                {"seconds_per_iteration_per_object": seconds, "device": str(pl_module.device)},
            )
        pl_module.log_dict(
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

    def _write_benchmark(self, trainer, pl_module, scored: list[tuple[AlignmentPrediction, float]]):
        """The benchmark's CSVs for both conventions and the scores' side file, scored by the
        benchmark, as the paper's Table 5."""
        folder = summary_dir(pl_module) / "scan2cad"
        predictions = [prediction for prediction, _ in scored]
        lines = ["id_scan,catid,id_cad,score"] + [
            f"{p.id_scan},{p.catid},{p.id_cad},{score:.6g}" for p, score in scored
        ]
        write_text_atomic(folder / "scores.csv", "\n".join(lines) + "\n")
        annotations, appearances = trainer.datamodule.benchmark_files
        results = {}
        for label, (name, use_center) in CONVENTIONS.items():
            write_prediction_csvs(predictions, folder / name, use_center)
            results[label] = evaluate(
                annotations, appearances, folder / name, use_center=use_center
            )
        write_text_atomic(folder / "table5.md", table5_markdown(results))
        write_json(
            pl_module,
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
