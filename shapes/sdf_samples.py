"""DeepSDF-style signed-distance samples of one shape, in the canonical object frame.

**Where the points are** (DeepSDF's preprocessing, rescaled): of ``count`` points, 47/50 lie near
the surface and 3/50 are uniform. The near ones are ``count · 47/50 // 2`` points sampled on the
mesh surface (area weighted), each perturbed twice by isotropic Gaussian noise, once per standard
deviation of :data:`NEAR_SURFACE_STDS`. DeepSDF gives the two noises as variances 0.0025 and 0.00025
for shapes normalised into the unit sphere (its published preprocessing code defaults to 0.005 and
0.0005 instead); our canonical objects lie within radius 0.5 (half the unit bbox diagonal), so
lengths scale by 0.5 and variances by 0.25: standard deviations ``0.5 · √0.0025 = 0.025`` and ``0.5
· √0.00025 ≈ 0.0079``. The uniform points fill the ball of radius 1 (:data:`UNIFORM_RADIUS`), the
canonical sphere on which the cameras sit (DeepSDF fills the cube bounding its unit sphere); a
sphere tracer starts there, so the field is trained out to it.

Layout of the arrays: the first half of the near points (standard deviation 0.025), then the second
half (0.0079, the same surface points in the same order), then the uniform points.

**Signed distances**:

* :func:`primitive_sdf_samples`, the procedural furniture: exact, from the parts
  (:func:`shapes.primitive_sdf.union_sdf`); the surface points come from the instance's mesh, whose
  faces include those of parts inside other parts (about 6 % of a chair's area), as DeepSDF samples
  every face of its meshes.
* :func:`mesh_sdf_samples`, any triangle mesh (ShapeNet): :func:`mesh_sdf`, the distance to the
  nearest of ``surface_samples`` dense surface points (a ``scipy.spatial.cKDTree``), negative where
  ``(x − nearest) · n < 0`` with ``n`` the sum of the face normals of the 11 samples nearest to
  ``x``. On a flat face that is the face's normal; at an edge it approximates the edge's
  pseudo-normal: signing by the nearest sample's own face normal alone gets points wrong in thin
  slabs along the planes of the faces meeting at a convex edge, out to any distance (a box: 0.03 %
  of the samples, up to 0.033 from the surface), while the summed normals leave wrong signs only
  within the samples' spacing of the surface (≤ 0.0008 on the box;
  tests/shapes/test_sdf_samples.py). The distance overestimates the true one by about the spacing,
  ``√(area / surface_samples)`` (0.002 for a chair at the default 250,000). The sign assumes a
  closed mesh with consistently outward-wound faces: faces wound inwards, open surfaces, and inner
  or intersecting parts (all common in ShapeNet, which is not watertight) give wrong signs around
  them; DeepSDF instead drops points whose 11 nearest samples (taken from renderings, which see no
  inner faces) disagree.

Every function is deterministic in its ``seed``. :class:`SDFSamples` hold float32 arrays.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from shapes.primitive_sdf import union_sdf
from shapes.primitives import Primitive

NEAR_SURFACE_FRACTION = 47 / 50
"""DeepSDF's share of near-surface points; the rest are uniform."""
DEEPSDF_VARIANCES = (0.0025, 0.00025)
"""DeepSDF's two near-surface noise variances, for shapes in the unit sphere."""
OBJECT_RADIUS = 0.5
"""Canonical objects lie within this radius of the origin (half the unit bbox diagonal)."""
NEAR_SURFACE_STDS = tuple(OBJECT_RADIUS * math.sqrt(variance) for variance in DEEPSDF_VARIANCES)
"""(0.025, 0.0079…): DeepSDF's noise standard deviations scaled from its unit sphere to radius
0.5."""
UNIFORM_RADIUS = 1.0
"""The uniform points fill the ball of this radius (the canonical camera sphere)."""
Seed = int | np.random.SeedSequence
"""A seed: an integer, or a ``numpy.random.SeedSequence`` (e.g. one spawned from an integer)."""
SURFACE_SAMPLES = 250_000
"""Default number of dense surface points :func:`mesh_sdf` measures distances to."""
SIGN_NEIGHBOURS = 11
""":func:`mesh_sdf` signs a point by the summed face normals of this many nearest surface samples
(DeepSDF's vote count)."""


