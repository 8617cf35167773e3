"""Tests of the procedural furniture dataset against independent geometric checks.

Parts are told apart by their ``Primitive.part`` labels; everything else is measured on the meshes.
"""

import math
import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from shapes import furniture
from shapes.furniture import (
    CATEGORIES,
    SYMMETRIES,
    SYNSET_IDS,
    FurnitureInstance,
    generate,
    generate_many,
    sample_params,
)
from shapes.furniture_parts import corner_legs, floor_leg

COUNT = 1000
REPO = Path(__file__).resolve().parents[2]
FLOOR_PARTS = {
    "chair": {"leg", "foot", "base"},
    "table": {"leg", "foot", "base"},
    "cabinet": {"leg", "plinth"},
    "display": {"foot", "base"},
}
HIGHEST_PARTS = {
    "chair": {"back"},
    "table": {"top"},
    "cabinet": {"top"},
    "display": {"panel", "back"},
}
VARIANTS = {
    "chair": {
        "legs": {"straight", "splayed", "pedestal"},
        "leg_profile": {"round", "square"},
        "base": {"star", "disc"},
        "back": {"solid", "slatted"},
        "arms": {"none", "armrests"},
    },
    "table": {
        "top": {"rectangular", "square", "round"},
        "base": {"four_legs", "pedestal", "trestle"},
        "legs": {"straight", "splayed"},
        "apron": {"none", "apron"},
        "pedestal_base": {"disc", "cross"},
    },
    "cabinet": {
        "support": {"plinth", "legs"},
        "front": {"doors", "drawers", "doors_and_drawers"},
        "handle": {"bar", "knob"},
        "columns": {1, 2, 3},
    },
    "display": {"stand": {"neck", "two_feet", "slab"}, "base_shape": {"rectangular", "round"}},
}


def _turn_up(points, angle):
    """points (N, 3) turned by angle (radians) about +Y, right-handed: +Z goes to +X for angle = pi
    / 2."""
    c, s = math.cos(angle), math.sin(angle)
    return points @ np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]).T


