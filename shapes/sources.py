"""Mesh sources: the instances of one category, from the procedural generator or a ShapeNet folder.

A source lists instance keys and builds an instance's canonical mesh on demand. Sources pickle
without their mesh cache, so a dataset holding one can be sent to spawned DataLoader workers
cheaply; each worker then builds and caches the meshes it needs.

**Mesh validation.** Every mesh a source builds passes :func:`validate_mesh` — at least one face,
faces that index existing vertices, finite vertices, a bounding box of non-zero size and a non-zero
surface area (collinear or coincident triangles render nothing and cannot be sampled for the Chamfer
distance) — or is refused with :class:`InvalidMeshError`, a ``ValueError`` naming the instance key
and, for ShapeNet, the OBJ file. A bad mesh is **refused, never skipped**: an instance's position in
a source is its DeepDDF latent row, and the test split is the paper's; dropping a model silently
would shift the rows or change the test set. To leave a ShapeNet model out, remove (or rename) its
``models/model_normalized.obj``: the listing skips such folders with a warning
(:func:`shapes.shapenet.list_models`), so the split stays explicit.

When (``validate=``): ``"eager"`` builds and checks every instance when the source is constructed
(all failures in one error); ``"lazy"`` checks each mesh when it is first built (:meth:`mesh`),
remembers a failure (a second access raises the same error without reading the file again) and names
the file; ``"auto"`` (the default) is eager for procedural sources and for ShapeNet's ``"val"`` and
``"test"`` splits, lazy for ShapeNet's ``"train"`` split and for the whole synset (``split=None``).
Why:

* procedural meshes are cheap: of 1000 chairs, building and checking the 124 test meshes adds 0.3 s
  to the 1.5 s that generating the 1000 instances (which construction does anyway) takes, the 781
  training ones 1.5 s;
* a ShapeNet test (or val) split is ~10 % of a synset, and the test run reads every one of its
  meshes anyway (rendering and the Chamfer ground truth), so checking them up front at most doubles
  a cost that run already pays and moves the failure from a test batch to the split's construction;
* a ShapeNet training split (thousands of OBJ files, ~0.05–0.5 s each to parse) would cost minutes
  at every construction (each fit, each DDP rank, DeepDDF's and TransPoser's data modules); lazily
  the check is O(V + F) numpy on a mesh that was loaded for training anyway, and the first epoch
  touches every instance.

One cheap check is eager for every ShapeNet split: an OBJ file of zero bytes is refused at
construction (a ``stat`` per model, which the listing already does).
"""

from __future__ import annotations

from collections import OrderedDict
from pathlib import Path

import numpy as np
import trimesh

from shapes import furniture, shapenet
from shapes.splits import DEFAULT_FRACTIONS, split_of

_CACHE_SIZE = 32
VALIDATION_MODES = ("auto", "eager", "lazy")
MAX_LISTED = 20
"""At most this many invalid meshes are listed in one error; the rest are counted."""


class InvalidMeshError(ValueError):
    """A mesh that cannot be rendered or sampled; the message names the instance (key, and the file
    if any)."""


def validate_mesh(mesh: trimesh.Trimesh, name: str) -> trimesh.Trimesh:
    """``mesh`` if it is usable, else :class:`InvalidMeshError` naming ``name``.

    Usable: at least one face, every face indexing an existing vertex, all vertices finite
    (unreferenced ones too: they enter the bounds), a bounding-box diagonal > 0 and a total face
    area > 0. A flat mesh (zero extent along one axis only, e.g. a single quad) is usable.
    """
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces)
    if len(faces) == 0 or len(vertices) == 0:
        raise InvalidMeshError(f"{name}: empty mesh ({len(vertices)} vertices, {len(faces)} faces)")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise InvalidMeshError(f"{name}: faces index vertices outside 0 … {len(vertices) - 1}")
    finite = np.isfinite(vertices).all(axis=1)
    if not finite.all():
        raise InvalidMeshError(
            f"{name}: {int((~finite).sum())} of {len(vertices)} vertices are NaN or inf"
        )
    diagonal = float(np.linalg.norm(vertices.max(0) - vertices.min(0)))
    if not diagonal > 0:
        raise InvalidMeshError(
            f"{name}: degenerate bounds (all vertices coincide: zero-size bounding box)"
        )
    triangles = vertices[faces]
    area = 0.5 * float(
        np.linalg.norm(
            np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0]), axis=1
        ).sum()
    )
    if not area > 1e-12 * diagonal**2:
        raise InvalidMeshError(
            f"{name}: every face is degenerate (total area {area:.3g}; collinear or coincident "
            "vertices): nothing to render or sample"
        )
    return mesh


