"""The embedded procedural furniture dataset: chairs, tables, cabinets and displays built from
primitives.

Every instance is a deterministic function of ``(category, index, seed)``. Its parameters are drawn
by the category's generator (``shapes/furniture_<category>.py``), its parts are built in a
metre-like raw frame standing on the floor, and one uniform similarity maps them to the **canonical
object frame**:

* +Y up, -Z front (a chair's seat front, a cabinet's doors, a display's screen face -Z), X = Y x Z;
* the axis-aligned bounding box of :meth:`FurnitureInstance.mesh` (default ``sections``) is centred
  at the origin and has a diagonal of exactly 1 (canonical units).

Symmetry labels are Scan2CAD's (rotations about the object's +Y axis) and are true of the generated
geometry: chairs, cabinets and displays are ``__SYM_NONE``; tables are ``__SYM_ROTATE_UP_2``,
``__SYM_ROTATE_UP_4`` or ``__SYM_ROTATE_UP_INF`` depending on their top and base.

>>> chair = generate("chair", 42)
>>> chair.key, chair.synset_id, chair.symmetry
('procedural/chair/00042/seed0', '03001627', '__SYM_NONE')
"""

from __future__ import annotations

import operator
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np
import trimesh

from shapes import furniture_cabinet, furniture_chair, furniture_display, furniture_table
from shapes.furniture_parts import (
    SYM_NONE,
    SYM_ROTATE_UP_2,
    SYM_ROTATE_UP_4,
    SYM_ROTATE_UP_INF,
    SYMMETRIES,
)
from shapes.primitives import DEFAULT_SECTIONS, Primitive, primitives_to_mesh

__all__ = [
    "CATEGORIES",
    "SYNSET_IDS",
    "SYMMETRIES",
    "SYM_NONE",
    "SYM_ROTATE_UP_2",
    "SYM_ROTATE_UP_4",
    "SYM_ROTATE_UP_INF",
    "FurnitureInstance",
    "generate",
    "generate_many",
    "sample_params",
]

CATEGORIES = ("chair", "table", "cabinet", "display")
SYNSET_IDS = {
    "cabinet": "02933112",
    "chair": "03001627",
    "display": "03211117",
    "table": "04379243",
}
_GENERATORS = {
    "chair": furniture_chair,
    "table": furniture_table,
    "cabinet": furniture_cabinet,
    "display": furniture_display,
}


@dataclass(frozen=True)
class FurnitureInstance:
    """One generated object, in the canonical object frame (see the module docstring).

    Attributes:
        category: one of :data:`CATEGORIES`.
        index: the instance's number within its category and seed (>= 0).
        seed: the dataset seed (>= 0).
        synset_id: the category's ShapeNet synset id, e.g. ``"03001627"`` for chairs.
        symmetry: the Scan2CAD symmetry label about +Y, one of :data:`SYMMETRIES`.
        params: read-only mapping, sorted by key, of the generator's parameters (variant choices as
            strings, counts as ints, raw-frame dimensions in metres and angles in degrees as
            floats).
        primitives: the parts, already in the canonical frame.
    """

    category: str
    index: int
    seed: int
    synset_id: str
    symmetry: str
    params: Mapping[str, float | int | str] = field(hash=False)
    primitives: tuple[Primitive, ...]
    _meshes: dict = field(default_factory=dict, init=False, repr=False, compare=False, hash=False)

    def __post_init__(self):
        object.__setattr__(self, "params", MappingProxyType(dict(sorted(self.params.items()))))
        object.__setattr__(self, "primitives", tuple(self.primitives))

    def __reduce__(self):
        """Pickle by value (a mapping proxy cannot be pickled); the mesh cache is not kept."""
        fields = (
            self.category,
            self.index,
            self.seed,
            self.synset_id,
            self.symmetry,
            dict(self.params),
            self.primitives,
        )
        return FurnitureInstance, fields

    @property
    def key(self) -> str:
        """A unique, human-readable id, e.g. ``"procedural/chair/00042/seed0"``."""
        return f"procedural/{self.category}/{self.index:05d}/seed{self.seed}"

    def mesh(self, sections: int = DEFAULT_SECTIONS) -> trimesh.Trimesh:
        """The parts' meshes concatenated (see :func:`shapes.primitives.primitives_to_mesh`),
        canonical frame.

        The mesh is built once per ``sections`` and cached; each call returns a copy, free to
        modify. Only the default ``sections`` gives the exact unit-diagonal, centred bounding box.
        """
        if sections not in self._meshes:
            self._meshes[sections] = primitives_to_mesh(self.primitives, sections)
        return self._meshes[sections].copy()


def check_category(category: str) -> None:
    """Refuse a category that is not one of :data:`CATEGORIES` (the four of the paper), naming
    them."""
    if category not in CATEGORIES:
        raise ValueError(f"unknown category {category!r}; expected one of {CATEGORIES}")


def _non_negative(value: int, name: str) -> int:
    value = operator.index(value)
    if value < 0:
        raise ValueError(f"{name} must be non-negative, got {value}")
    return value


def sample_params(category: str, index: int, seed: int = 0) -> dict:
    """The generator parameters of instance ``index`` of ``category`` (cheap: nothing is built).

    The random stream is seeded by ``SeedSequence([seed, synset_id, index])``, stable across
    processes.
    """
    check_category(category)
    entropy = [
        _non_negative(seed, "seed"),
        int(SYNSET_IDS[category]),
        _non_negative(index, "index"),
    ]
    return _GENERATORS[category].sample(np.random.default_rng(np.random.SeedSequence(entropy)))


def _normalised(primitives: list[Primitive]) -> tuple[Primitive, ...]:
    """``primitives`` after the similarity mapping their mesh's bbox to a unit-diagonal,
    origin-centred one."""
    vertices = primitives_to_mesh(primitives).vertices
    low, high = vertices.min(axis=0), vertices.max(axis=0)
    factor = 1.0 / float(np.linalg.norm(high - low))
    return tuple(primitive.scaled(factor, (low + high) / 2.0) for primitive in primitives)


def generate(category: str, index: int, seed: int = 0) -> FurnitureInstance:
    """Instance ``index`` (>= 0) of ``category`` (one of :data:`CATEGORIES`) for dataset ``seed``
    (>= 0).

    Deterministic in ``(category, index, seed)``. Raises ``ValueError`` for an unknown category or a
    negative index or seed.
    """
    params = sample_params(category, index, seed)
    generator = _GENERATORS[category]
    return FurnitureInstance(
        category=category,
        index=int(index),
        seed=int(seed),
        synset_id=SYNSET_IDS[category],
        symmetry=generator.symmetry(params),
        params=params,
        primitives=_normalised(generator.build(params)),
    )


def generate_many(
    category: str, count: int, seed: int = 0, start: int = 0
) -> list[FurnitureInstance]:
    """Instances ``start .. start + count - 1`` of ``category`` for dataset ``seed``."""
    return [
        generate(category, index, seed)
        for index in range(start, start + _non_negative(count, "count"))
    ]
