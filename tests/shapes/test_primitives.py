"""Tests of shapes.primitives against closed-form geometry."""

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from shapes.primitives import (
    Primitive,
    axis_rotation,
    box,
    cylinder,
    primitives_to_mesh,
    rotation_from_y,
    strut,
)

# Quarter turn about +Z, written out: x -> y, y -> -x.
QUARTER_Z = ((0.0, -1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, 1.0))
# An arbitrary proper rotation (orthonormal rows, determinant +1).
GENERIC = np.array([[0.36, 0.48, -0.8], [-0.8, 0.6, 0.0], [0.48, 0.64, 0.6]])


def _same_point_sets(a, b, atol=1e-12):
    """True if every point of a has a point of b within atol and vice versa."""
    return cKDTree(b).query(a)[0].max() <= atol and cKDTree(a).query(b)[0].max() <= atol


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"kind": "sphere", "size": (1.0,)}, "kind"),
        ({"kind": "box", "size": (1.0, 1.0)}, "size"),
        ({"kind": "cylinder", "size": (1.0, 1.0, 1.0)}, "size"),
        ({"kind": "box", "size": (1.0, 0.0, 1.0)}, "size"),
        ({"kind": "cylinder", "size": (-1.0, 1.0)}, "size"),
        ({"kind": "box", "size": (1.0, float("nan"), 1.0)}, "size"),
        ({"kind": "box", "size": (1, 1, 1), "rotation": (1.0,) * 8}, "rotation"),
        ({"kind": "box", "size": (1, 1, 1), "rotation": 2.0 * np.eye(3)}, "rotation"),
        (
            {"kind": "box", "size": (1, 1, 1), "rotation": [[1, 0.1, 0], [0, 1, 0], [0, 0, 1]]},
            "rotation",
        ),
        ({"kind": "box", "size": (1, 1, 1), "rotation": np.diag([1.0, 1.0, -1.0])}, "rotation"),
        ({"kind": "box", "size": (1, 1, 1), "translation": (0.0, 0.0)}, "translation"),
        (
            {"kind": "box", "size": (1, 1, 1), "translation": (0.0, float("inf"), 0.0)},
            "translation",
        ),
    ],
)
def test_invalid_primitives_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        Primitive(**kwargs)


def test_fields_are_float_tuples_and_primitives_compare_by_value():
    a = Primitive("box", np.array([1, 2, 3]), np.array(QUARTER_Z), np.array([4, 5, 6]), "seat")
    b = Primitive(
        "box", [1.0, 2.0, 3.0], [v for row in QUARTER_Z for v in row], (4.0, 5.0, 6.0), "seat"
    )
    assert a == b and hash(a) == hash(b)
    assert a.size == (1.0, 2.0, 3.0) and all(type(v) is float for v in a.rotation + a.translation)
    np.testing.assert_array_equal(a.rotation_matrix, np.array(QUARTER_Z))
    np.testing.assert_array_equal(a.translation_vector, [4.0, 5.0, 6.0])
    expected = np.array([[0, -1, 0, 4], [1, 0, 0, 5], [0, 0, 1, 6], [0, 0, 0, 1]], dtype=float)
    np.testing.assert_array_equal(a.transform, expected)
    with pytest.raises(AttributeError):
        a.size = (1.0, 1.0, 1.0)


def test_box_mesh_volume_and_bounds_are_exact():
    half = np.array([0.5, 1.25, 2.0])
    centre = np.array([1.0, -2.0, 3.0])
    mesh = box(half, centre).to_mesh()
    assert mesh.is_watertight
    assert mesh.volume == pytest.approx(8.0 * half.prod(), rel=1e-12)
    np.testing.assert_allclose(mesh.bounds, [centre - half, centre + half], atol=1e-12)
    # A quarter turn about Z swaps the x and y extents.
    turned = box(half, centre, QUARTER_Z).to_mesh()
    swapped = half[[1, 0, 2]]
    np.testing.assert_allclose(turned.bounds, [centre - swapped, centre + swapped], atol=1e-12)
    assert turned.volume == pytest.approx(8.0 * half.prod(), rel=1e-12)


@pytest.mark.parametrize("sections", [8, 48])
def test_cylinder_mesh_bounds_and_prism_volume(sections):
    radius, half_height, centre = 0.3, 0.7, np.array([0.1, 0.2, -0.4])
    mesh = cylinder(radius, half_height, centre).to_mesh(sections)
    assert mesh.is_watertight
    # Axis along +Y, a vertex on +X: with sections divisible by 4 the bounds are those of the
    # cylinder.
    extent = np.array([radius, half_height, radius])
    np.testing.assert_allclose(mesh.bounds, [centre - extent, centre + extent], atol=1e-12)
    # The prism over the inscribed regular polygon: area n/2 r^2 sin(2 pi / n).
    polygon = sections / 2.0 * radius**2 * math.sin(2.0 * math.pi / sections)
    assert mesh.volume == pytest.approx(polygon * 2.0 * half_height, rel=1e-12)
    # Lying along X (the quarter turn about Z takes +Y to -X).
    lying = cylinder(radius, half_height, centre, QUARTER_Z).to_mesh(sections)
    extent = np.array([half_height, radius, radius])
    np.testing.assert_allclose(lying.bounds, [centre - extent, centre + extent], atol=1e-12)