def _distance_to_surface(points, mesh, pairs_per_chunk=400_000):
    """(N,) exact distances from points (N, 3) to the triangles of mesh (brute force)."""
    triangles = mesh.triangles
    per_chunk = max(1, pairs_per_chunk // len(triangles))
    distances = []
    for start in range(0, len(points), per_chunk):
        chunk = points[start : start + per_chunk]
        queries = np.repeat(chunk, len(triangles), axis=0)
        candidates = np.broadcast_to(triangles, (len(chunk), *triangles.shape)).reshape(-1, 3, 3)
        closest = trimesh.triangles.closest_point(candidates, queries)
        distances.append(
            np.linalg.norm(closest - queries, axis=1).reshape(len(chunk), -1).min(axis=1)
        )
    return np.concatenate(distances)


def _deviation_after_turn(mesh, angle, count=300):
    """Largest distance from the turned surface samples of mesh to the unturned mesh."""
    samples = trimesh.sample.sample_surface(mesh, count, seed=1)[0]
    return _distance_to_surface(_turn_up(samples, angle), mesh).max()


def _inside(primitive, points, tolerance=1e-9):
    """(N,) whether points (N, 3) lie in the closed solid of primitive, written out
    independently."""
    local = (points - primitive.translation_vector) @ primitive.rotation_matrix
    if primitive.kind == "box":
        return np.all(np.abs(local) <= np.array(primitive.size) + tolerance, axis=1)
    radius, half_height = primitive.size
    return (np.abs(local[:, 1]) <= half_height + tolerance) & (
        np.hypot(local[:, 0], local[:, 2]) <= radius + tolerance
    )


def _component_count(count, edges):
    """Number of connected components of the graph on nodes 0 .. count - 1 with the given edges."""
    component = list(range(count))

    def root(i):
        while component[i] != i:
            i = component[i]
        return i

    for i, j in edges:
        component[root(i)] = root(j)
    return len({root(i) for i in range(count)})


def _parts(instance, label):
    return [p for p in instance.primitives if p.part == label]


def _vertices(primitives):
    return np.concatenate([p.to_mesh().vertices for p in primitives])


@pytest.mark.parametrize("category", CATEGORIES)
def test_every_instance_is_bbox_centred_with_unit_diagonal(category):
    for instance in generate_many(category, COUNT):
        low, high = instance.mesh().bounds
        assert abs(np.linalg.norm(high - low) - 1.0) <= 1e-6, instance.key
        assert np.abs((low + high) / 2.0).max() <= 1e-6, instance.key
        assert instance.symmetry in SYMMETRIES
        assert instance.synset_id == SYNSET_IDS[category]


@pytest.mark.parametrize("category", CATEGORIES)
def test_parameters_are_unique_plain_values_covering_every_variant(category):
    all_params = [sample_params(category, index) for index in range(COUNT)]
    assert len({tuple(sorted(params.items())) for params in all_params}) == COUNT
    for params in all_params:
        assert all(type(value) in (float, int, str) for value in params.values()), params
    for key, expected in VARIANTS[category].items():
        assert {params[key] for params in all_params if key in params} == expected, key
    assert dict(generate(category, 3).params) == sample_params(category, 3)


def test_constants_and_keys():
    assert CATEGORIES == ("chair", "table", "cabinet", "display")
    assert SYNSET_IDS == {
        "cabinet": "02933112",
        "chair": "03001627",
        "display": "03211117",
        "table": "04379243",
    }
    assert SYMMETRIES == (
        "__SYM_NONE",
        "__SYM_ROTATE_UP_2",
        "__SYM_ROTATE_UP_4",
        "__SYM_ROTATE_UP_INF",
    )
    instance = generate("cabinet", 42, seed=3)
    assert (instance.key, instance.index, instance.seed) == (
        "procedural/cabinet/00042/seed3",
        42,
        3,
    )
    assert [i.index for i in generate_many("table", 3, seed=1, start=5)] == [5, 6, 7]


def test_invalid_arguments_raise():
    with pytest.raises(ValueError, match="chair.*table.*cabinet.*display"):
        generate("sofa", 0)
    with pytest.raises(ValueError, match="index"):
        generate("chair", -1)
    with pytest.raises(ValueError, match="seed"):
        generate("chair", 0, seed=-1)
    with pytest.raises(ValueError, match="count"):
        generate_many("chair", -1)


@pytest.mark.parametrize("category", CATEGORIES)
def test_generation_is_deterministic_and_seeded(category):
    first, again = generate(category, 17), generate(category, 17)
    assert first == again and first.params == again.params
    np.testing.assert_array_equal(first.mesh().vertices, again.mesh().vertices)
    for other in (generate(category, 17, seed=1), generate(category, 18)):
        assert other.params != first.params
        assert not np.array_equal(other.mesh().vertices, first.mesh().vertices)


def test_parameters_do_not_depend_on_the_process_hash_seed():
    code = "from shapes.furniture import sample_params; print(repr(sample_params('table', 7, 3)))"
    env = {**os.environ, "PYTHONHASHSEED": "12345", "PYTHONPATH": str(REPO)}
    output = subprocess.run(
        [sys.executable, "-c", code], env=env, cwd=REPO, capture_output=True, text=True, check=True
    ).stdout
    assert output.strip() == repr(sample_params("table", 7, 3))


def test_instances_are_frozen_picklable_and_cache_their_mesh(monkeypatch):
    instance = generate("display", 5)
    with pytest.raises(AttributeError):
        instance.index = 6
    with pytest.raises(TypeError):
        instance.params["stand"] = "neck"
    assert list(instance.params) == sorted(instance.params)
    assert hash(instance) == hash(generate("display", 5))
    restored = pickle.loads(pickle.dumps(instance))
    assert restored == instance and isinstance(restored, FurnitureInstance)
    np.testing.assert_array_equal(restored.mesh().vertices, instance.mesh().vertices)

    calls = []
    build = furniture.primitives_to_mesh
    monkeypatch.setattr(
        furniture, "primitives_to_mesh", lambda *args: calls.append(args) or build(*args)
    )
    fresh = generate("display", 5)
    calls.clear()
    mesh = fresh.mesh()
    mesh.vertices += 1.0
    np.testing.assert_array_equal(fresh.mesh().vertices, instance.mesh().vertices)
    assert len(calls) == 1


@pytest.mark.parametrize("profile", ["round", "square"])
def test_floor_legs_end_exactly_on_the_floor(profile):
    top, foot = np.array([0.2, 0.45, -0.1]), np.array([0.3, 0.0, -0.25])
    leg = floor_leg(profile, top, foot, 0.03)
    axis = leg.rotation_matrix[:, 1]
    # The local +Y axis runs down from the upper end face's centre, towards foot.
    np.testing.assert_allclose(leg.translation_vector - leg.size[1] * axis, top, atol=1e-12)
    np.testing.assert_allclose(np.cross(axis, foot - top), 0.0, atol=1e-12)
    assert axis[1] < 0.0
    lowest = leg.to_mesh(sections=720).vertices[:, 1].min()
    # A box's lowest point is a vertex; a fine polygon's lowest vertex is just above the circle's.
    assert -1e-12 <= lowest <= (1e-5 if profile == "round" else 1e-12)
    legs = corner_legs(profile, 0.3, 0.3, 0.45, 0.03, splay=0.2)
    vertices = [leg.to_mesh().vertices for leg in legs]
    turned = _turn_up(vertices[0], math.pi / 2.0)
    assert any(
        np.abs(np.sort(turned, axis=0) - np.sort(v, axis=0)).max() < 1e-12 for v in vertices[1:]
    )


@pytest.mark.parametrize("category", CATEGORIES)
def test_up_is_plus_y_and_the_object_stands_on_its_floor_parts(category):
    for instance in generate_many(category, 100):
        low, high = instance.mesh().bounds
        for primitive in instance.primitives:
            vertices = primitive.to_mesh().vertices
            if primitive.part in FLOOR_PARTS[category]:
                if primitive.part in ("leg", "foot"):  # each leg and foot reaches the floor
                    assert vertices[:, 1].min() - low[1] <= 1e-4, (instance.key, primitive)
            else:  # everything else is clear of the floor
                assert vertices[:, 1].min() - low[1] > 1e-3, (instance.key, primitive)
        tops = [p for p in instance.primitives if p.part in HIGHEST_PARTS[category]]
        assert _vertices(tops)[:, 1].max() == pytest.approx(high[1], abs=1e-12), instance.key


def test_chairs_face_minus_z():
    for instance in generate_many("chair", 200):
        seat_z = _vertices(_parts(instance, "seat"))[:, 2].mean()
        back_z = _vertices(_parts(instance, "back"))[:, 2]
        assert back_z.mean() > 0.0 and back_z.mean() > seat_z + 0.05, instance.key
        if instance.params["arms"] == "armrests":  # the armrests' posts stand at the front
            assert _vertices(_parts(instance, "arm"))[:, 2].min() < seat_z - 0.05, instance.key


def test_cabinet_fronts_and_handles_face_minus_z():
    for instance in generate_many("cabinet", 200):
        z_min = instance.mesh().vertices[:, 2].min()
        body_front = _vertices(_parts(instance, "body"))[:, 2].min()
        handles = _parts(instance, "handle")
        fronts = _parts(instance, "door") + _parts(instance, "drawer")
        assert len(handles) == len(fronts) > 0
        handle_z, front_z = _vertices(handles)[:, 2], _vertices(fronts)[:, 2]
        assert handle_z.min() == pytest.approx(z_min, abs=1e-12), instance.key
        # Fronts stand proud of the body (sunk only slightly into it); handles stand proud of the
        # fronts.
        assert front_z.min() < body_front - 0.004 and front_z.max() < body_front + 0.005, (
            instance.key
        )
        assert handle_z.max() < front_z.min() + 0.005, instance.key


def test_display_screens_face_minus_z_with_nothing_in_front():
    for instance in generate_many("display", 100):
        (screen,) = _parts(instance, "screen")
        # the screen's thin axis is local Z, its front local -Z
        normal = -screen.rotation_matrix[:, 2]
        assert normal[2] < -math.cos(math.radians(13.0)), instance.key
        half = np.array(screen.size)
        for primitive in instance.primitives:
            if primitive is screen:
                continue
            mesh = primitive.to_mesh()
            points = np.concatenate(
                [mesh.vertices, trimesh.sample.sample_surface(mesh, 500, seed=0)[0]]
            )
            local = (points - screen.translation_vector) @ screen.rotation_matrix
            facing = np.all(np.abs(local[:, :2]) <= half[:2], axis=1)
            assert np.all(local[facing, 2] >= -half[2] - 1e-12), (instance.key, primitive.part)


@pytest.mark.parametrize("category", CATEGORIES)
def test_parts_form_one_connected_piece(category):
    for instance in generate_many(category, 40):
        parts = instance.primitives
        points = []
        for part in parts:
            mesh = part.to_mesh()
            points.append(
                np.concatenate([mesh.vertices, trimesh.sample.sample_surface(mesh, 100, seed=0)[0]])
            )
        touching = [
            (i, j)
            for i in range(len(parts))
            for j in range(len(parts))
            if i != j and _inside(parts[j], points[i]).any()
        ]
        assert _component_count(len(parts), touching) == 1, instance.key


def _tables_by_layout(count=300):
    """The first table of every (top, base, pedestal base) combination."""
    layouts = {}
    for index in range(count):
        params = sample_params("table", index)
        layouts.setdefault((params["top"], params["base"], params.get("pedestal_base")), index)
    assert len(layouts) == 12
    return sorted(layouts.items())


@pytest.mark.parametrize(("layout", "index"), _tables_by_layout())
def test_table_symmetry_label_is_exact(layout, index):
    instance = generate("table", index)
    mesh = instance.mesh()
    sections = 48
    if instance.symmetry == "__SYM_ROTATE_UP_INF":
        # A turned regular polygon stays within the sagitta r (1 - cos(pi / n)) of the original.
        radius = max(p.size[0] for p in instance.primitives if p.kind == "cylinder")
        tolerance = 1.01 * radius * (1.0 - math.cos(math.pi / sections))
        for angle in np.random.default_rng(index).uniform(0.1, 2.0 * math.pi - 0.1, size=3):
            assert _deviation_after_turn(mesh, angle) <= tolerance
        return
    order = {"__SYM_ROTATE_UP_2": 2, "__SYM_ROTATE_UP_4": 4}[instance.symmetry]
    for k in range(1, order):
        assert _deviation_after_turn(mesh, 2.0 * math.pi * k / order) <= 1e-6, (layout, k)
    # ... and not more symmetric than labelled: the next finer turn moves the surface.
    assert _deviation_after_turn(mesh, math.pi / order) > 0.01, layout


@pytest.mark.parametrize("category", ["chair", "cabinet", "display"])
def test_asymmetric_categories_are_not_symmetric_under_a_half_turn(category):
    for instance in generate_many(category, 5):
        assert instance.symmetry == "__SYM_NONE"
        assert _deviation_after_turn(instance.mesh(), math.pi, count=400) > 0.004, instance.key
