"""Writes what ``predict`` estimates: one JSON line per trajectory, beside the run.

``python cli.py predict --config configs/transposer_tiny.yaml --ckpt_path …`` runs TransPoser on the
datamodule's prediction trajectories; this callback (in the TransPoser configs) writes
``<output_dir>/estimates_rank<r>.jsonl`` (default ``output_dir``: ``<default_root_dir>/predictions``), each
line::

    {"key": …, "instance": i, "trajectory": j,
     "per_iteration": [{"translation": [x, y, z], "quaternion": [w, x, y, z], "scale": [sx, sy, sz]}, …],
     "latent": [… Z values, after the last iteration]}

``per_iteration`` has T + 1 entries, the first the initial estimate. Poses are ``T_world_obj`` in the
world frame of the trajectory (its first camera, OpenCV axes): ``x_world = R (s ⊙ x_obj) + t``, with
scalar-first quaternions (Scan2CAD's order).
"""

from __future__ import annotations

import json
from pathlib import Path

from lightning.pytorch import LightningModule, Trainer
from lightning.pytorch.callbacks import BasePredictionWriter

from geometry.rotations import matrix_to_quaternion


class EstimateWriter(BasePredictionWriter):
    """Appends each predict batch's estimates to ``estimates_rank<r>.jsonl`` (see the module docstring).

    Args:
        output_dir: the folder; None is ``<trainer.default_root_dir>/predictions``.
    """

    def __init__(self, output_dir: str | Path | None = None):
        super().__init__(write_interval="batch")
        self.output_dir = None if output_dir is None else Path(output_dir)

    def path(self, trainer: Trainer) -> Path:
        folder = self.output_dir or Path(trainer.default_root_dir) / "predictions"
        return folder / f"estimates_rank{trainer.global_rank}.jsonl"

    def on_predict_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        path = self.path(trainer)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("")  # one predict run per file

    def write_on_batch_end(self, trainer: Trainer, pl_module: LightningModule, prediction: dict, batch_indices,
                           batch, batch_idx: int, dataloader_idx: int = 0) -> None:
        quaternions = matrix_to_quaternion(prediction["rotation"].float())  # (B, T+1, 4)
        with self.path(trainer).open("a") as stream:
            for i, key in enumerate(prediction["key"]):
                steps = [{"translation": prediction["translation"][i, t].tolist(),
                          "quaternion": quaternions[i, t].tolist(), "scale": prediction["scale"][i, t].tolist()}
                         for t in range(quaternions.shape[1])]
                record = {"key": key, "instance": int(prediction["instance"][i]),
                          "trajectory": int(prediction["trajectory"][i]), "per_iteration": steps,
                          "latent": prediction["latent"][i].tolist()}
                stream.write(json.dumps(record) + "\n")