def test_scaled_matches_hand_computed_similarity():
    part = box((1.0, 2.0, 3.0), (1.0, 2.0, 3.0), QUARTER_Z, part="top")
    scaled = part.scaled(2.0, (1.0, 0.0, -1.0))
    # 2 * ((1, 2, 3) - (1, 0, -1)) = (0, 4, 8)
    assert scaled == box((2.0, 4.0, 6.0), (0.0, 4.0, 8.0), QUARTER_Z, part="top")
    assert cylinder(0.5, 1.5, (1.0, 1.0, 1.0)).scaled(0.5, (1.0, 1.0, 1.0)) == cylinder(0.25, 0.75)
    # The tessellation follows the similarity exactly.
    tilted = cylinder(0.5, 1.5, (1.0, -1.0, 2.0), GENERIC)
    np.testing.assert_allclose(
        tilted.scaled(3.0, (0.5, 0.5, 0.5)).to_mesh().vertices,
        3.0 * (tilted.to_mesh().vertices - 0.5),
        atol=1e-12,
    )
    for factor in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="factor"):
            part.scaled(factor)


def test_transformed_and_mirrored_move_the_surface():
    part = cylinder(0.2, 0.9, (0.3, -0.1, 0.5), GENERIC)
    vertices = part.to_mesh().vertices
    rotation, translation = axis_rotation((1.0, 2.0, 3.0), 0.7), np.array([1.0, 2.0, 3.0])
    moved = part.transformed(rotation, translation)
    np.testing.assert_allclose(
        moved.to_mesh().vertices, vertices @ rotation.T + translation, atol=1e-12
    )
    for axis in range(3):
        reflection = np.ones(3)
        reflection[axis] = -1.0
        for solid in (part, box((0.1, 0.2, 0.3), (0.3, -0.1, 0.5), GENERIC)):
            image = solid.mirrored(axis)
            assert np.linalg.det(image.rotation_matrix) == pytest.approx(1.0)
            assert _same_point_sets(image.to_mesh().vertices, solid.to_mesh().vertices * reflection)
    with pytest.raises(ValueError, match="axis"):
        part.mirrored(3)


def test_support_function_is_the_maximum_over_the_solid():
    directions = np.random.default_rng(0).normal(size=(20, 3))
    solid_box = box((0.1, 0.2, 0.3), (0.3, -0.1, 0.5), GENERIC)
    tube = cylinder(0.2, 0.9, (0.3, -0.1, 0.5), GENERIC)
    box_vertices, tube_vertices = solid_box.to_mesh().vertices, tube.to_mesh(720).vertices
    for direction in directions:
        # A box's support is attained at a vertex; a fine polygon approaches the cylinder from
        # inside.
        assert solid_box.support(direction) == pytest.approx(
            (box_vertices @ direction).max(), abs=1e-12
        )
        polygon = (tube_vertices @ direction).max()
        assert polygon <= tube.support(direction) + 1e-12
        assert polygon == pytest.approx(
            tube.support(direction), abs=1e-5 * np.linalg.norm(direction)
        )


def test_rotations_and_struts():
    np.testing.assert_allclose(
        axis_rotation((0.0, 0.0, 2.0), math.pi / 2.0), np.array(QUARTER_Z), atol=1e-15
    )
    for direction in [(0.0, 1.0, 0.0), (0.0, -3.0, 0.0), (1.0, -2.0, 0.5), (-1.0, 0.0, 0.0)]:
        rotation = rotation_from_y(direction)
        np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(rotation) == pytest.approx(1.0)
        np.testing.assert_allclose(
            rotation[:, 1], np.array(direction) / np.linalg.norm(direction), atol=1e-12
        )
    start, end = np.array([0.1, 1.0, -0.2]), np.array([0.4, 0.0, 0.2])
    for kind in ("box", "cylinder"):
        leg = strut(kind, start, end, 0.05, part="leg")
        axis = leg.rotation_matrix[:, 1] * leg.size[1]
        np.testing.assert_allclose(
            [leg.translation_vector - axis, leg.translation_vector + axis], [start, end], atol=1e-12
        )
        assert leg.size[0] == 0.05 and leg.part == "leg"


def test_primitives_to_mesh_concatenates_parts():
    parts = [
        box((0.5, 0.5, 0.5)),
        cylinder(0.25, 1.0, (2.0, 0.0, 0.0)),
        box((0.1, 0.1, 0.1), (0, 3, 0)),
    ]
    mesh = primitives_to_mesh(parts, sections=16)
    singles = [part.to_mesh(16) for part in parts]
    assert len(mesh.vertices) == sum(len(m.vertices) for m in singles)
    assert len(mesh.faces) == sum(len(m.faces) for m in singles)
    assert mesh.volume == pytest.approx(sum(m.volume for m in singles), rel=1e-12)
    np.testing.assert_allclose(mesh.bounds, [[-0.5, -1.0, -0.5], [2.25, 3.1, 0.5]], atol=1e-12)
    with pytest.raises(ValueError, match="empty"):
        primitives_to_mesh([])
