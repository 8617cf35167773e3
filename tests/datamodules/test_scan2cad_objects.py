"""The Scan2CAD object index and its poses against the fixture's construction and hand-computed
matrices."""

import json
import logging

import numpy as np
import pytest
import torch
import trimesh

from datamodules.scan2cad_objects import cam_from_cad, canonical_pose, category_of, index_objects
from datamodules.scannet_export import ScanNetScene, read_camera_pose
from geometry.transforms import invert_rigid, sim3_matrix
from shapes.rendering import DepthNormalRenderer
from shapes.shapenet import ShapeNetModel, load_model
from tests.fixtures.scan2cad_scene import write_scan2cad_fixture

NO_SKIPS = {"scene_not_annotated": 0, "category_not_selected": 0, "cad_missing": 0}
Q_X90 = [0.5**0.5, 0.5**0.5, 0.0, 0.0]  # (w, x, y, z) of +90° about x


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_scan2cad_fixture(tmp_path_factory.mktemp("scan2cad"))


def index(dataset, split, **kwargs):
    return index_objects(
        dataset.annotations,
        dataset.appearances,
        dataset.scene_lists[split],
        dataset.shapenet_root,
        **kwargs,
    )


def raw_vertices(path) -> np.ndarray:
    """(N, 3) ``v`` lines of an OBJ, parsed here."""
    return np.array(
        [line.split()[1:4] for line in path.read_text().splitlines() if line.startswith("v ")],
        float,
    )


def test_the_index_holds_every_listed_object_with_a_cad_in_scene_list_order(dataset, caplog):
    for split in ("train", "val", "test"):
        scenes = dataset.scene_lists[split]
        expected = [
            key for key, truth in dataset.objects.items() if key[0] in scenes and truth.cad_present
        ]
        expected.sort(key=lambda key: (scenes.index(key[0]), key[1]))
        with caplog.at_level(logging.WARNING, logger="datamodules.scan2cad_objects"):
            caplog.clear()
            result = index(dataset, split)
        assert [obj.key for obj in result.objects] == expected
        if split == "train":
            assert result.skipped == {
                "scene_not_annotated": 1,
                "category_not_selected": 0,
                "cad_missing": 1,
            }
            assert len(caplog.records) == 2  # one per reason, naming what was left out
            assert (
                dataset.unannotated in caplog.text
                and dataset.objects[dataset.missing_cad].id_cad in caplog.text
            )
        else:
            assert result.skipped == NO_SKIPS and not caplog.records
    assert dataset.missing_cad not in [obj.key for obj in index(dataset, "train").objects]


def test_objects_carry_the_annotation_and_the_mesh_path(dataset):
    for obj in index(dataset, "train").objects + index(dataset, "val").objects:
        truth = dataset.objects[obj.key]
        assert (obj.catid_cad, obj.id_cad, obj.sym, obj.category) == (
            truth.catid,
            truth.id_cad,
            truth.sym,
            truth.category,
        )
        assert (
            obj.mesh_path
            == dataset.shapenet_root
            / truth.catid
            / truth.id_cad
            / "models"
            / "model_normalized.obj"
        )
        vertices = raw_vertices(obj.mesh_path)
        assert np.allclose(obj.center.numpy(), (vertices.min(0) + vertices.max(0)) / 2, atol=1e-5)
        assert np.abs(obj.center.numpy()).max() > 0.01  # ShapeNet's centroid offset is not zero
        assert np.allclose(obj.raw_to_scan.numpy(), truth.raw_to_scan, atol=1e-9)


def test_cam_from_cad_recovers_every_camera_from_the_pose_files(dataset):
    checked = 0
    for split in ("train", "val", "test"):
        for obj in index(dataset, split).objects:
            for frame, expected in dataset.objects[obj.key].cam_from_cad.items():
                pose = read_camera_pose(
                    dataset.scannet_root / obj.id_scan / "pose" / f"{frame}.txt"
                )
                assert np.allclose(cam_from_cad(pose, obj).numpy(), expected, atol=1e-4), (
                    obj.key,
                    frame,
                )
                checked += 1
    assert checked > 150


