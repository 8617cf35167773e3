"""DeepDDF's data: rendered views of a category's instances (supplement A.2).

- **train**: ``views_per_instance`` (200) views per training instance from viewpoints on the
  canonical unit sphere, 60° field of view; each epoch draws **one random view per instance** (the
  supplement; ``views_per_epoch`` draws more), in batches of ``batch_size`` (≈15) instances.
- **val**: ``val_views_per_instance`` fixed views of the *training* instances from other viewpoints
  (an auto-decoder has latents for training instances only): novel-view inverse-depth error.
- **test**: one fixed view per *test* instance at ``test_image_size`` (256² in the paper's Table 2),
  for shape inference from a single depth image (supplement A.4).

Instances come from a ShapeNetCore v2 folder (``source="shapenet"``, ``shapenet_root``) or from the
embedded procedural generator (``source="procedural"``); a config names its source, and ``shapenet``
without a folder is an error (:func:`data_source`), never a silent switch to the procedural shapes.
Views are rendered on the fly: the renderer makes them far faster than a training step consumes them
(docs/benchmarks.md, "Ground-truth rendering throughput"), so nothing is cached on disk.
Worker processes are started with ``spawn`` (EGL contexts do not survive ``fork``,
docs/rendering.md).
"""

from __future__ import annotations

import logging
from functools import cached_property
from pathlib import Path
from typing import Literal

import numpy as np
from lightning.pytorch import LightningDataModule
from torch.utils.data import DataLoader, Sampler

from datamodules.loaders import rendering_loader
from datamodules.rendered_views import RenderedViewsDataset
from shapes.furniture import SYNSET_IDS, check_category
from shapes.sources import ProceduralSource, ShapeNetSource

logger = logging.getLogger(__name__)

SOURCES = ("shapenet", "procedural")


def check_counts(minimum: int, **counts: int) -> None:
    """Refuse any of ``counts`` (a datamodule's ``name=value`` settings) below ``minimum``, naming
    it as the command line spells it (``batch_size=0`` failed later inside the DataLoader with no
    name)."""
    for name, value in counts.items():
        if value < minimum:
            raise ValueError(f"data.init_args.{name} must be at least {minimum}, got {value}")


def data_source(source: str | None, shapenet_root: Path | str | None) -> str:
    """Which instances a datamodule reads: ``"shapenet"`` (from ``shapenet_root``) or
    ``"procedural"``.

    ``source=None`` (the Python default) is ShapeNet when a folder is given, else the procedural
    furniture; every config names its source (the paper configs ``shapenet``, the tiny ones
    ``procedural``).

    Raises:
        ValueError: an unknown ``source``; ``"shapenet"`` without a folder (the paper configs read
            it from ``$SHAPENET_ROOT``: the message names both ways on); ``"procedural"`` beside a
            ShapeNet folder.
    """
    root = None if shapenet_root is None or str(shapenet_root) == "" else shapenet_root
    if source is None:
        return "procedural" if root is None else "shapenet"
    if source not in SOURCES:
        raise ValueError(
            f"data.init_args.source must be 'shapenet' or 'procedural', got {source!r}"
        )
    if source == "shapenet" and root is None:
        raise ValueError(
            "data.init_args.source is 'shapenet' but no ShapeNetCore v2 folder is given "
            "(data.init_args.shapenet_root, which the paper configs read from $SHAPENET_ROOT, is "
            "unset). Either point at ShapeNet: SHAPENET_ROOT=/path/to/ShapeNetCore.v2 python "
            "cli.py fit --config …, or train on the embedded procedural furniture instead: "
            "--data.init_args.source=procedural"
        )
    if source == "procedural" and root is not None:
        raise ValueError(
            "data.init_args.source is 'procedural' but data.init_args.shapenet_root is set "
            f"({root}; the paper configs read $SHAPENET_ROOT): unset SHAPENET_ROOT or pass "
            "--data.init_args.shapenet_root=null for the procedural furniture, or "
            "--data.init_args.source=shapenet for ShapeNet"
        )
    return source


