"""The ShapeNetCore v2 reader on hand-made fixtures in the dataset's own layout and OBJ style."""

import json

import numpy as np
import pytest

from shapes.shapenet import list_models, load_model, model_path

CHAIR = "03001627"

# An "L"-shaped solid (a seat and a back) whose vertex centroid is not its bbox centre, in original
# units.
L_SHAPE = np.array(
    [
        [0, 0, 0],
        [4, 0, 0],
        [4, 1, 0],
        [0, 1, 0],
        [0, 0, 3],
        [4, 0, 3],
        [4, 1, 3],
        [0, 1, 3],
        [0, 1, 2.5],
        [4, 1, 2.5],
        [4, 5, 2.5],
        [0, 5, 2.5],
        [0, 1, 3],
        [4, 1, 3],
        [4, 5, 3],
        [0, 5, 3],
    ],
    dtype=np.float64,
)
BOX_FACES = np.array(
    [
        [0, 2, 1],
        [0, 3, 2],
        [4, 5, 6],
        [4, 6, 7],
        [0, 1, 5],
        [0, 5, 4],
        [1, 2, 6],
        [1, 6, 5],
        [2, 3, 7],
        [2, 7, 6],
        [3, 0, 4],
        [3, 4, 7],
    ]
)


def write_shapenet_model(root, synset, model_id, vertices, faces):
    """Write a model the way ShapeNetCore v2 ships it: normalised OBJ with mtllib/usemtl, vt/vn,
    json."""
    centroid = vertices.mean(0)
    low, high = vertices.min(0), vertices.max(0)
    normalized = (vertices - centroid) / np.linalg.norm(high - low)
    folder = root / synset / model_id / "models"
    folder.mkdir(parents=True)
    lines = ["# hand-made fixture", "mtllib model_normalized.mtl", "o mesh", "g part_0"]
    lines += [f"v {x:.9f} {y:.9f} {z:.9f}" for x, y, z in normalized]
    lines += ["vt 0.0 0.0", "vn 0.0 1.0 0.0", "usemtl material_0"]
    lines += [f"f {a + 1}/1/1 {b + 1}/1/1 {c + 1}/1/1" for a, b, c in faces]
    (folder / "model_normalized.obj").write_text("\n".join(lines) + "\n")
    (folder / "model_normalized.mtl").write_text("newmtl material_0\nKd 0.5 0.5 0.5\n")
    (folder / "model_normalized.json").write_text(
        json.dumps(
            {
                "id": model_id,
                "centroid": centroid.tolist(),
                "min": low.tolist(),
                "max": high.tolist(),
            }
        )
    )
    return normalized


@pytest.fixture
def shapenet_root(tmp_path):
    faces = np.concatenate([BOX_FACES, BOX_FACES + 8])
    write_shapenet_model(tmp_path, CHAIR, "1a2b3c", L_SHAPE, faces)
    (tmp_path / CHAIR / "0empty" / "models").mkdir(parents=True)  # a model folder without its OBJ
    return tmp_path


def test_model_is_recentred_on_its_bbox_and_the_offset_kept(shapenet_root):
    normalized = (L_SHAPE - L_SHAPE.mean(0)) / np.linalg.norm(L_SHAPE.max(0) - L_SHAPE.min(0))
    model = load_model(shapenet_root, CHAIR, "1a2b3c")
    expected_center = (normalized.min(0) + normalized.max(0)) / 2
    assert np.linalg.norm(expected_center) > 0.05  # the fixture really is off-centre
    np.testing.assert_allclose(model.center, expected_center, atol=1e-8)
    assert model.scale_factor == pytest.approx(1.0, abs=1e-8)
    bounds = model.mesh.bounds
    np.testing.assert_allclose(bounds.sum(0), 0.0, atol=1e-8)
    assert np.linalg.norm(bounds[1] - bounds[0]) == pytest.approx(1.0, abs=1e-9)
    np.testing.assert_allclose(model.mesh.vertices, (normalized - expected_center), atol=1e-8)
    assert len(model.mesh.faces) == 24 and model.key == f"shapenet/{CHAIR}/1a2b3c"


def test_listing_skips_folders_without_a_model(shapenet_root, caplog):
    assert list_models(shapenet_root, CHAIR) == ["1a2b3c"]
    assert "0empty" in caplog.text
    with pytest.raises(FileNotFoundError, match="04379243"):
        list_models(shapenet_root, "04379243")


def test_missing_and_corrupt_files_name_the_file(shapenet_root):
    with pytest.raises(FileNotFoundError, match="nope/models/model_normalized.obj"):
        load_model(shapenet_root, CHAIR, "nope")
    bad = model_path(shapenet_root, CHAIR, "0empty")
    bad.write_text("v 0 0 0\nv 1 0 0\nf 1 2 9\n")  # face refers to a vertex that does not exist
    with pytest.raises(ValueError, match=str(bad)):
        load_model(shapenet_root, CHAIR, "0empty")
    bad.write_text("this is not an OBJ file\n")
    with pytest.raises(ValueError, match=str(bad)):
        load_model(shapenet_root, CHAIR, "0empty")
    bad.write_text("v 0 0 0\nv 1 0 nan\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(ValueError, match="NaN"):
        load_model(shapenet_root, CHAIR, "0empty")
