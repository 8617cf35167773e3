"""The ScanNet SensReader export reader against the fixture's construction and hand-written bad
files."""

import logging
import re
import shutil

import numpy as np
import pytest
import torch
from PIL import Image

from datamodules.scannet_export import (
    ScanNetScene,
    read_camera_pose,
    read_depth,
    read_intrinsics,
    read_scene_list,
)
from geometry.cameras import depth_to_points
from geometry.transforms import transform_points
from tests.fixtures.scan2cad_scene import write_scan2cad_fixture

IDENTITY_POSE = "1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n"


def named(path, message: str, separator: str = ": ") -> str:
    """A ``match`` pattern: the file's path, then ``message`` (a regular expression)."""
    return re.escape(str(path)) + separator + message


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_scan2cad_fixture(tmp_path_factory.mktemp("scan2cad"))


def test_scene_lists_are_read_in_file_order(dataset):
    for split, path in dataset.splits.items():
        assert read_scene_list(path) == dataset.scene_lists[split]


def test_a_scene_list_skips_blank_lines_and_names_the_file_and_line_of_a_bad_one(tmp_path):
    path = tmp_path / "scannetv2_val.txt"
    path.write_text("scene0000_00\n\n  scene0011_01  \n")
    assert read_scene_list(path) == ["scene0000_00", "scene0011_01"]
    path.write_text("scene0000_00\n\nscene12\n")
    with pytest.raises(
        ValueError, match=named(path, "line 3: 'scene12' is not a ScanNet scene id", ", ")
    ):
        read_scene_list(path)
    path.write_text("scene0000_00\nscene0000_00\n")
    with pytest.raises(
        ValueError, match=named(path, "line 2: scene scene0000_00 is listed twice", ", ")
    ):
        read_scene_list(path)


def test_intrinsics_are_the_top_left_of_the_exported_4x4_or_a_plain_3x3(dataset, tmp_path):
    scene = dataset.scannet_root / "scene0000_00"
    assert torch.allclose(
        read_intrinsics(scene / "intrinsic" / "intrinsic_depth.txt"),
        torch.from_numpy(dataset.intrinsics),
        atol=1e-6,
    )
    path = tmp_path / "k.txt"
    path.write_text("577.5 0 318.9\n0 578.7 242.6\n0 0 1\n")
    expected = torch.tensor([[577.5, 0, 318.9], [0, 578.7, 242.6], [0, 0, 1]], dtype=torch.float64)
    assert torch.equal(read_intrinsics(path), expected)


@pytest.mark.parametrize(
    "text, message",
    [
        ("577 0 318 0\n0 578 242 0\n0 0 1 0\n", "intrinsics: expected 16 or 9 numbers, got 12"),
        ("577 0 318\n0 578 x\n0 0 1\n", "intrinsics: could not convert"),
        ("577 0 318\n0 nan 242\n0 0 1\n", "intrinsics contain NaN or inf"),
        ("-577 0 318\n0 578 242\n0 0 1\n", "intrinsics fx = -577.0 must be positive"),
        ("577 0 318\n0 0 242\n0 0 1\n", "intrinsics fy = 0.0 must be positive"),
        ("577 0 318\n0 578 242\n0 0 2\n", r"intrinsics entry \[2, 2\] = 2.0, expected 1.0"),
        (
            "577 0 318 0\n0 578 242 0\n0 0 1 0\n0 0 0.5 1\n",
            r"intrinsics entry \[3, 2\] = 0.5, expected 0.0",
        ),
    ],
)
def test_malformed_intrinsics_name_the_file_and_the_entry(tmp_path, text, message):
    path = tmp_path / "intrinsic_depth.txt"
    path.write_text(text)
    with pytest.raises(ValueError, match=named(path, message)):
        read_intrinsics(path)


