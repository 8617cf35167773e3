"""DeepSDF-style SDF samples: values against closed forms (exact path) and an exact box (mesh path),
DeepSDF's proportions and noise scales, determinism."""

import math

import numpy as np
import pytest
import trimesh

from shapes.primitive_sdf import union_sdf
from shapes.primitives import Primitive
from shapes.sdf_samples import (
    NEAR_SURFACE_STDS,
    mesh_sdf,
    mesh_sdf_samples,
    primitive_sdf_samples,
    sample_counts,
    sample_locations,
)

HALF = np.array([0.2, 0.15, 0.1])  # a 0.4 × 0.3 × 0.2 box
BOX = Primitive("box", tuple(HALF))
BOX_MESH = trimesh.creation.box(2 * HALF)


def box_sdf(points, centre, half, rotation=None):
    """Closed form of an oriented box: outside the distance to the box, inside minus the distance to
    the nearest face (``rotation``: box axes as columns, in the points' frame)."""
    local = np.abs((points - centre) @ (np.eye(3) if rotation is None else rotation)) - half
    outside = np.linalg.norm(np.maximum(local, 0.0), axis=1)
    inside = np.minimum(local.max(axis=1), 0.0)
    return outside + inside


def test_a_box_primitive_gets_exact_distances():
    angle = math.radians(30.0)
    rotation = np.array(
        [
            [math.cos(angle), 0.0, math.sin(angle)],
            [0.0, 1.0, 0.0],
            [-math.sin(angle), 0.0, math.cos(angle)],
        ]
    )
    centre = np.array([0.05, -0.02, 0.01])
    box = Primitive("box", tuple(HALF), rotation=tuple(rotation.ravel()), translation=tuple(centre))
    mesh = box.to_mesh()
    samples = primitive_sdf_samples([box], mesh, 5000, seed=0)
    np.testing.assert_allclose(
        samples.sdf, box_sdf(samples.points.astype(np.float64), centre, HALF, rotation), atol=1e-6
    )
    # known offsets: 0.1 outside the +x face's centre, 0.05 inside it, 0.1 beyond a corner along the
    # diagonal
    corner = rotation @ HALF + centre
    diagonal = rotation @ (HALF / np.linalg.norm(HALF))
    known = np.array(
        [
            centre + rotation[:, 0] * (HALF[0] + 0.1),
            centre + rotation[:, 0] * (HALF[0] - 0.05),
            corner + 0.1 * diagonal,
        ]
    )
    np.testing.assert_allclose(union_sdf([box], known), [0.1, -0.05, 0.1], atol=1e-9)


def test_deepsdfs_proportions_and_noise_scales():
    assert sample_counts(20000) == (9400, 1200)  # 2 × 9,400 = 47/50 near the surface, 3/50 uniform
    big = 4 * HALF  # faces large against the noise: edge effects stay small
    mesh = trimesh.creation.box(2 * big)
    samples = primitive_sdf_samples([Primitive("box", tuple(big))], mesh, 20000, seed=1)
    first, second, uniform = (
        samples.points[:9400],
        samples.points[9400:18800],
        samples.points[18800:],
    )
    # the two near blocks perturb the same surface points: their difference has variance σ1² + σ2²
    # per axis
    np.testing.assert_allclose((first - second).std(), math.hypot(*NEAR_SURFACE_STDS), rtol=0.03)
    np.testing.assert_allclose(
        NEAR_SURFACE_STDS, [0.5 * math.sqrt(0.0025), 0.5 * math.sqrt(0.00025)]
    )
    # on a face, |sdf| is the normal component of the noise: E|N(0, σ)| = σ √(2/π)
    np.testing.assert_allclose(
        np.abs(samples.sdf[9400:18800]).mean(),
        NEAR_SURFACE_STDS[1] * math.sqrt(2 / math.pi),
        rtol=0.05,
    )
    radii = np.linalg.norm(uniform, axis=1)
    assert radii.max() <= 1.0 and uniform.shape == (1200, 3)
    # uniform in the ball's volume, not in the radius
    assert abs((radii < 0.5).mean() - 1 / 8) < 0.03
    assert abs((uniform > 0).mean() - 0.5) < 0.05


def test_samples_are_deterministic_in_the_seed():
    one, again = (sample_locations(BOX_MESH, 1000, seed=7) for _ in range(2))
    np.testing.assert_array_equal(one, again)
    assert not np.allclose(one, sample_locations(BOX_MESH, 1000, seed=8))
    a, b = (mesh_sdf_samples(BOX_MESH, 500, seed=3, surface_samples=5000) for _ in range(2))
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.sdf, b.sdf)


def test_a_box_mesh_agrees_with_the_exact_box_including_the_sign():
    samples = mesh_sdf_samples(BOX_MESH, 20000, seed=2, surface_samples=100_000)
    exact = box_sdf(samples.points.astype(np.float64), np.zeros(3), HALF)
    spacing = math.sqrt(BOX_MESH.area / 100_000)  # 0.0023
    assert np.abs(samples.sdf - exact).max() < 2 * spacing + 1e-3
    assert np.abs(samples.sdf - exact).mean() < spacing / 4
    wrong = np.sign(samples.sdf) != np.sign(exact)
    assert wrong.mean() < 1e-3 and (np.abs(exact[wrong]) < spacing).all()
    assert (exact < 0).mean() > 0.2  # both sides are tested


def test_points_beside_a_convex_edge_get_the_outside_sign_far_out():
    """Just inside the plane of the +x face, 0.1 above the top face: the nearest sample often lies
    on the +x face near the edge, whose own normal says "inside"; the summed normals of the nearest
    samples do not."""
    rng = np.random.default_rng(0)
    points = np.stack(
        [
            HALF[0] - rng.uniform(0.0, 0.002, 500),
            np.full(500, HALF[1] + 0.1),
            rng.uniform(-0.08, 0.08, 500),
        ],
        axis=1,
    )
    sdf = mesh_sdf(BOX_MESH, points, surface_samples=50_000, seed=0)
    np.testing.assert_allclose(sdf, box_sdf(points, np.zeros(3), HALF), atol=0.004)
    assert (sdf > 0).all()


def test_an_inward_wound_mesh_flips_every_sign():
    """The documented limitation: the sign comes from the face winding."""
    points = sample_locations(BOX_MESH, 400, seed=4)
    inverted = BOX_MESH.copy()
    inverted.invert()
    outward, inward = (
        mesh_sdf(BOX_MESH, points, 20_000, seed=1),
        mesh_sdf(inverted, points, 20_000, seed=1),
    )
    # beyond the samples' spacing (0.005), where the outward signs are right
    clear = np.abs(outward) > 0.01
    assert clear.mean() > 0.4
    np.testing.assert_array_equal(np.sign(inward[clear]), -np.sign(outward[clear]))
    np.testing.assert_allclose(np.abs(inward), np.abs(outward), atol=0.01)


def test_bad_input_is_refused_with_a_clear_message():
    with pytest.raises(ValueError, match="cannot sample the surface of a mesh with 0 faces"):
        sample_locations(trimesh.Trimesh(), 100, seed=0)
    with pytest.raises(ValueError, match="at least 2"):
        sample_counts(1)
    with pytest.raises(ValueError, match=r"points must be \(N, 3\)"):
        mesh_sdf(BOX_MESH, np.zeros((4, 2)))
