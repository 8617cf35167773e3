"""TransPoser's synthetic data (supplement B.4): trajectories of 5 rendered depth views per
instance.

- **train**: one fresh trajectory per TransPoser-training instance per epoch
  (:class:`~datamodules.trajectory_dataset.EpochTrajectorySampler` carries the epoch to the
  workers).
- **val**: 8 fixed, seeded trajectories per TransPoser-validation instance.
- **test**: 16 fixed, seeded trajectories per DeepDDF *test* instance; their shape error is the
  Chamfer distance to the true mesh (:meth:`TrajectoryDataModule.test_mesh` of
  ``item["instance"]``).

Splits (B.4): TransPoser needs ground-truth DeepDDF latents, which exist only for DeepDDF's
*training* instances, so its training and validation instances are both drawn from DeepDDF's
training split — ``ProceduralSource(category, num_procedural, seed, split="train")`` (or the
ShapeNet equivalent), exactly the source :class:`~datamodules.deepddf_views.DeepDDFDataModule`
trains on. Each of those goes to TransPoser-train or -val by ``shapes.splits.split_of(key, (1 −
val_fraction, val_fraction, 0), salt="transposer")``: by key only, so the split is stable when the
dataset grows. ``val_fraction`` defaults to 0.5: the paper's splits are 100/100 (cabinet, display),
512/785 (chair) and 1536/1216 (table) training/validation instances, roughly half each. Every item's
``instance`` is its index in DeepDDF's training source, which *is* the DeepDDF checkpoint's latent
index (``latent_index``; -1 for test items, whose ``instance`` indexes DeepDDF's test source). Use
the same ``category``, ``num_procedural``, ``seed`` and ``shapenet_root`` as the DeepDDF run whose
latents are used.

Rendering happens in the workers (``spawn``, persistent), as in :mod:`datamodules.deepddf_views`.
"""

from __future__ import annotations

import logging
from functools import cached_property
from pathlib import Path
from typing import Literal

from lightning.pytorch import LightningDataModule
from torch.utils.data import DataLoader

from datamodules.deepddf_views import check_counts, data_source, empty_test_split
from datamodules.loaders import rendering_loader
from datamodules.trajectory_dataset import EpochTrajectorySampler, TrajectoryDataset
from datamodules.trajectory_sampler import CameraPath, sample_camera_path
from shapes.furniture import SYNSET_IDS, check_category
from shapes.scan2cad_symmetries import load_symmetry_labels
from shapes.sources import ProceduralSource, ShapeNetSource
from shapes.splits import split_of

__all__ = [
    "CameraPath",
    "EpochTrajectorySampler",
    "TrajectoryDataModule",
    "TrajectoryDataset",
    "sample_camera_path",
    "transposer_split",
]

logger = logging.getLogger(__name__)
SPLIT_SALT = "transposer"


def transposer_split(keys, val_fraction: float = 0.5) -> tuple[list[int], list[int]]:
    """Positions of DeepDDF-training ``keys`` that go to TransPoser's (train, val), in their
    order."""
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction must lie in [0, 1), got {val_fraction}")
    fractions = (1.0 - val_fraction, val_fraction, 0.0)
    splits = [split_of(key, fractions, salt=SPLIT_SALT) for key in keys]
    return (
        [i for i, s in enumerate(splits) if s == "train"],
        [i for i, s in enumerate(splits) if s == "val"],
    )