def test_poses_are_the_written_trajectory_and_lost_tracking_is_none(dataset):
    truth = dataset.scenes["scene0000_00"]
    folder = dataset.scannet_root / "scene0000_00" / "pose"
    for index, pose in truth.cam_to_scan.items():
        assert np.allclose(read_camera_pose(folder / f"{index}.txt").numpy(), pose, atol=1e-6), (
            index
        )
    assert truth.lost_tracking == (4, 11)
    for index in truth.lost_tracking:
        assert read_camera_pose(folder / f"{index}.txt") is None


@pytest.mark.parametrize(
    "text, message",
    [
        ("1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0\n", "camera pose: expected 16 numbers, got 15"),
        ("1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 1 1\n", r"camera pose last row is \[0.0, 0.0, 1.0, 1.0\]"),
        ("2 0 0 0\n0 2 0 0\n0 0 2 0\n0 0 0 1\n", "camera pose rotation is not a proper rotation"),
        ("1 0 0 0\n0 1 0 0\n0 0 -1 0\n0 0 0 1\n", "camera pose rotation is not a proper rotation"),
    ],
)
def test_malformed_poses_name_the_file(tmp_path, text, message):
    path = tmp_path / "7.txt"
    path.write_text(text)
    with pytest.raises(ValueError, match=named(path, message)):
        read_camera_pose(path)


def test_one_nan_entry_is_lost_tracking(tmp_path):
    path = tmp_path / "3.txt"
    path.write_text(IDENTITY_POSE.replace("0 1 0 0", "0 1 0 nan", 1))
    assert read_camera_pose(path) is None


def test_depth_is_millimetres_over_1000(tmp_path):
    path = tmp_path / "0.png"
    Image.fromarray(np.array([[0, 1000, 1234], [65535, 1, 500]], dtype=np.uint16)).save(path)
    depth = read_depth(path)
    assert depth.dtype == torch.float32
    assert torch.equal(depth, torch.tensor([[0.0, 1.0, 1.234], [65.535, 0.001, 0.5]]))


@pytest.mark.parametrize(
    "image, file_format, message",
    [
        (Image.fromarray(np.zeros((4, 5), np.uint8)), "PNG", "got PNG mode 'L'"),
        (Image.fromarray(np.zeros((4, 5, 3), np.uint8)), "PNG", "got PNG mode 'RGB'"),
        (Image.fromarray(np.zeros((4, 5), np.uint16)), "TIFF", "got TIFF mode"),
    ],
)
def test_depth_that_is_not_a_16_bit_grey_png_names_the_file(tmp_path, image, file_format, message):
    path = tmp_path / "0.png"
    image.save(path, format=file_format)
    with pytest.raises(
        ValueError, match=named(path, f"depth must be a 16-bit single-channel PNG, {message}")
    ):
        read_depth(path)
    path.write_text("not an image")
    with pytest.raises(ValueError, match=named(path, "depth is not a readable image")):
        read_depth(path)


def test_frame_ids_are_sorted_numerically_and_include_frames_missing_one_file(dataset):
    scene = ScanNetScene(dataset.scannet_root / "scene0000_00")
    assert scene.id_scan == "scene0000_00"
    assert scene.frame_ids == list(range(26))  # 15 has no depth file, 22 no pose file
    assert scene.frame_ids.index(10) == scene.frame_ids.index(9) + 1
    assert ScanNetScene(dataset.scannet_root / "scene0001_00").frame_ids == list(range(0, 220, 10))


def test_frames_are_the_usable_ones_and_skips_are_counted_by_reason_with_one_warning(
    dataset, caplog
):
    truth = dataset.scenes["scene0000_00"]
    scene = ScanNetScene(dataset.scannet_root / "scene0000_00")
    with caplog.at_level(logging.WARNING, logger="datamodules.scannet_export"):
        frames = list(scene.frames())
    assert [frame.index for frame in frames] == truth.usable
    assert truth.usable == [i for i in range(26) if i not in (4, 11, 15, 19, 22)]
    assert scene.skipped == {
        "lost_tracking": 2,
        "missing_pose": 1,
        "missing_depth": 1,
        "depth_size": 1,
    }
    assert len(caplog.records) == 1
    assert (
        "scene0000_00: skipped 5 of 26 frames" in caplog.text and "2 lost_tracking" in caplog.text
    )
    for frame in frames:
        assert frame.depth.shape == dataset.image_size and frame.depth.dtype == torch.float32
        assert np.allclose(frame.cam_to_scan.numpy(), truth.cam_to_scan[frame.index], atol=1e-6)


