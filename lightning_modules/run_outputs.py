"""What a run shows a person: images and plots to the logger (wandb) and plain files beside the
checkpoints.

Every image and plot is written as a PNG under ``<run folder>/summary/`` whatever the logger, and
also sent to Weights & Biases when the run logs there (offline by default: ``wandb sync`` uploads
later).

Every file here is written whole or not at all (:func:`reports.files.atomic_file`), so a run killed
while writing leaves the previous complete file; :func:`append_json_line` rewrites the history the
same way instead of appending in place.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from lightning.pytorch import LightningModule
from lightning.pytorch.loggers import CSVLogger, TensorBoardLogger, WandbLogger

from estimation.shape_inference import write_ply
from reports.files import atomic_file, write_text_atomic, written_figure


def write_ply_atomic(points: torch.Tensor, path: str | Path) -> Path:
    """:func:`estimation.shape_inference.write_ply`, whole or not at all (:func:`atomic_file`)."""
    with atomic_file(path) as temporary:
        write_ply(points, temporary)
    return Path(path)


def summary_folder(trainer) -> Path:
    """``<log dir>/summary`` of ``trainer`` (not created): see :func:`summary_dir`."""
    folder = None
    if trainer.loggers:
        logger = trainer.loggers[0]
        folder = (
            logger.log_dir
            if isinstance(logger, (TensorBoardLogger, CSVLogger))
            else logger.save_dir
        )
    return Path(folder or trainer.default_root_dir) / "summary"


def summary_dir(module: LightningModule) -> Path:
    """``<log dir>/summary``, created on first use: the first logger's folder (``log_dir`` of
    TensorBoard/CSV loggers, ``save_dir`` of others) or ``trainer.default_root_dir`` without a
    logger.

    The folder is found without ``trainer.log_dir``, which is a broadcast that every process must
    join: the writers here run on rank 0 only, and a collective reached by one rank hangs a
    multi-process run.
    """
    folder = summary_folder(module.trainer)
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def log_images(
    module: LightningModule, key: str, images: list[np.ndarray], captions: list[str]
) -> list[Path]:
    """Save (H, W, 3) float images in [0, 1] as PNGs named ``<key>_<i>.png`` and log them to
    wandb."""
    import matplotlib.pyplot as plt

    if not module.trainer.is_global_zero:
        return []
    folder = summary_dir(module)
    paths = []
    for index, image in enumerate(images):
        path = folder / f"{key.replace('/', '_')}_{index}.png"
        with atomic_file(path) as temporary:
            plt.imsave(temporary, np.clip(image, 0.0, 1.0), format="png")
        paths.append(path)
    if isinstance(module.logger, WandbLogger):
        module.logger.log_image(
            key=key, images=[str(p) for p in paths], caption=captions, step=module.global_step
        )
    return paths


def log_latent_pca(
    module: LightningModule, latents: torch.Tensor, key: str = "latent_pca"
) -> Path | None:
    """The latent codes' 2-D PCA scatter (the paper's Fig. 5), as a PNG and to wandb. latents: (N,
    Z)."""
    if not module.trainer.is_global_zero or latents.shape[0] < 3:
        return None
    centred = latents.detach().float().cpu() - latents.detach().float().cpu().mean(0)
    _, singular, basis = torch.linalg.svd(centred, full_matrices=False)
    coordinates = centred @ basis[:2].T
    explained = (singular[:2] ** 2 / (singular**2).sum()).tolist()
    path = summary_dir(module) / f"{key}.png"
    with written_figure(path, figsize=(4, 4)) as figure:
        axis = figure.subplots()
        axis.scatter(coordinates[:, 0], coordinates[:, 1], s=12)
        for index, (x, y) in enumerate(coordinates.tolist()):
            axis.annotate(str(index), (x, y), fontsize=6)
        axis.set_xlabel(f"PC 1 ({explained[0]:.0%})")
        axis.set_ylabel(f"PC 2 ({explained[1]:.0%})")
        axis.set_title(f"latent codes, epoch {module.current_epoch}")
        figure.tight_layout()
    return log_figure(module, path, key)


def log_figure(module: LightningModule, path: Path, key: str) -> Path:
    """Log the written figure at ``path`` to wandb as ``key`` (when the module logs to wandb);
    returns ``path``."""
    if isinstance(module.logger, WandbLogger):
        module.logger.log_image(key=key, images=[str(path)], step=module.global_step)
    return path


def write_json(module: LightningModule, name: str, content: dict) -> Path | None:
    """Write ``content`` to ``summary/<name>`` (rank 0 only), whole or not at all."""
    if not module.trainer.is_global_zero:
        return None
    return write_text_atomic(summary_dir(module) / name, json.dumps(content, indent=2))


def append_json_line(module: LightningModule, name: str, record: dict) -> Path | None:
    """Append ``record`` as one JSON line to ``summary/<name>`` (rank 0 only): a run's history as a
    file.

    The file is rewritten with the new line and renamed into place (a history holds one short line
    per validation), so an interrupted append leaves the previous lines, never a torn last line. A
    new fit starts a new history and a resumed one continues its own: ``cli.py`` sees to both (a run
    folder holds one run, docs/reliability.md)."""
    if not module.trainer.is_global_zero:
        return None
    path = summary_dir(module) / name
    previous = path.read_text() if path.is_file() else ""
    if previous and not previous.endswith("\n"):
        previous += "\n"
    return write_text_atomic(path, previous + json.dumps(record) + "\n")
