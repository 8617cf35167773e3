"""``python -m datamodules.scan2cad inspect`` on the fixture: its report against the writer's own
poses, bad frames and objects, and a naive selection loop over the written camera positions."""

import contextlib
import io
import json
import math

import numpy as np
import pytest

from datamodules.scan2cad_inspect import main
from tests.fixtures.scan2cad_scene import write_scan2cad_fixture

MIN_PIXELS = 150  # the fixture's depth is 160 × 120


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_scan2cad_fixture(tmp_path_factory.mktemp("scan2cad"))


def run(dataset, out, *extra, scannet_root=None):
    """``main`` without the ``inspect`` word; returns (exit status, printed text, report or
    None)."""
    argv = [
        "--scannet-root",
        str(scannet_root or dataset.scannet_root),
        "--annotations",
        str(dataset.annotations),
        "--appearances",
        str(dataset.appearances),
        "--shapenet-root",
        str(dataset.shapenet_root),
        "--min-mask-pixels",
        str(MIN_PIXELS),
        "--json",
        str(out),
        *extra,
    ]
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        status = main(argv)
    return status, printed.getvalue(), json.loads(out.read_text()) if out.is_file() else None


@pytest.fixture(scope="module")
def inspected(dataset, tmp_path_factory):
    status, printed, report = run(dataset, tmp_path_factory.mktemp("inspect") / "report.json")
    assert status == 0
    return printed, report


@pytest.fixture(scope="module")
def partial_root(dataset, tmp_path_factory):
    """A ScanNet root holding only scene0001_00 (scene0000_00 and scene0002_00 are annotated but
    absent)."""
    root = tmp_path_factory.mktemp("partial")
    (root / "scene0001_00").symlink_to(dataset.scannet_root / "scene0001_00")
    return root


def test_every_visible_object_has_the_written_camera_from_cad_in_each_valid_frame(
    dataset, inspected
):
    _, report = inspected
    seen = set()
    for entry in report["objects"]:
        truth = dataset.objects[entry["id_scan"], entry["model_index"]]
        assert (entry["catid_cad"], entry["id_cad"], entry["sym"], entry["category"]) == (
            truth.catid,
            truth.id_cad,
            truth.sym,
            truth.category,
        )
        frames = [valid["frame"] for valid in entry["frames_valid"]]
        assert sorted(entry["T_cam_cad"], key=int) == [str(frame) for frame in frames]
        for frame in frames:
            np.testing.assert_allclose(
                entry["T_cam_cad"][str(frame)], truth.cam_from_cad[frame], atol=1e-4
            )
        if frames:
            seen.add((entry["id_scan"], entry["model_index"]))
    assert seen == {
        key for key, truth in dataset.objects.items() if truth.visible and truth.cad_present
    }


def test_bad_frames_never_appear_and_are_counted_by_reason(dataset, inspected):
    _, report = inspected
    for entry in report["objects"]:
        truth = dataset.scenes[entry["id_scan"]]
        bad = set(truth.lost_tracking + truth.missing_depth + truth.wrong_size + truth.missing_pose)
        frames = [valid["frame"] for valid in entry["frames_valid"]]
        assert (
            frames == sorted(frames) and set(frames) <= set(truth.usable) and not bad & set(frames)
        )
        assert all(valid["mask_pixels"] >= MIN_PIXELS for valid in entry["frames_valid"])
    assert report["skipped"]["frames"] == {
        "missing_pose": 1,
        "lost_tracking": 2,
        "missing_depth": 1,
        "depth_size": 1,
    }
    for scene in report["scenes"]:
        assert scene["usable_frames"] == len(dataset.scenes[scene["id_scan"]].usable)
        assert scene["depth_size"] == list(dataset.image_size)


def test_objects_left_out_are_counted_and_the_invisible_one_is_listed_empty(dataset, inspected):
    _, report = inspected
    assert report["skipped"]["objects"] == {
        "category_not_selected": 0,
        "cad_missing": 1,
        "never_visible": 1,
    }
    assert report["skipped"]["scenes"] == {"scene_not_annotated": 0, "scene_folder_missing": 0}
    keys = [(entry["id_scan"], entry["model_index"]) for entry in report["objects"]]
    assert keys == [key for key, truth in dataset.objects.items() if truth.cad_present]
    invisible = report["objects"][keys.index(dataset.invisible)]
    assert (
        invisible["frames_valid"] == invisible["frames_selected"] == []
        and invisible["T_cam_cad"] == {}
    )
    assert dataset.missing_cad not in keys


