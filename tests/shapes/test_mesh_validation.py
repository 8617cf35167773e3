"""Unusable meshes are refused when a source (a split) is built, naming the ShapeNet file or the
procedural key.

ShapeNet fixtures are hand-written OBJ files in the dataset's layout
(``<root>/<synset>/<model_id>/models/model_normalized.obj``) in ShapeNet's OBJ style (mtllib, vt/vn,
``f a/t/n``).
"""

import itertools

import numpy as np
import pytest
import trimesh

from datamodules.trajectories import TrajectoryDataModule
from shapes import furniture, shapenet
from shapes.sources import InvalidMeshError, ProceduralSource, ShapeNetSource, validate_mesh
from shapes.splits import split_of

CHAIR = "03001627"
CUBE = [(x, y, z) for x in (-0.3, 0.3) for y in (-0.3, 0.3) for z in (-0.2, 0.2)]
CUBE_FACES = [
    (1, 2, 4),
    (1, 4, 3),
    (5, 7, 8),
    (5, 8, 6),
    (1, 5, 6),
    (1, 6, 2),
    (3, 4, 8),
    (3, 8, 7),
    (1, 3, 7),
    (1, 7, 5),
    (2, 6, 8),
    (2, 8, 4),
]

# OBJ texts of unusable models, and what the error says about each (besides the file)
BAD_OBJS = {
    "nan_vertex": ("v 0 0 0\nv 0.5 0 nan\nv 0 0.5 0\nf 1/1/1 2/1/1 3/1/1\n", "NaN"),
    "inf_vertex": ("v 0 0 0\nv 0.5 0 1e400\nv 0 0.5 0\nf 1/1/1 2/1/1 3/1/1\n", "NaN or inf"),
    "no_faces": ("v 0 0 0\nv 0.5 0 0\nv 0 0.5 0\n", "no triangle faces"),
    "coincident": (
        "v 0.1 0.1 0.1\nv 0.1 0.1 0.1\nv 0.1 0.1 0.1\nf 1/1/1 2/1/1 3/1/1\n",
        "coincide",
    ),
    "collinear": (
        "v 0 0 0\nv 0.5 0.5 0.5\nv 1 1 1\nf 1/1/1 2/1/1 3/1/1\nf 1/1/1 3/1/1 2/1/1\n",
        "degenerate",
    ),
    "missing_vertex": ("v 0 0 0\nv 0.5 0 0\nf 1/1/1 2/1/1 9/1/1\n", ""),
}


def write_obj(root, model_id, text):
    """A ShapeNet-style ``model_normalized.obj`` with the given geometry lines; returns its path."""
    folder = root / CHAIR / model_id / "models"
    folder.mkdir(parents=True)
    header = (
        "# hand-made fixture\nmtllib model_normalized.mtl\no mesh\ng part_0\nvt 0.0 0.0\nvn 0.0 "
        "1.0 0.0\n"
    )
    path = folder / "model_normalized.obj"
    path.write_text(header + "usemtl material_0\n" + text if text else "")
    (folder / "model_normalized.mtl").write_text("newmtl material_0\nKd 0.5 0.5 0.5\n")
    return path


def cube_text():
    return "".join(f"v {x} {y} {z}\n" for x, y, z in CUBE) + "".join(
        f"f {a}/1/1 {b}/1/1 {c}/1/1\n" for a, b, c in CUBE_FACES
    )


def model_id_in(split, stem, taken=()):
    """A model id starting with ``stem`` that the default fractions put in ``split``."""
    for n in itertools.count():
        model_id = f"{stem}{n:03d}"
        if model_id not in taken and split_of(f"shapenet/{CHAIR}/{model_id}") == split:
            return model_id


@pytest.fixture
def good_root(tmp_path):
    """Two usable models in each split."""
    ids = {
        split: [model_id_in(split, f"good_{split}_"), None] for split in ("train", "val", "test")
    }
    for split in ids:
        ids[split][1] = model_id_in(split, f"good_{split}_", taken=ids[split])
        for model_id in ids[split]:
            write_obj(tmp_path, model_id, cube_text())
    return tmp_path, ids


def test_usable_models_pass_in_every_mode(good_root):
    root, ids = good_root
    for split in ("train", "val", "test"):
        for validate in ("auto", "eager", "lazy"):
            source = ShapeNetSource(root, CHAIR, split=split, validate=validate)
            assert source.model_ids == sorted(ids[split])
            mesh = source.mesh(0)
            assert len(mesh.faces) == 12 and np.isclose(
                np.linalg.norm(np.ptp(mesh.vertices, axis=0)), 1.0
            )


@pytest.mark.parametrize("case", sorted(BAD_OBJS))
def test_a_bad_test_model_is_refused_when_the_test_split_is_built_naming_its_file(good_root, case):
    root, _ = good_root
    text, says = BAD_OBJS[case]
    model_id = model_id_in("test", f"bad_{case}_")
    path = write_obj(root, model_id, text)
    assert path == root / CHAIR / model_id / "models" / "model_normalized.obj"
    with pytest.raises(InvalidMeshError) as caught:
        ShapeNetSource(root, CHAIR, split="test")
    message = str(caught.value)
    assert str(path) in message and f"shapenet/{CHAIR}/{model_id}" in message and says in message
    assert "good_" not in message  # only the bad model is named
    # the training split does not contain it and is built without reading any OBJ (lazy)
    assert len(ShapeNetSource(root, CHAIR, split="train")) == 2