def test_a_clean_scene_skips_nothing_and_does_not_warn(dataset, caplog):
    scene = ScanNetScene(dataset.scannet_root / "scene0001_00")
    with caplog.at_level(logging.WARNING):
        frames = list(scene.frames(depth_size=dataset.image_size))
    assert [frame.index for frame in frames] == dataset.scenes["scene0001_00"].usable
    assert not scene.skipped and not caplog.records


def test_a_given_depth_size_keeps_only_depths_of_that_size(dataset):
    scene = ScanNetScene(dataset.scannet_root / "scene0000_00")
    height, width = dataset.image_size
    assert [frame.index for frame in scene.frames(depth_size=(height // 2, width // 2))] == [19]
    assert scene.skipped["depth_size"] == len(dataset.scenes["scene0000_00"].usable)


def test_the_reference_depth_size_is_the_first_depth_read(tmp_path):
    """Frame 0 (lost, small depth) is never read, so the reference is frame 1's size and frame 2 is
    skipped."""
    (tmp_path / "intrinsic").mkdir()
    (tmp_path / "intrinsic" / "intrinsic_depth.txt").write_text("5 0 2\n0 5 2\n0 0 1\n")
    for sub in ("depth", "pose"):
        (tmp_path / sub).mkdir()
    for index, (size, pose) in enumerate(
        [((2, 3), "-inf " * 16), ((4, 5), IDENTITY_POSE), ((2, 3), IDENTITY_POSE)]
    ):
        Image.fromarray(np.full(size, 1500, np.uint16)).save(tmp_path / "depth" / f"{index}.png")
        (tmp_path / "pose" / f"{index}.txt").write_text(pose)
    scene = ScanNetScene(tmp_path)
    assert [frame.index for frame in scene.frames()] == [1]
    assert scene.skipped == {"lost_tracking": 1, "depth_size": 1}


def test_measured_points_lie_on_the_floor_or_above(dataset):
    """Depth units, intrinsics and pose direction together: unprojected into scan coordinates, no
    point is below the floor plane z = 0 and many are on it."""
    scene = ScanNetScene(dataset.scannet_root / "scene0002_00")
    for frame in scene.frames():
        valid = frame.depth > 0
        points = depth_to_points(frame.depth.double()[None], scene.intrinsics[None])[0][valid]
        height = transform_points(frame.cam_to_scan, points)[:, 2]
        assert height.min() > -0.003, frame.index
        assert (height.abs() < 0.003).float().mean() > 0.3, frame.index


def test_a_missing_scene_folder_or_intrinsics_file_is_named(dataset, tmp_path):
    with pytest.raises(FileNotFoundError, match="scene9999_00"):
        ScanNetScene(dataset.scannet_root / "scene9999_00")
    copy = tmp_path / "scene0002_00"
    shutil.copytree(dataset.scannet_root / "scene0002_00", copy)
    (copy / "intrinsic" / "intrinsic_depth.txt").unlink()
    with pytest.raises(
        FileNotFoundError, match=re.escape(str(copy / "intrinsic" / "intrinsic_depth.txt"))
    ):
        ScanNetScene(copy)


def test_a_bad_frame_file_name_or_pose_inside_a_scene_is_named(dataset, tmp_path):
    copy = tmp_path / "scene0002_00"
    shutil.copytree(dataset.scannet_root / "scene0002_00", copy)
    (copy / "pose" / "3.txt").write_text("1 0 0\n")
    with pytest.raises(
        ValueError, match=named(copy / "pose" / "3.txt", "camera pose: expected 16 numbers")
    ):
        list(ScanNetScene(copy).frames())
    (copy / "depth" / "frame-000001.png").touch()
    with pytest.raises(ValueError, match="frame-000001.png: frame file name is not a frame index"):
        ScanNetScene(copy)