class _CachedMeshes:
    """Shared behaviour: an LRU mesh cache dropped on pickling, every built mesh validated."""

    keys: list[str]

    def __len__(self) -> int:
        return len(self.keys)

    def _build_mesh(self, index: int) -> trimesh.Trimesh:
        raise NotImplementedError

    def describe(self, index: int) -> str:
        """The instance's name in messages: its key (and file)."""
        return self.keys[index]

    def mesh(self, index: int) -> trimesh.Trimesh:
        """The canonical mesh of instance ``index`` (0 ≤ index < len(self)).

        Raises:
            InvalidMeshError: the mesh is unusable (:func:`validate_mesh`), naming the instance.
        """
        cache = self.__dict__.setdefault("_cache", OrderedDict())
        if index in cache:
            cache.move_to_end(index)
            return cache[index]
        invalid = self.__dict__.setdefault("_invalid", {})
        if index in invalid:
            raise InvalidMeshError(invalid[index])
        try:
            mesh = validate_mesh(self._build_mesh(index), self.describe(index))
        except InvalidMeshError as error:
            invalid[index] = str(error)
            raise
        cache[index] = mesh
        if len(cache) > _CACHE_SIZE:
            cache.popitem(last=False)
        return mesh

    def validate(self) -> None:
        """Build and check every instance's mesh now.

        Raises:
            InvalidMeshError: listing every unusable instance (the first :data:`MAX_LISTED` by
                name).
        """
        failures = []
        for index in range(len(self)):
            try:
                self.mesh(index)
            except InvalidMeshError as error:
                failures.append(str(error))
        if failures:
            listed = failures[:MAX_LISTED] + (
                [f"… and {len(failures) - MAX_LISTED} more"] if len(failures) > MAX_LISTED else []
            )
            raise InvalidMeshError(
                f"{len(failures)} of {len(self)} meshes of {type(self).__name__} "
                f"{getattr(self, 'split', None) or 'all'} are unusable:\n  " + "\n  ".join(listed)
            )

    def _validate_at_construction(self, validate: str, eager_by_default: bool) -> None:
        if validate not in VALIDATION_MODES:
            raise ValueError(f"validate must be one of {VALIDATION_MODES}, got {validate!r}")
        if validate == "eager" or (validate == "auto" and eager_by_default):
            self.validate()

    def __getstate__(self):
        return {key: value for key, value in self.__dict__.items() if key != "_cache"}


class ProceduralSource(_CachedMeshes):
    """Procedural furniture of one category: instances ``0 … count-1`` of ``seed``, optionally one
    split.

    Args:
        category: one of :data:`shapes.furniture.CATEGORIES`.
        count: instances generated before splitting.
        seed: generator seed.
        split: ``"train"``, ``"val"``, ``"test"`` or None for all.
        fractions: split fractions (see :mod:`shapes.splits`).
        validate: when meshes are checked (module docstring); ``"auto"``: every mesh at
            construction.

    Raises:
        InvalidMeshError: (eager validation) naming the keys of the unusable meshes.
    """

    def __init__(
        self,
        category: str,
        count: int,
        seed: int = 0,
        split: str | None = None,
        fractions: tuple[float, float, float] = DEFAULT_FRACTIONS,
        validate: str = "auto",
    ):
        furniture.check_category(category)
        self.category, self.seed, self.split = category, seed, split
        instances = [furniture.generate(category, index, seed) for index in range(count)]
        chosen = [
            item for item in instances if split is None or split_of(item.key, fractions) == split
        ]
        self.indices = [item.index for item in chosen]
        self.keys = [item.key for item in chosen]
        self.symmetries = [item.symmetry for item in chosen]
        self.synset_id = furniture.SYNSET_IDS[category]
        self._validate_at_construction(validate, eager_by_default=True)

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
        validate: when meshes are checked (module docstring); ``"auto"``: at construction for the
            ``"val"`` and ``"test"`` splits, at first access otherwise. Zero-byte OBJ files are
            refused at construction in every mode.

    Raises:
        InvalidMeshError: at construction, naming the OBJ files that are empty (every mode) or
            unusable (eager validation).
    """

    def __init__(
        self,
        root: str | Path,
        synset_id: str,
        split: str | None = None,
        fractions: tuple[float, float, float] = DEFAULT_FRACTIONS,
        symmetries: dict | None = None,
        validate: str = "auto",
    ):
        if validate not in VALIDATION_MODES:
            raise ValueError(f"validate must be one of {VALIDATION_MODES}, got {validate!r}")
        self.root, self.synset_id, self.split = Path(root), synset_id, split
        model_ids = shapenet.list_models(root, synset_id)
        self.model_ids = [
            m
            for m in model_ids
            if split is None or split_of(f"shapenet/{synset_id}/{m}", fractions) == split
        ]
        self.keys = [f"shapenet/{synset_id}/{m}" for m in self.model_ids]
        self.symmetries = [(symmetries or {}).get(m, "__SYM_NONE") for m in self.model_ids]
        empty = [
            self.describe(i)
            for i, m in enumerate(self.model_ids)
            if shapenet.model_path(self.root, synset_id, m).stat().st_size == 0
        ]
        if empty:
            raise InvalidMeshError(
                f"{len(empty)} ShapeNet OBJ files of {synset_id} ({split or 'all'}) are empty "
                f"(0 bytes):\n  " + "\n  ".join(empty[:MAX_LISTED])
            )
        self._validate_at_construction(validate, eager_by_default=split in ("val", "test"))

    def describe(self, index: int) -> str:
        path = shapenet.model_path(self.root, self.synset_id, self.model_ids[index])
        return f"{self.keys[index]} ({path})"

    def _build_mesh(self, index: int) -> trimesh.Trimesh:
        try:
            return shapenet.load_model(self.root, self.synset_id, self.model_ids[index]).mesh
        except ValueError as error:
            # unparsable, no faces, NaN/inf or coincident vertices: the message names the file
            raise InvalidMeshError(f"{self.keys[index]}: {error}") from error