def test_every_bad_model_of_a_split_is_listed_in_one_error(good_root):
    root, _ = good_root
    paths = [
        write_obj(root, model_id_in("test", f"bad_{case}_"), BAD_OBJS[case][0])
        for case in ("nan_vertex", "collinear")
    ]
    with pytest.raises(InvalidMeshError, match="2 of 4 meshes") as caught:
        ShapeNetSource(root, CHAIR, split="test")
    assert all(str(path) in str(caught.value) for path in paths)


def test_a_zero_byte_obj_is_refused_at_construction_of_any_split(good_root):
    root, _ = good_root
    model_id = model_id_in("train", "zero_bytes_")
    path = write_obj(root, model_id, "")
    assert path.stat().st_size == 0
    with pytest.raises(InvalidMeshError, match="0 bytes") as caught:
        ShapeNetSource(root, CHAIR, split="train", validate="lazy")
    assert str(path) in str(caught.value)


def test_a_bad_training_model_fails_at_first_access_naming_its_file_and_is_remembered(
    good_root, monkeypatch
):
    root, ids = good_root
    model_id = model_id_in("train", "bad_train_")
    path = write_obj(root, model_id, BAD_OBJS["collinear"][0])
    source = ShapeNetSource(root, CHAIR, split="train")  # auto: lazy for the training split
    position = source.model_ids.index(model_id)
    good = next(i for i in range(len(source)) if i != position)
    assert len(source.mesh(good).faces) == 12
    reads = []
    original = shapenet.load_model
    monkeypatch.setattr(shapenet, "load_model", lambda *args: reads.append(args) or original(*args))
    for _ in range(2):
        with pytest.raises(InvalidMeshError) as caught:
            source.mesh(position)
        assert str(path) in str(caught.value) and "degenerate" in str(caught.value)
    assert len(reads) == 1  # the failure is remembered: the file is read once
    with pytest.raises(InvalidMeshError, match=str(path)):
        ShapeNetSource(root, CHAIR, split="train", validate="eager")
    with pytest.raises(ValueError, match="validate must be one of"):
        ShapeNetSource(root, CHAIR, split="train", validate="sometimes")


def test_the_trajectory_test_set_is_refused_at_setup_not_at_a_test_step(good_root):
    root, _ = good_root
    path = write_obj(root, model_id_in("test", "bad_nan_"), BAD_OBJS["nan_vertex"][0])
    data = TrajectoryDataModule(
        category="chair", shapenet_root=root, image_size=32, views_per_trajectory=2
    )
    with pytest.raises(InvalidMeshError, match=str(path)):
        data.setup("test")


def _nan_mesh():
    return trimesh.Trimesh([[0, 0, 0], [1, 0, np.nan], [0, 1, 0]], [[0, 1, 2]], process=False)


def test_a_bad_procedural_mesh_is_refused_at_construction_naming_its_key(monkeypatch):
    count = 40
    test_indices = [
        i for i in range(count) if split_of(furniture.generate("chair", i, 0).key) == "test"
    ]
    assert test_indices
    bad_key = furniture.generate("chair", test_indices[0], 0).key
    original = furniture.FurnitureInstance.mesh

    def mesh(self):
        return _nan_mesh() if self.key == bad_key else original(self)

    monkeypatch.setattr(furniture.FurnitureInstance, "mesh", mesh)
    with pytest.raises(InvalidMeshError, match="NaN or inf") as caught:
        ProceduralSource("chair", count, split="test")
    assert bad_key in str(caught.value) and f"1 of {len(test_indices)} meshes" in str(caught.value)
    lazy = ProceduralSource("chair", count, split="test", validate="lazy")
    with pytest.raises(InvalidMeshError, match=bad_key):
        lazy.mesh(lazy.keys.index(bad_key))
    assert len(ProceduralSource("chair", count, split="train")) == count - len(test_indices) - sum(
        split_of(furniture.generate("chair", i, 0).key) == "val" for i in range(count)
    )


def test_validate_mesh_cases():
    box = trimesh.creation.box(extents=(0.4, 0.5, 0.6))
    assert validate_mesh(box, "box") is box
    quad = trimesh.Trimesh(
        [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], [[0, 1, 2], [0, 2, 3]], process=False
    )
    assert validate_mesh(quad, "quad") is quad  # flat (zero extent along z only) is usable
    cases = {
        "empty mesh": trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=int)),
        "outside 0": trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 3]], process=False),
        "1 of 3 vertices are NaN or inf": _nan_mesh(),
        "zero-size bounding box": trimesh.Trimesh(
            [[0.2, 0.2, 0.2]] * 3, [[0, 1, 2]], process=False
        ),
        "every face is degenerate": trimesh.Trimesh(
            [[0, 0, 0], [1, 1, 1], [2, 2, 2]], [[0, 1, 2]], process=False
        ),
    }
    for says, mesh in cases.items():
        with pytest.raises(InvalidMeshError, match="^procedural/x: .*" + says.split(" (")[0]):
            validate_mesh(mesh, "procedural/x")
