"""Signed distances of the procedural furniture, exactly from its primitives (no mesh, no sampling).

A part is a box or a Y-axis cylinder (:class:`shapes.primitives.Primitive`); a point is taken into
the part's local frame (``local = R^T (x - t)``, R row-major local → object) and the closed forms
are

* box, half extents ``h``: ``q = |local| - h``; ``d = ‖max(q, 0)‖ + min(max_i q_i, 0)``;
* cylinder, radius ``r``, half height ``h`` (axis local +Y): ``q = (‖local_xz‖ - r, |local_y| -
  h)``, then the same formula in 2-D.

An object is the union of its parts: ``d = min_k d_k``. That is the exact Euclidean distance outside
the object (positive) and on its surface (zero); inside (negative) it is the distance to the nearest
part's boundary, which can be smaller in magnitude than the distance to the union's boundary where
parts overlap. The cylinders are true cylinders, while
:meth:`shapes.furniture.FurnitureInstance.mesh` tessellates them into prisms (``DEFAULT_SECTIONS`` =
48 sections: the mesh lies up to ``r (1 - cos(π/48)) ≈ 0.2 % r`` inside the true surface).

Units and frame: the points' frame, the canonical object frame of the instance (unit bbox diagonal).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from shapes.primitives import BOX, Primitive


def primitive_sdf(primitive: Primitive, points: np.ndarray) -> np.ndarray:
    """(N,) signed distance of (N, 3) object-frame ``points`` to one part (negative inside)."""
    local = (
        np.asarray(points, dtype=np.float64) - primitive.translation_vector
    ) @ primitive.rotation_matrix
    if primitive.kind == BOX:
        q = np.abs(local) - np.asarray(primitive.size)
    else:
        radius, half_height = primitive.size
        q = np.stack(
            [np.linalg.norm(local[:, [0, 2]], axis=1) - radius, np.abs(local[:, 1]) - half_height],
            1,
        )
    return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)


def union_sdf(primitives: Sequence[Primitive], points: np.ndarray) -> np.ndarray:
    """(N,) signed distance of (N, 3) ``points`` to the union of ``primitives`` (see the module
    docstring)."""
    if len(primitives) == 0:
        raise ValueError("union_sdf needs at least one primitive")
    return np.min([primitive_sdf(primitive, points) for primitive in primitives], axis=0)
