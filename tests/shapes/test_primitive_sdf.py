"""shapes.primitive_sdf against distances to the parts' meshes (dense surface samples, face
planes)."""

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from shapes.furniture import generate
from shapes.primitive_sdf import primitive_sdf, union_sdf
from shapes.primitives import axis_rotation, box, cylinder

SAMPLES = 400_000  # surface samples: the nearest one is within ~1e-3 of the true closest point


def surface_distance(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """Reference: distance to the nearest of SAMPLES points sampled on the mesh's surface."""
    samples, _ = trimesh.sample.sample_surface(mesh, SAMPLES, seed=0)
    return cKDTree(samples).query(points)[0]


def convex_signed_distance(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """Reference for a closed convex mesh: the surface distance, negative behind every face
    plane."""
    planes = np.einsum("fk,fk->f", mesh.face_normals, mesh.triangles[:, 0])
    inside = np.all(points @ mesh.face_normals.T <= planes, axis=1)
    return np.where(inside, -1.0, 1.0) * surface_distance(mesh, points)


@pytest.fixture
def points():
    return np.random.default_rng(0).uniform(-0.6, 0.6, size=(400, 3))


def test_rotated_box_matches_its_mesh(points):
    part = box(
        (0.2, 0.1, 0.3), centre=(0.05, -0.1, 0.02), rotation=axis_rotation((1.0, 2.0, 0.5), 0.7)
    )
    np.testing.assert_allclose(
        primitive_sdf(part, points), convex_signed_distance(part.to_mesh(), points), atol=2e-3
    )


def test_cylinder_matches_a_finely_tessellated_mesh(points):
    part = cylinder(
        0.15, 0.25, centre=(0.0, 0.05, -0.1), rotation=axis_rotation((0.0, 0.0, 1.0), 0.4)
    )
    reference = convex_signed_distance(part.to_mesh(sections=256), points)
    np.testing.assert_allclose(primitive_sdf(part, points), reference, atol=2e-3)


def test_chair_is_zero_on_its_surface_and_the_mesh_distance_outside():
    """The concatenated parts' mesh also has faces inside other parts: none of its points lies
    outside."""
    chair = generate("chair", 3)
    mesh = chair.mesh()
    on_surface, _ = trimesh.sample.sample_surface(mesh, 500, seed=0)
    # the tessellated cylinders lie up to 0.2 % of a radius inside the true ones
    values = union_sdf(chair.primitives, on_surface)
    assert values.max() < 2e-3 and np.median(np.abs(values)) < 1e-6
    outside = np.random.default_rng(1).normal(size=(300, 3))
    # beyond the 0.5 bounding sphere
    outside = outside / np.linalg.norm(outside, axis=1, keepdims=True) * 0.7
    np.testing.assert_allclose(
        union_sdf(chair.primitives, outside), surface_distance(mesh, outside), atol=3e-3
    )


def test_union_needs_a_part():
    with pytest.raises(ValueError, match="at least one"):
        union_sdf([], np.zeros((1, 3)))