def category_source(
    category: str,
    source: str,
    shapenet_root: Path | str | None,
    num_procedural: int,
    seed: int,
    split: str,
) -> ProceduralSource | ShapeNetSource:
    """The ``split`` instances of ``category`` from the procedural generator or a ShapeNet copy
    (``source`` as returned by :func:`data_source`): DeepDDF's and DeepSDF's data modules read their
    shapes through it."""
    if source == "procedural":
        return ProceduralSource(category, num_procedural, seed=seed, split=split)
    return ShapeNetSource(shapenet_root, SYNSET_IDS[category], split=split)


def _where(source: str, shapenet_root: Path | str | None, num_procedural: int) -> str:
    """Where a split's shapes came from, as the refusals name it."""
    return (
        f"shapenet_root={shapenet_root}"
        if source == "shapenet"
        else f"the {num_procedural} procedural instances (data.init_args.num_procedural)"
    )


def empty_test_split(
    category: str, source: str, shapenet_root: Path | str | None, num_procedural: int
) -> str:
    """The message for a test split without instances, naming the split rule and where the shapes
    came from."""
    where = _where(source, shapenet_root, num_procedural)
    return (
        f"no test instances of {category!r} in {where}: each instance's split is a hash of its key "
        "(shapes.splits), and every one fell in train or val; test needs more instances"
    )


def training_source(
    model: str,
    category: str,
    source: str,
    shapenet_root: Path | str | None,
    num_procedural: int,
    seed: int,
) -> ProceduralSource | ShapeNetSource:
    """The training split of :func:`category_source`, logged (``model``: whose data it is) and
    refused when empty."""
    train = category_source(category, source, shapenet_root, num_procedural, seed, "train")
    logger.info(
        "%s data: %d training %s instances from %s",
        model,
        len(train),
        category,
        shapenet_root if source == "shapenet" else f"the procedural generator (seed {seed})",
    )
    if len(train) == 0:
        raise ValueError(
            f"no training instances of {category!r} in "
            f"{_where(source, shapenet_root, num_procedural)}: the DeepDDF latent table (one row "
            "per training instance) and the data's latent indices are built from them in every "
            "stage, test included; each instance's split is a hash of its key (shapes.splits), so "
            "this category needs more instances"
        )
    return train


class ViewsPerInstanceSampler(Sampler[int]):
    """Each epoch: ``views_per_epoch`` passes over the instances (the supplement: 1), each pass
    every instance once, in a new random order, with a random view of it.

    Deterministic in ``(seed, epoch)``; Lightning calls :meth:`set_epoch` before every epoch. Yields
    dataset indices ``instance * views_per_instance + view``.
    """

    def __init__(
        self, num_instances: int, views_per_instance: int, seed: int = 0, views_per_epoch: int = 1
    ):
        if views_per_epoch < 1:
            raise ValueError(
                f"data.init_args.views_per_epoch must be at least 1, got {views_per_epoch}"
            )
        self.num_instances, self.views_per_instance, self.seed, self.epoch = (
            num_instances,
            views_per_instance,
            seed,
            0,
        )
        self.views_per_epoch = views_per_epoch

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return self.num_instances * self.views_per_epoch

    def __iter__(self):
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, self.epoch]))
        indices = []
        for _ in range(self.views_per_epoch):
            order = rng.permutation(self.num_instances)
            views = rng.integers(0, self.views_per_instance, self.num_instances)
            indices += (order * self.views_per_instance + views).tolist()
        return iter(indices)


