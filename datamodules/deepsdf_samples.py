"""DeepSDF's data: signed-distance samples of the same instances, in the same split, as DeepDDF's
views.

The instances are those of :class:`datamodules.deepddf_views.DeepDDFDataModule` with the same
``category``, ``source``, ``shapenet_root``, ``num_procedural`` and ``seed`` (same source classes,
same hashed split), so the latent rows (``train_keys``) and the test shapes (``test_key``,
``test_mesh``) of a DeepSDF and a DeepDDF trained with the same data settings are the same shapes.

- **train**: ``samples_per_instance`` samples per training instance (:mod:`shapes.sdf_samples`:
  exact from the parts for the procedural furniture, from the mesh for ShapeNet), computed the first
  time the instance is asked for and kept in memory. Each epoch visits every instance once in a
  random order (DeepSDF's epoch) with a random subset of ``samples_per_item`` of its samples, in
  batches of ``batch_size`` instances; order and subsets are deterministic in ``(seed, epoch)``.
- **val**: ``val_samples_per_instance`` other samples (another seed) of each *training* instance,
  all of them in one item (an auto-decoder has latents for its training instances only).
- **test**: no loader; ``test_mesh``/``test_key`` name the test shapes for a benchmark (DIST, Table
  2).

Items: ``{"instance": int (latent row), "points": (S, 3) float32 canonical object frame, "sdf": (S,)
float32}``.

Memory: ``16 · (samples_per_instance + val_samples_per_instance)`` bytes per instance once it has
been seen (1.7 MB for the paper config's 100,000 + 8,192); DataLoader workers (``num_workers``) each
keep the instances they have computed, so a worker count multiplies that.
"""

from __future__ import annotations

import zlib
from functools import cached_property
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from lightning.pytorch import LightningDataModule
from torch.utils.data import DataLoader, Dataset

from datamodules.deepddf_views import (
    ViewsPerInstanceSampler,
    category_source,
    data_source,
    training_source,
)
from shapes.furniture import check_category
from shapes.sdf_samples import SURFACE_SAMPLES, SDFSamples, mesh_sdf_samples, primitive_sdf_samples
from shapes.sources import ProceduralSource, ShapeNetSource

SUBSETS_PER_INSTANCE = 1 << 20
"""Training dataset index ``instance · SUBSETS_PER_INSTANCE + subset``: each epoch draws one of this
many fixed random subsets of each instance's samples (:class:`ViewsPerInstanceSampler` picks it)."""
TRAIN_STREAM, VAL_STREAM = 0, 1
"""Seed streams of the training and validation samples of an instance."""


class InstanceSDFSamples:
    """The SDF samples of every instance of a source, computed at first access and kept.

    Args:
        source: a :class:`ProceduralSource` (exact distances from the parts) or
            :class:`ShapeNetSource` (from the mesh, with ``surface_samples`` dense surface points).
        count: samples per instance. seed, stream: the samples of instance ``i`` are seeded by
            ``(seed, stream, crc32(key_i))``, so a shape's samples do not depend on its position in
            the split.
    """

    def __init__(
        self,
        source: ProceduralSource | ShapeNetSource,
        count: int,
        seed: int,
        stream: int,
        surface_samples: int = SURFACE_SAMPLES,
    ):
        self.source, self.count, self.seed, self.stream = source, count, seed, stream
        self.surface_samples = surface_samples
        self._cache: dict[int, SDFSamples] = {}

    def __len__(self) -> int:
        return len(self.source)

    def __getitem__(self, index: int) -> SDFSamples:
        if index not in self._cache:
            seed = np.random.SeedSequence(
                [self.seed, self.stream, zlib.crc32(self.source.keys[index].encode())]
            )
            if isinstance(self.source, ProceduralSource):
                samples = primitive_sdf_samples(
                    self.source.instance(index).primitives,
                    self.source.mesh(index),
                    self.count,
                    seed,
                )
            else:
                samples = mesh_sdf_samples(
                    self.source.mesh(index), self.count, seed, self.surface_samples
                )
            self._cache[index] = samples
        return self._cache[index]


class SDFSubsetsDataset(Dataset):
    """Training items: index ``instance · SUBSETS_PER_INSTANCE + subset`` → ``samples_per_item`` of
    the instance's samples, drawn without replacement, deterministic in ``(seed, instance,
    subset)``."""

    def __init__(self, samples: InstanceSDFSamples, samples_per_item: int, seed: int):
        if not 0 < samples_per_item <= samples.count:
            raise ValueError(
                "data.init_args.samples_per_item must lie in 1 … samples_per_instance = "
                f"{samples.count}, got {samples_per_item}"
            )
        self.samples, self.samples_per_item, self.seed = samples, samples_per_item, seed

    def __len__(self) -> int:
        return len(self.samples) * SUBSETS_PER_INSTANCE

    def __getitem__(self, index: int) -> dict:
        instance, subset = divmod(index, SUBSETS_PER_INSTANCE)
        samples = self.samples[instance]
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, instance, subset]))
        chosen = rng.choice(len(samples.sdf), self.samples_per_item, replace=False)
        return _item(instance, samples.points[chosen], samples.sdf[chosen])


