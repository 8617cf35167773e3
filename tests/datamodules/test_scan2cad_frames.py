"""The per-object frame pass and its cache against the fixture's own construction: its bad frames,
its poses (masks re-rendered here from the writer's pose), and a naive selection loop over its
camera positions."""

import dataclasses
import logging
import math

import numpy as np
import pytest
import torch
from PIL import Image

import datamodules.scan2cad_frames as frames_module
from datamodules.object_masks import MaskPolicy
from datamodules.scan2cad_frames import FrameIndexCache, _frustum_planes, _in_view, scan_scene
from datamodules.scan2cad_objects import index_objects
from datamodules.scannet_export import ScanNetScene
from geometry.transforms import sim3_matrix
from shapes.rendering import DepthNormalRenderer
from shapes.shapenet import load_model
from tests.fixtures.scan2cad_scene import write_scan2cad_fixture

POLICY = MaskPolicy(tolerance=0.1, min_pixels=150)  # 400 is for 640 × 480; the fixture is 160 × 120
# pixels a mask may differ by between the written pose (6 decimals in the files) and the exact one
SLACK = 3


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_scan2cad_fixture(tmp_path_factory.mktemp("scan2cad"))


@pytest.fixture(scope="module")
def inputs(dataset):
    """``{id_scan: (scene, objects, models)}`` of every annotated scene."""
    result = {}
    for split in ("train", "val", "test"):
        for obj in index_objects(
            dataset.annotations,
            dataset.appearances,
            dataset.scene_lists[split],
            dataset.shapenet_root,
        ).objects:
            if obj.id_scan not in result:
                result[obj.id_scan] = (ScanNetScene(dataset.scannet_root / obj.id_scan), [], {})
            result[obj.id_scan][1].append(obj)
            result[obj.id_scan][2][obj.catid_cad, obj.id_cad] = load_model(
                dataset.shapenet_root, obj.catid_cad, obj.id_cad
            )
    return result


@pytest.fixture(scope="module")
def scanned(inputs):
    return {
        id_scan: scan_scene(scene, objects, models, POLICY)
        for id_scan, (scene, objects, models) in inputs.items()
    }


@pytest.fixture
def render_calls(monkeypatch):
    """How often ``object_mask`` is called by the module under test."""
    calls = []

    def counting(*args, **kwargs):
        calls.append(1)
        return original(*args, **kwargs)

    original = frames_module.object_mask
    monkeypatch.setattr(frames_module, "object_mask", counting)
    return calls


def contents(frames):
    """Everything a SceneFrames says, as plain comparable values."""
    return (
        frames.id_scan,
        [(entry.obj.key, entry.valid, entry.selected) for entry in frames.objects],
        frames.skipped_frames,
        frames.usable_frames,
        frames.depth_size,
    )


def naive_selection(scene_truth, valid, segment_length):
    """The paper's pick, by hand: walk the usable frames, sum the camera travel, keep per 50 cm
    segment the visible frame with the most pixels (the earliest on ties)."""
    pixels = dict(valid)
    travelled, previous, best = 0.0, None, {}
    for index in scene_truth.usable:
        centre = scene_truth.cam_to_scan[index][:3, 3]
        if previous is not None:
            travelled += float(np.linalg.norm(centre - previous))
        previous = centre
        segment = math.floor(travelled / segment_length)
        if index in pixels and (segment not in best or pixels[index] > best[segment][1]):
            best[segment] = (index, pixels[index])
    return tuple(index for index, _ in best.values())


def test_scene_counts_match_the_frames_written(dataset, scanned):
    for id_scan, frames in scanned.items():
        truth = dataset.scenes[id_scan]
        assert frames.usable_frames == len(truth.usable)
        assert frames.skipped_frames == {
            "missing_pose": len(truth.missing_pose),
            "lost_tracking": len(truth.lost_tracking),
            "missing_depth": len(truth.missing_depth),
            "depth_size": len(truth.wrong_size),
        }
        assert frames.depth_size == dataset.image_size
    assert sum(scanned["scene0000_00"].skipped_frames.values()) == 5


