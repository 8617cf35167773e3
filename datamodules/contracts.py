"""What the LightningModules need from their DataModules, as typed Protocols.

The modules read nothing else of a datamodule; a datamodule for new data (ShapeNet, Scan2CAD scenes,
a user's own recordings) implements the matching Protocol and the modules work with it unchanged.
The modules check the contract in ``setup`` (:func:`check_contract`) and name the missing attribute.
"""

from __future__ import annotations

import hashlib
import inspect
from pathlib import Path
from typing import Protocol, runtime_checkable

import trimesh


@runtime_checkable
class ShapeViewsData(Protocol):
    """DeepDDF's data (:class:`datamodules.deepddf_views.DeepDDFDataModule`).

    Attributes:
        category: the object category.
        num_train_instances: the number of training shapes, i.e. latent codes; items' ``instance``
            indexes them.
        train_keys: the training shapes' keys in latent order (a checkpoint records their hash).
    """

    @property
    def category(self) -> str: ...

    @property
    def num_train_instances(self) -> int: ...

    @property
    def train_keys(self) -> list[str]: ...

    def test_mesh(self, instance: int) -> trimesh.Trimesh:
        """The canonical-frame mesh of test item ``instance`` (its ``instance`` field), for the
        Chamfer distance."""

    def test_key(self, instance: int) -> str:
        """The instance key of test item ``instance`` (reports name instances by it)."""


@runtime_checkable
class TrajectoryData(Protocol):
    """TransPoser's data (:class:`datamodules.trajectories.TrajectoryDataModule`).

    Attributes:
        category: the object category (reports name it).
        num_latents: rows of the DeepDDF latent table that items' ``latent_index`` points into (-1:
            none).
        latent_keys: the keys of those rows' shapes, in row order (DeepDDF's training shapes).
        training_latent_rows: the latent rows of TransPoser's training shapes (synthetic shapes mix
            only these, so validation shapes never leak into training).
    """

    @property
    def category(self) -> str: ...

    @property
    def num_latents(self) -> int: ...

    @property
    def latent_keys(self) -> list[str]: ...

    @property
    def training_latent_rows(self) -> list[int]: ...

    def test_mesh(self, instance: int) -> trimesh.Trimesh:
        """The canonical-frame mesh of test item ``instance`` (its ``instance`` field), for the
        Chamfer distance."""


@runtime_checkable
class ScanObjectsData(Protocol):
    """Real-data fine-tuning's data (:class:`datamodules.scan2cad.Scan2CADDataModule`): items carry
    ``cad_index`` (a row of ``cad_keys``), ``up``, ``world_to_scan`` and the CAD's
    ``center``/``scale_factor`` besides the trajectory items' fields.

    Attributes:
        category: the object category.
        cad_keys: ``<catid>_<id_cad>`` of the CADs items point into; their latents are fitted to the
            meshes.
        benchmark_files: ``(full_annotations.json, cad_appearances.json)`` the benchmark scores
            against.
        cad_latent_dir, cad_fit_steps: where the CADs' fitted DeepDDF latents are cached, and the
            Adam steps of each fit (:mod:`estimation.cad_latents`).
    """

    @property
    def category(self) -> str: ...

    @property
    def cad_keys(self) -> list[str]: ...

    @property
    def benchmark_files(self) -> tuple: ...

    @property
    def cad_latent_dir(self) -> Path: ...

    @property
    def cad_fit_steps(self) -> int: ...

    def cad_mesh(self, row: int) -> trimesh.Trimesh:
        """The canonical mesh of CAD row ``row``."""

    def test_mesh(self, instance: int) -> trimesh.Trimesh:
        """The canonical mesh of test item ``instance``'s CAD, for the Chamfer distance."""


def latent_table_identity(category: str, keys: list[str]) -> dict:
    """What a latent table was trained on: ``{"category", "instances", "keys_sha256"}`` (the hash of
    the keys in row order: the same procedural seed and count, or the same ShapeNet models in the
    same order)."""
    digest = hashlib.sha256("\n".join(keys).encode()).hexdigest()[:16]
    return {"category": category, "instances": len(keys), "keys_sha256": digest}


def missing_members(datamodule, protocol: type) -> list[str]:
    """The members of ``protocol`` that ``datamodule`` lacks, looked up statically
    (``inspect.getattr_static``): a property is not evaluated, so this costs nothing (some
    properties list the training shapes, e.g. a ShapeNet folder, the first time)."""
    members = [name for name in vars(protocol) if not name.startswith("_")]
    if datamodule is None:
        return members
    return [name for name in members if not _has_static(datamodule, name)]


def implements(datamodule, protocol: type) -> bool:
    """Whether ``datamodule`` has every member of ``protocol`` (:func:`missing_members`)."""
    return not missing_members(datamodule, protocol)


def check_contract(datamodule, protocol: type, module: str) -> None:
    """Raise ``TypeError`` naming the members :func:`missing_members` finds, when ``datamodule``
    does not implement ``protocol``."""
    missing = missing_members(datamodule, protocol)
    if missing:
        raise TypeError(
            f"{module} needs a datamodule implementing datamodules.contracts.{protocol.__name__}; "
            f"{type(datamodule).__name__} lacks {', '.join(missing)}"
        )


def _has_static(obj, name: str) -> bool:
    try:
        inspect.getattr_static(obj, name)
    except AttributeError:
        return False
    return True