class SDFValidationDataset(Dataset):
    """Validation items: index ``instance`` → all of the instance's held-out samples."""

    def __init__(self, samples: InstanceSDFSamples):
        self.samples = samples

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, index: int) -> dict:
        samples = self.samples[index]
        return _item(index, samples.points, samples.sdf)


def _item(instance: int, points: np.ndarray, sdf: np.ndarray) -> dict:
    return {
        "instance": instance,
        "points": torch.from_numpy(np.ascontiguousarray(points)),
        "sdf": torch.from_numpy(np.ascontiguousarray(sdf)),
    }


class DeepSDFDataModule(LightningDataModule):
    """SDF samples of one category for DeepSDF's auto-decoder training (module docstring).

    Args:
        category, shapenet_root, source, num_procedural, seed: which instances, as for
            :class:`datamodules.deepddf_views.DeepDDFDataModule` (the same values give the same
            shapes).
        samples_per_instance: training samples computed per instance (DeepSDF's preprocessing:
            ~500,000).
        samples_per_item: of them, drawn per instance and epoch (DeepSDF's ``SamplesPerScene``:
            16,384).
        val_samples_per_instance: held-out samples per training instance.
        batch_size: instances per batch (DeepSDF's ``ScenesPerBatch``: 8).
        surface_samples: dense surface points of the mesh path (:func:`shapes.sdf_samples.mesh_sdf`;
            ShapeNet).
        num_workers: DataLoader workers (module docstring: each keeps its own samples).
    """

    def __init__(
        self,
        category: str = "chair",
        shapenet_root: Path | None = None,
        num_procedural: int = 1000,
        seed: int = 0,
        samples_per_instance: int = 100_000,
        samples_per_item: int = 16_384,
        val_samples_per_instance: int = 8192,
        batch_size: int = 8,
        surface_samples: int = SURFACE_SAMPLES,
        num_workers: int = 0,
        source: Literal["shapenet", "procedural"] | None = None,
    ):
        super().__init__()
        check_category(category)
        self.source = data_source(source, shapenet_root)
        self.save_hyperparameters()
        self.train_samples = self.val_samples = self.train_set = self.val_set = self.test_source = (
            None
        )

    def _source(self, split: str) -> ProceduralSource | ShapeNetSource:
        h = self.hparams
        return category_source(
            h.category, self.source, h.shapenet_root, h.num_procedural, h.seed, split
        )

    @cached_property
    def _training_source(self):
        """DeepSDF's training shapes (its latent table's rows), built once without setting up any
        dataset."""
        h = self.hparams
        return training_source(
            "DeepSDF", h.category, self.source, h.shapenet_root, h.num_procedural, h.seed
        )

    def setup(self, stage: str | None = None) -> None:
        h = self.hparams
        if self.train_samples is None:
            train = self._training_source
            self.train_samples = InstanceSDFSamples(
                train, h.samples_per_instance, h.seed, TRAIN_STREAM, h.surface_samples
            )
            self.val_samples = InstanceSDFSamples(
                train, h.val_samples_per_instance, h.seed, VAL_STREAM, h.surface_samples
            )
            self.train_set = SDFSubsetsDataset(self.train_samples, h.samples_per_item, h.seed)
            self.val_set = SDFValidationDataset(self.val_samples)
        # at fit too: a bad test mesh is refused before training, not after
        if self.test_source is None:
            self.test_source = self._source("test")

    # ------------------------------------------------------------------
    # datamodules.contracts.ShapeViewsData

    @property
    def category(self) -> str:
        return self.hparams.category

    @property
    def num_train_instances(self) -> int:
        return len(self._training_source)

    @property
    def train_keys(self) -> list[str]:
        return list(self._training_source.keys)

    def test_mesh(self, instance: int):
        """The canonical-frame mesh of test shape ``instance``."""
        self.setup("test")
        return self.test_source.mesh(instance)

    def test_key(self, instance: int) -> str:
        """The instance key (procedural key or ShapeNet model id) of test shape ``instance``."""
        self.setup("test")
        return self.test_source.keys[instance]

    def _loader(self, dataset: Dataset, **kwargs) -> DataLoader:
        workers = self.hparams.num_workers
        return DataLoader(
            dataset,
            batch_size=self.hparams.batch_size,
            num_workers=workers,
            persistent_workers=workers > 0,
            **kwargs,
        )

    def train_dataloader(self) -> DataLoader:
        sampler = ViewsPerInstanceSampler(
            len(self.train_samples), SUBSETS_PER_INSTANCE, self.hparams.seed
        )
        return self._loader(self.train_set, sampler=sampler)

    def val_dataloader(self) -> DataLoader:
        return self._loader(self.val_set)