def test_bad_frames_are_never_valid_and_valid_frames_are_in_order(dataset, scanned):
    for id_scan, frames in scanned.items():
        truth = dataset.scenes[id_scan]
        bad = set(truth.lost_tracking + truth.missing_depth + truth.wrong_size + truth.missing_pose)
        for entry in frames.objects:
            indices = [index for index, _ in entry.valid]
            assert (
                indices == sorted(indices)
                and set(indices) <= set(truth.usable)
                and not bad & set(indices)
            )
            assert all(pixels >= POLICY.min_pixels for _, pixels in entry.valid)
    assert {4, 11, 15, 19, 22} <= set(dataset.scenes["scene0000_00"].frame_ids)


def test_mask_pixels_match_a_render_from_the_written_pose(dataset, scanned, inputs):
    """Each object re-rendered here from the fixture's own pose and cameras; kept pixels counted by
    hand."""
    renderer = DepthNormalRenderer(*dataset.image_size)
    for id_scan, frames in scanned.items():
        truth_scene, (_, _, models) = dataset.scenes[id_scan], inputs[id_scan]
        for entry in frames.objects:
            truth = dataset.objects[entry.obj.key]
            pose = np.eye(4)
            pose[:3, :3], pose[:3, 3] = truth.rotation * truth.scale, truth.translation
            valid = dict(entry.valid)
            for index in truth_scene.usable:
                observed = (
                    np.array(Image.open(dataset.scannet_root / id_scan / "depth" / f"{index}.png"))
                    / 1000.0
                )
                view = renderer.render(
                    models[truth.catid, truth.id_cad].mesh,
                    dataset.intrinsics,
                    truth_scene.cam_to_scan[index],
                    pose,
                )
                kept = int(
                    (
                        view.mask
                        & (observed > 0)
                        & (np.abs(view.depth - observed) <= POLICY.tolerance)
                    ).sum()
                )
                if kept >= POLICY.min_pixels + SLACK:
                    assert abs(valid.get(index, 0) - kept) <= SLACK, (entry.obj.key, index)
                elif kept < POLICY.min_pixels - SLACK:
                    assert index not in valid, (entry.obj.key, index)
    renderer.close()
    seen = {entry.obj.key for frames in scanned.values() for entry in frames.objects if entry.valid}
    assert seen == {
        key for key, truth in dataset.objects.items() if truth.visible and truth.cad_present
    }


def test_the_object_behind_every_camera_has_no_frames(dataset, scanned):
    entry = next(e for e in scanned[dataset.invisible[0]].objects if e.obj.key == dataset.invisible)
    assert entry.valid == () and entry.selected == ()


@pytest.mark.parametrize("segment_length", [0.5, 0.3])
def test_selection_equals_a_naive_loop_over_the_usable_frames(
    dataset, scanned, inputs, segment_length
):
    results = (
        scanned
        if segment_length == 0.5
        else {"scene0000_00": scan_scene(*inputs["scene0000_00"], POLICY, segment_length)}
    )
    for id_scan, frames in results.items():
        for entry in frames.objects:
            valid_frames = [index for index, _ in entry.valid]
            assert set(entry.selected) <= set(valid_frames) and list(entry.selected) == sorted(
                entry.selected
            )
            assert entry.selected == naive_selection(
                dataset.scenes[id_scan], entry.valid, segment_length
            )
    # the arc is > 2 m long, so every object seen throughout is picked several times
    assert all(
        len(entry.selected) >= 4
        for entry in results["scene0000_00"].objects
        if len(entry.valid) > 15
    )


def test_the_frustum_test_drops_only_frames_the_render_finds_empty(inputs, scanned, render_calls):
    scene, objects, models = inputs["scene0000_00"]
    everything = scan_scene(scene, objects, models, POLICY, frustum_test=False)
    rendered_all = len(render_calls)
    assert rendered_all == everything.usable_frames * len(objects)
    assert contents(everything) == contents(scanned["scene0000_00"])
    render_calls.clear()
    scan_scene(scene, objects, models, POLICY)
    # the chair behind the cameras, at least
    assert len(render_calls) <= rendered_all - everything.usable_frames