class TrajectoryDataModule(LightningDataModule):
    """Synthetic trajectories of one category for TransPoser (supplement B.4).

    Args:
        category: ``chair``, ``table``, ``cabinet`` or ``display``.
        shapenet_root: a ShapeNetCore v2 folder (``source="shapenet"``).
        source: ``"shapenet"`` or ``"procedural"`` (the embedded generator); None: ShapeNet when
            ``shapenet_root`` is given, else procedural
            (:func:`datamodules.deepddf_views.data_source`).
        num_procedural: procedural instances generated before DeepDDF's train/val/test split (the
            same value as the DeepDDF run). seed: dataset seed (the same as DeepDDF's) and
            trajectory seed.
        image_size: 128. fov_degrees: 50 (horizontal). views_per_trajectory: 5 (B.4).
        val_trajectories_per_instance: 8. test_trajectories_per_instance: 16 (B.4).
        val_fraction: share of DeepDDF's training instances used for TransPoser validation.
        scale_range: ground-truth per-axis scale factors U[0.8, 1.2] (B.4).
        batch_size: trajectories per batch (the paper gives none). num_workers: rendering workers
            (spawned).
        scan2cad_annotations: Scan2CAD's ``full_annotations.json`` for the symmetry labels of
            ShapeNet models (the symmetry-aware loss and rotation error); models it does not align
            are taken as ``__SYM_NONE``, as is every model without it (a warning says so).
            Procedural shapes carry their own labels.
        test_instances: ``"test"`` (the paper's: DeepDDF's test instances, unseen by both networks)
            or ``"val"``: TransPoser's validation instances, DeepDDF training shapes unseen by
            TransPoser, whose true latents exist — their shape error measures TransPoser's latent
            updates without DeepDDF's generalisation to new shapes; or ``"train"``: TransPoser's own
            training instances (fixed trajectories), to tell a latent that is not learned from one
            that does not generalise.
    """

    def __init__(
        self,
        category: str = "chair",
        shapenet_root: Path | None = None,
        num_procedural: int = 1000,
        seed: int = 0,
        image_size: int = 128,
        fov_degrees: float = 50.0,
        views_per_trajectory: int = 5,
        val_trajectories_per_instance: int = 8,
        test_trajectories_per_instance: int = 16,
        val_fraction: float = 0.5,
        scale_range: tuple[float, float] = (0.8, 1.2),
        batch_size: int = 16,
        num_workers: int = 0,
        scan2cad_annotations: Path | None = None,
        test_instances: str = "test",
        source: Literal["shapenet", "procedural"] | None = None,
    ):
        super().__init__()
        check_category(category)
        self.source = data_source(source, shapenet_root)
        check_counts(
            1,
            num_procedural=num_procedural,
            image_size=image_size,
            views_per_trajectory=views_per_trajectory,
            test_trajectories_per_instance=test_trajectories_per_instance,
            batch_size=batch_size,
        )
        check_counts(
            0, val_trajectories_per_instance=val_trajectories_per_instance, num_workers=num_workers
        )
        if not 0.0 <= val_fraction < 1.0:
            raise ValueError(f"val_fraction must lie in [0, 1), got {val_fraction}")
        if test_instances not in ("test", "val", "train"):
            raise ValueError(
                f"test_instances must be 'test', 'val' or 'train', got {test_instances!r}"
            )
        self.save_hyperparameters()
        self.train_set = self.val_set = self.test_set = None
        self._symmetries: dict[str, str] | None = None

    def _source(self, split: str):
        h = self.hparams
        if self.source == "procedural":
            return ProceduralSource(h.category, h.num_procedural, seed=h.seed, split=split)
        return ShapeNetSource(
            h.shapenet_root, SYNSET_IDS[h.category], split=split, symmetries=self._symmetry_labels()
        )

    def _symmetry_labels(self) -> dict[str, str]:
        """``{model_id: Scan2CAD label}`` of the category (read once)."""
        h = self.hparams
        if self._symmetries is None:
            if h.scan2cad_annotations is None:
                logger.warning(
                    "no scan2cad_annotations: every ShapeNet %s is treated as asymmetric "
                    "(__SYM_NONE) in the loss and the rotation error",
                    h.category,
                )
                self._symmetries = {}
            else:
                self._symmetries = load_symmetry_labels(
                    h.scan2cad_annotations, SYNSET_IDS[h.category]
                )
                logger.info(
                    "symmetry labels of %d %s models from %s",
                    len(self._symmetries),
                    h.category,
                    h.scan2cad_annotations,
                )
        return self._symmetries

    def _dataset(
        self, source, trajectories: int, seed: int, fresh: bool, instances, has_latents: bool
    ):
        h = self.hparams
        return TrajectoryDataset(
            source,
            trajectories,
            h.views_per_trajectory,
            h.image_size,
            h.fov_degrees,
            scale_range=tuple(h.scale_range),
            seed=seed,
            fresh_each_epoch=fresh,
            instances=instances,
            has_latents=has_latents,
        )

    @cached_property
    def _deepddf_training(self) -> tuple[object, list[int], list[int]]:
        """``(source, train, val)``: DeepDDF's training shapes (the latent table's rows) and the
        rows TransPoser trains and validates on; built once, without setting up any dataset."""
        source = self._source("train")
        return (source, *transposer_split(source.keys, self.hparams.val_fraction))

    def setup(self, stage: str | None = None) -> None:
        h = self.hparams
        if self.train_set is None:
            deepddf_train, train, val = self._deepddf_training
            logger.info(
                "TransPoser data: %d training / %d validation %s instances (of %d DeepDDF "
                "training instances) from %s",
                len(train),
                len(val),
                h.category,
                len(deepddf_train),
                h.shapenet_root
                if self.source == "shapenet"
                else f"the procedural generator (seed {h.seed})",
            )
            if not train:
                raise ValueError(
                    f"no TransPoser training instances for {h.category!r} ({len(deepddf_train)} "
                    f"DeepDDF training instances, shapenet_root={h.shapenet_root})"
                )
            if not val and h.val_fraction > 0:
                logger.warning(
                    "no TransPoser validation instances for %r: validation is empty", h.category
                )
            self.train_set = self._dataset(deepddf_train, 1, h.seed, True, train, True)
            self.val_set = self._dataset(
                deepddf_train, h.val_trajectories_per_instance, h.seed + 1, False, val, True
            )
        # at fit too: a bad test mesh is refused before training, not after
        if self.test_set is None:
            if h.test_instances == "test":
                source, instances, has_latents = self._source("test"), None, False
            else:
                # DeepDDF knows these (they have latents); TransPoser trains on "train", not "val"
                known = self.val_set if h.test_instances == "val" else self.train_set
                source, instances, has_latents = known.source, known.instances, True
            self.test_set = self._dataset(
                source, h.test_trajectories_per_instance, h.seed + 2, False, instances, has_latents
            )
        if stage == "test" and h.test_instances == "test" and len(self.test_set.source) == 0:
            raise ValueError(
                empty_test_split(h.category, self.source, h.shapenet_root, h.num_procedural)
            )

    # ------------------------------------------------------------------
    # datamodules.contracts.TrajectoryData

    @property
    def category(self) -> str:
        return self.hparams.category

    @property
    def num_latents(self) -> int:
        """Size of the DeepDDF latent table these indices point into (DeepDDF's training
        instances)."""
        return len(self._deepddf_training[0])

    @property
    def latent_keys(self) -> list[str]:
        """The keys of DeepDDF's training shapes in latent-row order."""
        return list(self._deepddf_training[0].keys)

    @property
    def training_latent_rows(self) -> list[int]:
        """The latent rows of TransPoser's training instances (their index in DeepDDF's training
        source)."""
        return list(self._deepddf_training[1])

    def test_mesh(self, instance: int):
        """The canonical-frame mesh of test item ``instance``."""
        self.setup("test")
        return self.test_set.source.mesh(instance)

    def _loader(self, dataset, **kwargs) -> DataLoader:
        return rendering_loader(
            dataset, self.hparams.batch_size, self.hparams.num_workers, **kwargs
        )

    def train_dataloader(self) -> DataLoader:
        return self._loader(
            self.train_set, sampler=EpochTrajectorySampler(len(self.train_set), self.hparams.seed)
        )

    def val_dataloader(self) -> DataLoader:
        return self._loader(self.val_set)

    def test_dataloader(self) -> DataLoader:
        return self._loader(self.test_set)

    def predict_dataloader(self) -> DataLoader:
        """The test trajectories (``predict`` writes their estimates)."""
        return self._loader(self.test_set)