def test_canonical_pose_places_the_canonical_mesh_on_the_scan_model(dataset):
    for obj in index(dataset, "train").objects + index(dataset, "test").objects:
        truth = dataset.objects[obj.key]
        model = load_model(dataset.shapenet_root, obj.catid_cad, obj.id_cad)
        rotation, scale, translation = canonical_pose(obj, model)
        assert np.allclose(rotation.numpy(), truth.rotation, atol=1e-5)
        assert np.allclose(scale.numpy(), truth.scale, atol=1e-5)
        assert np.allclose(translation.numpy(), truth.translation, atol=1e-5)
        canonical = torch.from_numpy(np.asarray(model.mesh.vertices))
        placed = canonical @ (rotation * scale).T + translation
        raw = raw_vertices(obj.mesh_path)
        expected = raw @ truth.raw_to_scan[:3, :3].T + truth.raw_to_scan[:3, 3]
        assert np.allclose(placed.numpy(), expected, atol=1e-5), obj.key
    # the fixture exercises scale_factor
    assert any(
        abs(load_model(dataset.shapenet_root, o.catid_cad, o.id_cad).scale_factor - 1) > 1e-3
        for o in index(dataset, "train").objects
    )


def test_the_depth_shows_each_visible_object_where_its_pose_puts_it(dataset):
    """Render each canonical mesh at its read pose: the measured depth is never behind it, often on
    it."""
    renderer = DepthNormalRenderer(*dataset.image_size)
    for split in ("train", "val"):
        for obj in index(dataset, split).objects:
            scene = ScanNetScene(dataset.scannet_root / obj.id_scan)
            model = load_model(dataset.shapenet_root, obj.catid_cad, obj.id_cad)
            scan_from_canonical = sim3_matrix(*canonical_pose(obj, model))
            on_surface, seen = 0, 0
            for frame in list(scene.frames())[::4]:
                view = renderer.render(
                    model.mesh,
                    scene.intrinsics.numpy(),
                    frame.cam_to_scan.numpy(),
                    scan_from_canonical.numpy(),
                )
                measured, rendered = frame.depth.numpy()[view.mask], view.depth[view.mask]
                assert (measured > rendered + 0.003).sum() <= 0.01 * len(rendered), (
                    obj.key,
                    frame.index,
                )
                on_surface += int((np.abs(measured - rendered) < 0.003).sum())
                seen += int(view.mask.sum())
            if obj.key == dataset.invisible:
                assert seen == 0
            else:
                assert seen > 0 and on_surface > 0.3 * seen, obj.key


def test_the_invisible_object_is_behind_every_camera(dataset):
    obj = next(o for o in index(dataset, "train").objects if o.key == dataset.invisible)
    raw = torch.from_numpy(raw_vertices(obj.mesh_path))
    for frame in dataset.objects[obj.key].cam_from_cad:
        matrix = cam_from_cad(torch.from_numpy(dataset.scenes[obj.id_scan].cam_to_scan[frame]), obj)
        assert (raw @ matrix[:3, :3].T + matrix[:3, 3])[:, 2].max() < 0


def test_categories_select_objects_before_their_cad_is_looked_up(dataset):
    result = index(dataset, "train", categories=("chair",))
    assert {obj.category for obj in result.objects} == {"chair"} and len(result.objects) == 3
    assert result.skipped == {
        "scene_not_annotated": 1,
        "category_not_selected": 3,
        "cad_missing": 0,
    }
    with pytest.raises(ValueError, match=r"unknown categories \['tabel'\]"):
        index(dataset, "train", categories=("chair", "tabel"))


def test_category_names():
    assert [
        category_of(c)
        for c in ("03001627", "04379243", "02933112", "03211117", "04256520", "12345678")
    ] == ["chair", "table", "cabinet", "display", "sofa", "other"]


