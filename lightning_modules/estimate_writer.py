"""Writes what ``predict`` estimates: one JSON line per trajectory, beside the run.

``python cli.py predict --config configs/transposer_tiny.yaml --ckpt_path …`` runs TransPoser on the
datamodule's prediction trajectories; this callback (in the TransPoser configs) writes
``<output_dir>/estimates_rank<r>.jsonl`` (default ``output_dir``:
``<default_root_dir>/predictions``), each line::

    {"key": …, "instance": i, "trajectory": j,
     "per_iteration": [{"translation": [x, y, z], "quaternion": [w, x, y, z],
                        "scale": [sx, sy, sz]}, …],
     "latent": [… Z values, after the last iteration], "score": s, "start": h}

``per_iteration`` has T + 1 entries, the first the initial estimate. ``score`` is how well DeepDDF's
rendering at the final estimate explains the observed views (:mod:`estimation.estimate_score`: 0
best, 1 worst; a confidence signal, docs/confidence.md) and ``start`` the multi-start hypothesis it
came from (0 with one start). Poses are ``T_world_obj`` in the
world frame of the trajectory (its first camera, OpenCV axes): ``x_world = R (s ⊙ x_obj) + t``, with
scalar-first quaternions (Scan2CAD's order).

The lines go to ``estimates_rank<r>.jsonl.partial`` while ``predict`` runs; the file is renamed to
``estimates_rank<r>.jsonl`` when ``predict`` ends. So ``estimates_rank<r>.jsonl`` is always one
complete run's output (a previous run's stays until the next run completes), and a run that was
killed or failed leaves what it had written in ``estimates_rank<r>.jsonl.partial`` (replaced by the
next run's).
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path

from lightning.pytorch import LightningModule, Trainer
from lightning.pytorch.callbacks import BasePredictionWriter

from geometry.rotations import matrix_to_quaternion

logger = logging.getLogger(__name__)
PARTIAL_SUFFIX = ".partial"


class EstimateWriter(BasePredictionWriter):
    """Appends each predict batch's estimates to ``estimates_rank<r>.jsonl.partial``, renamed to
    ``estimates_rank<r>.jsonl`` at the end of ``predict`` (see the module docstring).

    Args:
        output_dir: the folder; None is ``<trainer.default_root_dir>/predictions``.
    """

    def __init__(self, output_dir: str | Path | None = None):
        super().__init__(write_interval="batch")
        self.output_dir = None if output_dir is None else Path(output_dir)

    def path(self, trainer: Trainer) -> Path:
        """The complete output: ``<folder>/estimates_rank<r>.jsonl``."""
        folder = self.output_dir or Path(trainer.default_root_dir) / "predictions"
        return folder / f"estimates_rank{trainer.global_rank}.jsonl"

    def partial_path(self, trainer: Trainer) -> Path:
        """Where a running ``predict`` writes: ``estimates_rank<r>.jsonl.partial``."""
        path = self.path(trainer)
        return path.with_name(path.name + PARTIAL_SUFFIX)

    def on_predict_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        partial = self.partial_path(trainer)
        partial.parent.mkdir(parents=True, exist_ok=True)
        # one predict run per file; the complete file of an earlier run stays
        partial.write_text("")

    def on_predict_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        partial = self.partial_path(trainer)
        with partial.open("rb") as stream:
            os.fsync(stream.fileno())
        os.replace(partial, self.path(trainer))

    def on_exception(
        self, trainer: Trainer, pl_module: LightningModule, exception: BaseException
    ) -> None:
        partial = self.partial_path(trainer)
        if trainer.predicting and partial.is_file():
            logger.warning(
                "predict stopped (%s): its estimates so far are in %s; %s is unchanged",
                type(exception).__name__,
                partial,
                self.path(trainer),
            )

    def write_on_batch_end(
        self,
        trainer: Trainer,
        pl_module: LightningModule,
        prediction: dict,
        batch_indices,
        batch,
        batch_idx: int,
        dataloader_idx: int = 0,
    ) -> None:
        quaternions = matrix_to_quaternion(prediction["rotation"].float())  # (B, T+1, 4)
        with self.partial_path(trainer).open("a") as stream:
            for i, key in enumerate(prediction["key"]):
                steps = [
                    {
                        "translation": prediction["translation"][i, t].tolist(),
                        "quaternion": quaternions[i, t].tolist(),
                        "scale": prediction["scale"][i, t].tolist(),
                    }
                    for t in range(quaternions.shape[1])
                ]
                record = {
                    "key": key,
                    "instance": int(prediction["instance"][i]),
                    "trajectory": int(prediction["trajectory"][i]),
                    "per_iteration": steps,
                    "latent": prediction["latent"][i].tolist(),
                    "score": float(prediction["score"][i]),
                    "start": int(prediction["start"][i]),
                }
                stream.write(json.dumps(record) + "\n")