class DeepDDFDataModule(LightningDataModule):
    """Rendered views of one category for DeepDDF's auto-decoder training.

    Args:
        category: ``chair``, ``table``, ``cabinet`` or ``display``.
        shapenet_root: a ShapeNetCore v2 folder (``source="shapenet"``).
        source: ``"shapenet"`` or ``"procedural"`` (the embedded generator); None: ShapeNet when
            ``shapenet_root`` is given, else procedural (:func:`data_source`).
        num_procedural: procedural instances generated before the train/val/test split.
        seed: dataset and viewpoint seed.
        views_per_instance: training views per instance (200).
        views_per_epoch: views of each instance drawn per epoch (the supplement: 1). More give each
            latent more optimiser steps per epoch: the tiny configs' few epochs leave latents near
            their initialisation otherwise (docs/benchmarks.md, "Do DeepDDF's latents carry
            shape?").
        image_size: training image size (512 in the paper). fov_degrees: 60.
        val_views_per_instance: fixed validation views per training instance.
        test_image_size: image size of the test views (256).
        batch_size: instances per batch (15). num_workers: rendering worker processes (spawned).
    """

    def __init__(
        self,
        category: str = "chair",
        shapenet_root: Path | None = None,
        num_procedural: int = 1000,
        seed: int = 0,
        views_per_instance: int = 200,
        image_size: int = 512,
        fov_degrees: float = 60.0,
        val_views_per_instance: int = 2,
        test_image_size: int = 256,
        batch_size: int = 15,
        num_workers: int = 0,
        source: Literal["shapenet", "procedural"] | None = None,
        views_per_epoch: int = 1,
    ):
        super().__init__()
        check_category(category)
        self.source = data_source(source, shapenet_root)
        check_counts(
            1,
            num_procedural=num_procedural,
            views_per_instance=views_per_instance,
            image_size=image_size,
            test_image_size=test_image_size,
            batch_size=batch_size,
        )
        check_counts(0, val_views_per_instance=val_views_per_instance, num_workers=num_workers)
        self.save_hyperparameters()
        self.train_views = self.val_views = self.test_views = None

    def _source(self, split: str):
        h = self.hparams
        return category_source(
            h.category, self.source, h.shapenet_root, h.num_procedural, h.seed, split
        )

    @cached_property
    def _training_source(self):
        """DeepDDF's training shapes (its latent table's rows), built once without setting up any
        dataset."""
        h = self.hparams
        return training_source(
            "DeepDDF", h.category, self.source, h.shapenet_root, h.num_procedural, h.seed
        )

    def setup(self, stage: str | None = None) -> None:
        """The training and validation views (not at ``test``: it infers the test shapes' latents,
        and a checkpoint carries its latent table) and the test views. ``test`` with an empty test
        split is refused, naming the split and where it came from (it tested nothing and exited
        0)."""
        h = self.hparams
        if self.train_views is None and stage != "test":
            train = self._training_source
            self.train_views = RenderedViewsDataset(
                train, h.views_per_instance, h.image_size, h.image_size, h.fov_degrees, seed=h.seed
            )
            # other viewpoints of the same instances: a different viewpoint seed
            self.val_views = RenderedViewsDataset(
                train,
                h.val_views_per_instance,
                h.image_size,
                h.image_size,
                h.fov_degrees,
                seed=h.seed + 1,
            )
        # at fit too: a bad test mesh is refused before training, not after
        if self.test_views is None:
            self.test_views = RenderedViewsDataset(
                self._source("test"),
                1,
                h.test_image_size,
                h.test_image_size,
                h.fov_degrees,
                seed=h.seed + 2,
            )
        if stage == "test" and len(self.test_views.source) == 0:
            raise ValueError(
                empty_test_split(h.category, self.source, h.shapenet_root, h.num_procedural)
            )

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
        """The canonical-frame mesh of test item ``instance``."""
        self.setup("test")
        return self.test_views.source.mesh(instance)

    def test_key(self, instance: int) -> str:
        """The instance key (procedural key or ShapeNet model id) of test item ``instance``."""
        self.setup("test")
        return self.test_views.source.keys[instance]

    def _loader(self, dataset, **kwargs) -> DataLoader:
        return rendering_loader(
            dataset, self.hparams.batch_size, self.hparams.num_workers, **kwargs
        )

    def train_dataloader(self) -> DataLoader:
        sampler = ViewsPerInstanceSampler(
            len(self.train_views.source),
            self.hparams.views_per_instance,
            self.hparams.seed,
            self.hparams.views_per_epoch,
        )
        return self._loader(self.train_views, sampler=sampler)

    def val_dataloader(self) -> DataLoader:
        return self._loader(self.val_views)

    def test_dataloader(self) -> DataLoader:
        return self._loader(self.test_views)