def write_annotation(tmp_path, scan_trs, model_trs, counts=None):
    model = {
        "catid_cad": "03001627",
        "id_cad": "abc",
        "sym": "__SYM_NONE",
        "trs": model_trs,
        "center": [0.1, 0.0, 0.0],
        "bbox": [0.5, 0.5, 0.5],
    }
    path = tmp_path / "full_annotations.json"
    path.write_text(
        json.dumps([{"id_scan": "scene0000_00", "trs": scan_trs, "aligned_models": [model]}])
    )
    mesh = tmp_path / "shapenet" / "03001627" / "abc" / "models" / "model_normalized.obj"
    mesh.parent.mkdir(parents=True, exist_ok=True)
    mesh.write_text("v 0 0 0\n")  # only its existence is checked
    appearances = None
    if counts is not None:
        appearances = tmp_path / "cad_appearances.json"
        appearances.write_text(json.dumps({"scene0000_00": counts}))
    return index_objects(path, appearances, ["scene0000_00"], tmp_path / "shapenet").objects


def test_raw_to_scan_and_canonical_pose_by_hand(tmp_path):
    """Scan: +90° about x, then (1, 2, 3). Model: scale (2, 3, 4), then (1, 2, 4). So raw → scan is
    Rx(−90°)·(diag(2, 3, 4) x + (0, 0, 1)); with center (0.1, 0, 0) and scale_factor 0.5 the
    canonical mesh is 2 x + center before that: scale (4, 6, 8), rotation Rx(−90°), translation
    (0.2, 1, 0)."""
    (obj,) = write_annotation(
        tmp_path,
        {"translation": [1, 2, 3], "rotation": Q_X90, "scale": [1, 1, 1]},
        {"translation": [1, 2, 4], "rotation": [1, 0, 0, 0], "scale": [2, 3, 4]},
    )
    expected = torch.tensor(
        [[2.0, 0, 0, 0], [0, 0, 4, 1], [0, -3, 0, 0], [0, 0, 0, 1]], dtype=torch.float64
    )
    assert torch.allclose(obj.raw_to_scan, expected, atol=1e-12)
    model = ShapeNetModel(
        "03001627", "abc", obj.mesh_path, trimesh.creation.box(), np.array([0.1, 0, 0]), 0.5
    )
    rotation, scale, translation = canonical_pose(obj, model)
    rx_minus_90 = torch.tensor([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]], dtype=torch.float64)
    assert torch.allclose(rotation, rx_minus_90, atol=1e-12)
    assert torch.allclose(scale, torch.tensor([4.0, 6.0, 8.0], dtype=torch.float64))
    assert torch.allclose(
        translation, torch.tensor([0.2, 1.0, 0.0], dtype=torch.float64), atol=1e-12
    )
    camera = torch.eye(4, dtype=torch.float64)
    # camera 2 m below the scan origin, looking up +z
    camera[:3, 3] = torch.tensor([0.0, 0.0, -2.0])
    assert torch.allclose(cam_from_cad(camera, obj), invert_rigid(camera) @ expected)
    assert torch.allclose(
        cam_from_cad(camera, obj)[:3, 3], torch.tensor([0.0, 1.0, 2.0], dtype=torch.float64)
    )


def test_a_sheared_scan_pose_is_an_error_naming_scan_and_model(tmp_path):
    (obj,) = write_annotation(
        tmp_path,
        {"translation": [0, 0, 0], "rotation": [1, 0, 0, 0], "scale": [1, 2, 1]},
        {"translation": [0, 0, 0], "rotation": [0.92388, 0.38268, 0, 0], "scale": [1, 1, 1]},
    )
    model = ShapeNetModel(
        "03001627", "abc", obj.mesh_path, trimesh.creation.box(), np.zeros(3), 1.0
    )
    with pytest.raises(
        ValueError, match="scan scene0000_00, aligned model 0 .*not rotation · diag"
    ):
        canonical_pose(obj, model)


def test_appearance_counts_that_disagree_with_the_annotation_are_warned_about(tmp_path, caplog):
    trs = {"translation": [0, 0, 0], "rotation": [1, 0, 0, 0], "scale": [1, 1, 1]}
    with caplog.at_level(logging.WARNING, logger="datamodules.scan2cad_objects"):
        write_annotation(tmp_path, trs, trs, counts={"03001627_abc": 1})
        assert not caplog.records
        write_annotation(tmp_path, trs, trs, counts={"03001627_abc": 2})
    assert len(caplog.records) == 1 and "03001627_abc" in caplog.text
