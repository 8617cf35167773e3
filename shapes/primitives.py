"""Solid primitives (boxes and cylinders) from which the procedural furniture is assembled.

A :class:`Primitive` is one convex solid part given in an *object frame* by a local shape, a
rotation ``R`` (local -> object) and a translation ``t`` (the part's centre in the object frame): a
local point ``p`` is at ``R @ p + t`` in the object frame. The local shapes are

* ``"box"``: ``size = (hx, hy, hz)``, the half extents, i.e. the local solid ``|p_i| <= size[i]``;
* ``"cylinder"``: ``size = (radius, half_height)``, axis along local +Y, i.e. the local solid
  ``p_x**2 + p_z**2 <= radius**2`` and ``|p_y| <= half_height``.

Both local solids are symmetric under the reflections of their local axes, which
:meth:`Primitive.mirrored` relies on. The parameters are kept exactly (as tuples of floats) so that
distances to the solids can be computed in closed form; :meth:`Primitive.to_mesh` only tessellates
them for rendering.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import trimesh

BOX = "box"
CYLINDER = "cylinder"
KINDS = (BOX, CYLINDER)
SIZE_LENGTHS = {BOX: 3, CYLINDER: 2}
IDENTITY_ROTATION = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
DEFAULT_SECTIONS = 48
_ORTHONORMAL_TOLERANCE = 1e-6
_IDENTITY = np.eye(3)
# trimesh's cylinder has its axis along local Z; this proper rotation takes Z to +Y: (x, y, z) ->
# (x, z, -y).
_Z_TO_Y = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def _float_tuple(values, name: str, length: int) -> tuple[float, ...]:
    """``values`` flattened to a tuple of ``length`` finite floats; ``ValueError`` naming ``name``
    otherwise."""
    array = np.asarray(values, dtype=float).ravel()
    if array.shape != (length,):
        raise ValueError(f"{name} must have {length} values, got {array.size}")
    result = tuple(array.tolist())
    if not all(map(math.isfinite, result)):
        raise ValueError(f"{name} must be finite, got {result}")
    return result


@dataclass(frozen=True)
class Primitive:
    """One solid part: a box or a Y-axis cylinder placed in the object frame by a rotation and a
    centre.

    Attributes:
        kind: ``"box"`` or ``"cylinder"``.
        size: box ``(hx, hy, hz)`` half extents; cylinder ``(radius, half_height)`` (axis local +Y).
            All > 0.
        rotation: 9 floats, the row-major 3x3 proper rotation from the local frame to the object
            frame.
        translation: 3 floats, the part's centre in the object frame.
        part: free-form semantic label of the part (``"seat"``, ``"leg"``, ...); not used
            geometrically.

    Any array-likes of the right length are accepted and stored as tuples of Python floats, so
    primitives are hashable and compare by value. Invalid values raise ``ValueError`` naming the
    field.
    """

    kind: str
    size: tuple[float, ...]
    rotation: tuple[float, ...] = IDENTITY_ROTATION
    translation: tuple[float, ...] = (0.0, 0.0, 0.0)
    part: str = ""

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {self.kind!r}")
        size = _float_tuple(self.size, "size", SIZE_LENGTHS[self.kind])
        if min(size) <= 0.0:
            raise ValueError(f"size must be positive, got {size}")
        rotation = _float_tuple(self.rotation, "rotation", 9)
        matrix = np.array(rotation).reshape(3, 3)
        a, b, c, d, e, f, g, h, k = (
            rotation  # the determinant in plain floats (np.linalg.det is slow)
        )
        determinant = a * (e * k - f * h) - b * (d * k - f * g) + c * (d * h - e * g)
        if (
            np.abs(matrix @ matrix.T - _IDENTITY).max() > _ORTHONORMAL_TOLERANCE
            or determinant <= 0.0
        ):
            raise ValueError(
                f"rotation must be an orthonormal matrix with determinant +1, got {rotation}"
            )
        object.__setattr__(self, "size", size)
        object.__setattr__(self, "rotation", rotation)
        object.__setattr__(self, "translation", _float_tuple(self.translation, "translation", 3))

    @property
    def rotation_matrix(self) -> np.ndarray:
        """(3, 3) rotation, local frame -> object frame (a fresh array)."""
        return np.reshape(np.array(self.rotation), (3, 3))

    @property
    def translation_vector(self) -> np.ndarray:
        """(3,) centre of the part in the object frame (a fresh array)."""
        return np.array(self.translation)

    @property
    def transform(self) -> np.ndarray:
        """(4, 4) homogeneous rigid transform, local frame -> object frame."""
        matrix = np.eye(4)
        matrix[:3, :3] = self.rotation_matrix
        matrix[:3, 3] = self.translation
        return matrix

    def to_mesh(self, sections: int = DEFAULT_SECTIONS) -> trimesh.Trimesh:
        """The part's surface as a closed triangle mesh in the object frame.

        Built from ``trimesh.creation.box`` / ``trimesh.creation.cylinder``; a cylinder is a prism
        over a regular ``sections``-gon inscribed in its circle, with a vertex on the local +X axis,
        so for ``sections`` divisible by 4 its bounds along its local axes are exact. Vertices are
        not merged.
        """
        vertices, faces = self._tessellation(sections)
        return trimesh.Trimesh(vertices=vertices, faces=faces.copy(), process=False)

    def _tessellation(self, sections: int) -> tuple[np.ndarray, np.ndarray]:
        """(V, 3) vertices in the object frame and read-only (F, 3) faces of :meth:`to_mesh`."""
        unit_vertices, faces = _unit_mesh(self.kind, int(sections))
        scale = self.size if self.kind == BOX else (self.size[0], self.size[1], self.size[0])
        return (unit_vertices * scale) @ self.rotation_matrix.T + self.translation_vector, faces

    def scaled(self, factor: float, offset: Sequence[float] = (0.0, 0.0, 0.0)) -> Primitive:
        """The primitive after the similarity ``x -> factor * (x - offset)`` of the object frame.

        Args:
            factor: positive scale factor.
            offset: (3,) point of the object frame mapped to the origin.
        """
        if not (math.isfinite(factor) and factor > 0.0):
            raise ValueError(f"factor must be positive and finite, got {factor}")
        translation = factor * (self.translation_vector - _float_tuple(offset, "offset", 3))
        return Primitive(
            self.kind, tuple(factor * s for s in self.size), self.rotation, translation, self.part
        )

    def transformed(self, rotation, translation: Sequence[float] = (0.0, 0.0, 0.0)) -> Primitive:
        """The primitive after the rigid motion ``x -> rotation @ x + translation`` of the object
        frame.

        Args:
            rotation: (3, 3) proper rotation.
            translation: (3,) translation.
        """
        matrix = np.reshape(_float_tuple(rotation, "rotation", 9), (3, 3))
        return Primitive(
            self.kind,
            self.size,
            matrix @ self.rotation_matrix,
            matrix @ self.translation_vector + _float_tuple(translation, "translation", 3),
            self.part,
        )

    def mirrored(self, axis: int) -> Primitive:
        """The mirror image of the part in the object frame's plane ``x[axis] = 0``.

        The reflection ``M`` is not a rotation, but the local solid is symmetric under the same
        reflection of its local frame, so the image is the primitive with rotation ``M R M`` and
        centre ``M t``.
        """
        if axis not in (0, 1, 2):
            raise ValueError(f"axis must be 0, 1 or 2, got {axis!r}")
        reflection = np.eye(3)
        reflection[axis, axis] = -1.0
        rotation = reflection @ self.rotation_matrix @ reflection
        return Primitive(
            self.kind, self.size, rotation, reflection @ self.translation_vector, self.part
        )

    def support(self, direction: Sequence[float]) -> float:
        """``max <x, direction>`` over the points ``x`` of the solid (its support function, exact).

        Args:
            direction: (3,) direction in the object frame, any length.
        """
        direction = np.asarray(_float_tuple(direction, "direction", 3))
        local = self.rotation_matrix.T @ direction
        centre = float(self.translation_vector @ direction)
        if self.kind == BOX:
            return centre + float(np.abs(local) @ self.size)
        radius, half_height = self.size
        return centre + half_height * abs(local[1]) + radius * math.hypot(local[0], local[2])


@lru_cache(maxsize=16)
def _unit_mesh(kind: str, sections: int) -> tuple[np.ndarray, np.ndarray]:
    """Read-only (V, 3) vertices and (F, 3) faces of the unit local solid (size all ones) of
    ``kind``."""
    if kind == BOX:
        mesh = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
        vertices = np.array(mesh.vertices)
    else:
        if sections < 3:
            raise ValueError(f"sections must be at least 3, got {sections}")
        mesh = trimesh.creation.cylinder(radius=1.0, height=2.0, sections=sections)
        vertices = np.array(mesh.vertices) @ _Z_TO_Y.T
    faces = np.array(mesh.faces)
    vertices.flags.writeable = False
    faces.flags.writeable = False
    return vertices, faces


def box(
    half_extents: Sequence[float],
    centre: Sequence[float] = (0.0, 0.0, 0.0),
    rotation=None,
    part: str = "",
) -> Primitive:
    """A box of (3,) ``half_extents`` centred at (3,) ``centre``, rotated by (3, 3) ``rotation``
    (default I)."""
    return Primitive(
        BOX, half_extents, IDENTITY_ROTATION if rotation is None else rotation, centre, part
    )


def cylinder(
    radius: float,
    half_height: float,
    centre: Sequence[float] = (0.0, 0.0, 0.0),
    rotation=None,
    part: str = "",
) -> Primitive:
    """A cylinder centred at (3,) ``centre`` whose axis is the image of +Y under ``rotation``
    (default I)."""
    rotation = IDENTITY_ROTATION if rotation is None else rotation
    return Primitive(CYLINDER, (radius, half_height), rotation, centre, part)


def axis_rotation(axis: Sequence[float], angle: float) -> np.ndarray:
    """(3, 3) right-handed rotation by ``angle`` radians about the (3,) ``axis`` (any non-zero
    length)."""
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    cross = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + math.sin(angle) * cross + (1.0 - math.cos(angle)) * (cross @ cross)


def rotation_from_y(direction: Sequence[float]) -> np.ndarray:
    """(3, 3) shortest-arc rotation taking +Y to the (3,) unit vector along ``direction``."""
    direction = np.asarray(direction, dtype=float)
    direction = direction / np.linalg.norm(direction)
    axis = np.cross((0.0, 1.0, 0.0), direction)
    sine = float(np.linalg.norm(axis))
    if sine < 1e-12:
        return np.eye(3) if direction[1] > 0.0 else np.diag([1.0, -1.0, -1.0])
    return axis_rotation(axis, math.atan2(sine, float(direction[1])))


def strut(
    kind: str, start: Sequence[float], end: Sequence[float], thickness: float, part: str = ""
) -> Primitive:
    """A box or cylinder whose local +Y axis runs from (3,) ``start`` to (3,) ``end`` (its end
    faces' centres).

    Args:
        kind: ``"box"`` (square cross-section of half width ``thickness``) or ``"cylinder"`` (radius
            ``thickness``).
        start, end: the end points in the object frame.
        thickness: half width or radius.
    """
    start, end = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    half_length = float(np.linalg.norm(end - start)) / 2.0
    size = (thickness, half_length, thickness) if kind == BOX else (thickness, half_length)
    return Primitive(kind, size, rotation_from_y(end - start), (start + end) / 2.0, part)


def primitives_to_mesh(
    primitives: Iterable[Primitive], sections: int = DEFAULT_SECTIONS
) -> trimesh.Trimesh:
    """The parts' meshes concatenated into one mesh in the object frame (a union by concatenation).

    The parts may overlap, so the result is generally not watertight. Vertices are not merged; the
    vertices and faces of part ``i`` follow those of part ``i - 1``.
    """
    parts = [primitive._tessellation(sections) for primitive in primitives]
    if not parts:
        raise ValueError("primitives must not be empty")
    offsets = np.cumsum([0] + [len(vertices) for vertices, _ in parts[:-1]])
    vertices = np.concatenate([vertices for vertices, _ in parts])
    faces = np.concatenate(
        [faces + offset for (_, faces), offset in zip(parts, offsets, strict=True)]
    )
    return trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