def test_selected_frames_equal_a_naive_loop_over_the_written_cameras(dataset, inspected):
    _, report = inspected
    picked_some = False
    for entry in report["objects"]:
        truth = dataset.scenes[entry["id_scan"]]
        pixels = {valid["frame"]: valid["mask_pixels"] for valid in entry["frames_valid"]}
        travelled, previous, best = 0.0, None, {}
        for index in truth.usable:  # every usable frame counts towards the travel, seen or not
            centre = truth.cam_to_scan[index][:3, 3]
            travelled += 0.0 if previous is None else float(np.linalg.norm(centre - previous))
            previous = centre
            segment = math.floor(travelled / 0.5)
            if index in pixels and (segment not in best or pixels[index] > best[segment][1]):
                best[segment] = (index, pixels[index])
        assert entry["frames_selected"] == [index for index, _ in best.values()]
        assert set(entry["frames_selected"]) <= set(pixels)
        picked_some = picked_some or len(entry["frames_selected"]) > 1
    assert picked_some


def test_the_report_records_its_settings_and_prints_a_summary(dataset, inspected):
    printed, report = inspected
    assert report["settings"]["scenes"] == ["scene0000_00", "scene0001_00", "scene0002_00"]
    assert [scene["id_scan"] for scene in report["scenes"]] == report["settings"]["scenes"]
    assert {
        key: report["settings"][key]
        for key in ("mask_tolerance", "min_mask_pixels", "segment_length")
    } == {"mask_tolerance": 0.1, "min_mask_pixels": MIN_PIXELS, "segment_length": 0.5}
    usable = sum(len(truth.usable) for truth in dataset.scenes.values())
    total = sum(len(truth.frame_ids) for truth in dataset.scenes.values())
    assert "scenes: 3 scanned" in printed and "objects: 8 visible of 9 scanned" in printed
    assert f"frames: {usable} usable of {total}" in printed and "2 lost_tracking" in printed


def test_listed_scenes_without_a_folder_or_annotations_are_counted_not_fatal(
    dataset, partial_root, tmp_path
):
    listed = ["scene0001_00", "scene0002_00", dataset.unannotated]
    status, printed, report = run(
        dataset, tmp_path / "r.json", "--scenes", *listed, scannet_root=partial_root
    )
    assert status == 0 and [scene["id_scan"] for scene in report["scenes"]] == ["scene0001_00"]
    assert report["skipped"]["scenes"] == {"scene_not_annotated": 1, "scene_folder_missing": 1}
    assert {entry["id_scan"] for entry in report["objects"]} == {"scene0001_00"}
    assert "1 scene_folder_missing" in printed


def test_the_inspect_word_and_categories_are_accepted(dataset, partial_root, tmp_path):
    status, _, report = run(
        dataset, tmp_path / "r.json", "--categories", "table", scannet_root=partial_root
    )
    # only the folder present
    assert status == 0 and report["settings"]["scenes"] == ["scene0001_00"]
    assert [entry["category"] for entry in report["objects"]] == ["table"]
    assert report["skipped"]["objects"]["category_not_selected"] == 1
    argv = [
        "inspect",
        "--scannet-root",
        str(partial_root),
        "--annotations",
        str(dataset.annotations),
        "--appearances",
        str(dataset.appearances),
        "--shapenet-root",
        str(dataset.shapenet_root),
        "--json",
        str(tmp_path / "default.json"),
    ]
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(argv) == 0
    default = json.loads((tmp_path / "default.json").read_text())
    assert (
        default["settings"]["min_mask_pixels"] == 400
        and default["settings"]["mask_tolerance"] == 0.1
    )


def test_an_unreadable_input_is_an_error_naming_it(dataset, tmp_path, capsys):
    missing = tmp_path / "no_annotations.json"
    argv = [
        "--scannet-root",
        str(dataset.scannet_root),
        "--annotations",
        str(missing),
        "--appearances",
        str(dataset.appearances),
        "--shapenet-root",
        str(dataset.shapenet_root),
        "--json",
        str(tmp_path / "o"),
    ]
    assert main(argv) == 2
    assert str(missing) in capsys.readouterr().err and not (tmp_path / "o").exists()
