"""Mesh sources: the instances of one category, from the procedural generator or a ShapeNet folder.

A source lists instance keys and builds an instance's canonical mesh on demand. Sources pickle without
their mesh cache, so a dataset holding one can be sent to spawned DataLoader workers cheaply; each
worker then builds and caches the meshes it needs.
"""

from __future__ import annotations

from collections import OrderedDict
from pathlib import Path

import trimesh

from shapes import furniture, shapenet
from shapes.splits import DEFAULT_FRACTIONS, split_of

_CACHE_SIZE = 32


class _CachedMeshes:
    """Shared behaviour: an LRU mesh cache dropped on pickling."""

    keys: list[str]

    def __len__(self) -> int:
        return len(self.keys)

    def _build_mesh(self, index: int) -> trimesh.Trimesh:
        raise NotImplementedError

    def mesh(self, index: int) -> trimesh.Trimesh:
        """The canonical mesh of instance ``index`` (0 ≤ index < len(self))."""
        cache = self.__dict__.setdefault("_cache", OrderedDict())
        if index in cache:
            cache.move_to_end(index)
            return cache[index]
        mesh = self._build_mesh(index)
        cache[index] = mesh
        if len(cache) > _CACHE_SIZE:
            cache.popitem(last=False)
        return mesh

    def __getstate__(self):
        return {key: value for key, value in self.__dict__.items() if key != "_cache"}


class ProceduralSource(_CachedMeshes):
    """Procedural furniture of one category: instances ``0 … count-1`` of ``seed``, optionally one split.

    Args:
        category: one of :data:`shapes.furniture.CATEGORIES`.
        count: instances generated before splitting.
        seed: generator seed.
        split: ``"train"``, ``"val"``, ``"test"`` or None for all.
        fractions: split fractions (see :mod:`shapes.splits`).
    """

    def __init__(self, category: str, count: int, seed: int = 0, split: str | None = None,
                 fractions: tuple[float, float, float] = DEFAULT_FRACTIONS):
        if category not in furniture.CATEGORIES:
            raise ValueError(f"unknown category {category!r}; expected one of {furniture.CATEGORIES}")
        self.category, self.seed = category, seed
        instances = [furniture.generate(category, index, seed) for index in range(count)]
        chosen = [item for item in instances if split is None or split_of(item.key, fractions) == split]
        self.indices = [item.index for item in chosen]
        self.keys = [item.key for item in chosen]
        self.symmetries = [item.symmetry for item in chosen]
        self.synset_id = furniture.SYNSET_IDS[category]

    def instance(self, index: int) -> furniture.FurnitureInstance:
        """The generator's record (parameters, primitives, metadata) of instance ``index``."""
        return furniture.generate(self.category, self.indices[index], self.seed)

    def _build_mesh(self, index: int) -> trimesh.Trimesh:
        return self.instance(index).mesh()


class ShapeNetSource(_CachedMeshes):
    """The models of one ShapeNetCore v2 synset folder, optionally one split.

    Args:
        root: the ShapeNetCore v2 root (holding ``<synset_id>/`` folders).
        synset_id: e.g. ``"03001627"``.
        split, fractions: as for :class:`ProceduralSource`.
        symmetries: optional ``{model_id: Scan2CAD label}``; models not in it are ``"__SYM_NONE"``.
    """

    def __init__(self, root: str | Path, synset_id: str, split: str | None = None,
                 fractions: tuple[float, float, float] = DEFAULT_FRACTIONS, symmetries: dict | None = None):
        self.root, self.synset_id = Path(root), synset_id
        model_ids = shapenet.list_models(root, synset_id)
        self.model_ids = [
            m for m in model_ids if split is None or split_of(f"shapenet/{synset_id}/{m}", fractions) == split
        ]
        self.keys = [f"shapenet/{synset_id}/{m}" for m in self.model_ids]
        self.symmetries = [(symmetries or {}).get(m, "__SYM_NONE") for m in self.model_ids]

    def _build_mesh(self, index: int) -> trimesh.Trimesh:
        return shapenet.load_model(self.root, self.synset_id, self.model_ids[index]).mesh