def test_the_sphere_test_keeps_every_sphere_with_a_point_in_view(dataset):
    """Random cameras and spheres; points sampled on each sphere projected by hand."""
    generator = np.random.default_rng(0)
    height, width = dataset.image_size
    planes = _frustum_planes(dataset.intrinsics, height, width)
    directions = generator.normal(size=(400, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    kept_some = dropped_some = False
    for _ in range(30):
        rotation = torch.linalg.qr(torch.tensor(generator.normal(size=(3, 3))))[0]
        rotation *= torch.linalg.det(rotation)
        camera = sim3_matrix(
            rotation, torch.ones(3, dtype=torch.float64), torch.tensor(generator.normal(size=3))
        )
        centres, radii = (
            generator.normal(scale=3.0, size=(50, 3)),
            generator.uniform(0.05, 1.0, size=50),
        )
        kept = _in_view(planes, camera.numpy(), centres, radii)
        for centre, radius, keep in zip(centres, radii, kept, strict=True):
            points = (centre + radius * directions - camera[:3, 3].numpy()) @ camera[:3, :3].numpy()
            front = points[points[:, 2] > 1e-6]
            pixels = front @ dataset.intrinsics.T
            u, v = pixels[:, 0] / pixels[:, 2], pixels[:, 1] / pixels[:, 2]
            seen = ((u >= -0.5) & (u <= width - 0.5) & (v >= -0.5) & (v <= height - 0.5)).any()
            assert keep or not seen
            kept_some, dropped_some = kept_some or bool(seen), dropped_some or not keep
    assert kept_some and dropped_some


def test_the_cache_reuses_its_file_and_rescans_when_a_setting_changes(
    tmp_path, inputs, render_calls, caplog
):
    scene, objects, models = inputs["scene0001_00"]
    cache = FrameIndexCache(tmp_path / "frames")
    first = cache.get_or_scan(scene, objects, models, POLICY)
    assert render_calls and cache.scanned == 1 and cache.path("scene0001_00").is_file()
    assert [path.name for path in (tmp_path / "frames").iterdir()] == ["scene0001_00.json"]
    render_calls.clear()
    again = cache.get_or_scan(scene, objects, models, POLICY)
    assert not render_calls and cache.reused == 1 and contents(again) == contents(first)
    assert [entry.obj for entry in again.objects] == list(objects)

    shifted = objects[1].raw_to_scan.clone()
    shifted[0, 3] += 0.01
    moved = dataclasses.replace(objects[1], raw_to_scan=shifted)
    changes = [
        (objects, MaskPolicy(0.05, POLICY.min_pixels), 0.5),
        (objects, MaskPolicy(0.1, 300), 0.5),
        (objects, POLICY, 0.25),
        (objects[:1], POLICY, 0.5),
        ([objects[0], moved], POLICY, 0.5),
    ]
    fewer = ScanNetScene(scene.scene_dir)
    fewer.frame_ids = fewer.frame_ids[:-1]
    for changed_scene, changed, policy, segment_length in [
        (scene, *change) for change in changes
    ] + [(fewer, objects, POLICY, 0.5)]:
        cache.get_or_scan(scene, objects, models, POLICY)  # the file holds the first settings again
        render_calls.clear()
        result = cache.get_or_scan(changed_scene, changed, models, policy, segment_length)
        assert render_calls, (policy, segment_length, len(changed), len(changed_scene.frame_ids))
    assert result.usable_frames == len(scene.frame_ids) - 1

    cache.get_or_scan(scene, objects, models, POLICY)
    render_calls.clear()
    # an edited pose: the old selection may be wrong
    pose = sorted((scene.scene_dir / "pose").glob("*.txt"))[0]
    pose.write_text(pose.read_text() + "\n")
    cache.get_or_scan(scene, objects, models, POLICY)
    assert render_calls, "an edited pose file must invalidate the cached frame selection"
    render_calls.clear()
    cache.get_or_scan(scene, objects, models, POLICY)
    assert not render_calls  # and the new file is reused

    cache.path("scene0001_00").write_text("{not json")
    render_calls.clear()
    with caplog.at_level(logging.WARNING, logger="datamodules.scan2cad_frames"):
        assert contents(cache.get_or_scan(scene, objects, models, POLICY)) == contents(first)
    assert render_calls and "scene0001_00.json" in caplog.text


def test_objects_of_another_scene_or_without_a_model_are_refused(inputs):
    scene, objects, models = inputs["scene0001_00"]
    other = inputs["scene0002_00"][1][0]
    with pytest.raises(ValueError, match="scene0002_00"):
        scan_scene(scene, [other], models)
    with pytest.raises(ValueError, match=objects[0].id_cad):
        scan_scene(scene, objects, {})