@dataclass(frozen=True)
class SDFSamples:
    """Points and their signed distances, canonical object frame and units.

    Attributes:
        points: (S, 3) float32, in the layout of the module docstring.
        sdf: (S,) float32, negative inside.
    """

    points: np.ndarray
    sdf: np.ndarray


def sample_counts(count: int) -> tuple[int, int]:
    """``(surface points, uniform points)`` of ``count`` samples: ``count = 2 · surface +
    uniform``."""
    if count < 2:
        raise ValueError(f"SDF sample count must be at least 2, got {count}")
    surface = int(count * NEAR_SURFACE_FRACTION) // 2
    return surface, count - 2 * surface


def sample_locations(mesh: trimesh.Trimesh, count: int, seed: Seed) -> np.ndarray:
    """(count, 3) float64 points around ``mesh`` in the layout of the module docstring."""
    surface, uniform = sample_counts(count)
    rng = np.random.default_rng(seed)
    on_surface, _ = trimesh.sample.sample_surface(_checked(mesh), surface, seed=rng)
    near = [on_surface + rng.normal(0.0, std, on_surface.shape) for std in NEAR_SURFACE_STDS]
    directions = rng.normal(size=(uniform, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    radii = UNIFORM_RADIUS * rng.random(uniform) ** (1.0 / 3.0)  # uniform in volume
    return np.concatenate([*near, directions * radii[:, None]])


def primitive_sdf_samples(
    primitives: Sequence[Primitive], mesh: trimesh.Trimesh, count: int, seed: Seed
) -> SDFSamples:
    """``count`` samples of the union of ``primitives`` with exact signed distances; the
    near-surface points are perturbed from points on ``mesh`` (the primitives' tessellation,
    :meth:`FurnitureInstance.mesh`)."""
    points = sample_locations(mesh, count, seed)
    return SDFSamples(points.astype(np.float32), union_sdf(primitives, points).astype(np.float32))


def mesh_sdf_samples(
    mesh: trimesh.Trimesh, count: int, seed: Seed, surface_samples: int = SURFACE_SAMPLES
) -> SDFSamples:
    """``count`` samples of a triangle mesh with :func:`mesh_sdf`'s signed distances (its
    limitations apply)."""
    sequence = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
    locations_seed, surface_seed = sequence.spawn(2)
    points = sample_locations(mesh, count, locations_seed)
    sdf = mesh_sdf(mesh, points, surface_samples, surface_seed)
    return SDFSamples(points.astype(np.float32), sdf.astype(np.float32))


def mesh_sdf(
    mesh: trimesh.Trimesh,
    points: np.ndarray,
    surface_samples: int = SURFACE_SAMPLES,
    seed: Seed = 0,
) -> np.ndarray:
    """(N,) approximate signed distances of (N, 3) ``points`` to ``mesh`` (same frame): the distance
    to the nearest of ``surface_samples`` area-weighted surface points, negative where the point
    lies behind it, seen along the summed face normals of the :data:`SIGN_NEIGHBOURS` samples
    nearest to the point (the module docstring's limitations)."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"mesh_sdf points must be (N, 3), got {points.shape}")
    surface, faces = trimesh.sample.sample_surface(_checked(mesh), surface_samples, seed=seed)
    distance, nearest = cKDTree(surface).query(points, k=min(SIGN_NEIGHBOURS, surface_samples))
    distance, nearest = distance.reshape(len(points), -1), nearest.reshape(len(points), -1)
    # (N, 3), about the pseudo-normal at edges
    normal = mesh.face_normals[faces[nearest]].sum(axis=1)
    side = np.einsum("ij,ij->i", points - surface[nearest[:, 0]], normal)
    return np.where(side < 0.0, -distance[:, 0], distance[:, 0])


def _checked(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """``mesh`` if it has faces of non-zero area to sample, else a ``ValueError`` saying so."""
    if len(mesh.faces) == 0 or not mesh.area > 0.0:
        raise ValueError(
            f"shapes.sdf_samples: cannot sample the surface of a mesh with {len(mesh.faces)} faces "
            f"and area {float(mesh.area) if len(mesh.faces) else 0.0:g}"
        )
    return mesh
