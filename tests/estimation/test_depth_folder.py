"""The depth folder layout: written and read back (millimetre depth), and every bad file named in
its error."""

import numpy as np
import pytest
import torch
from PIL import Image

from estimation.depth_folder import (
    DepthFolderError,
    frame_names,
    read_depth_folder,
    write_depth_folder,
)
from geometry.rotations import rotation_about_y

H, W = 6, 8


def make_frames(count=3):
    generator = torch.Generator().manual_seed(0)
    intrinsics = torch.tensor([[10.0, 0, 3.5], [0, 11.0, 2.5], [0, 0, 1]])
    frames = []
    for k in range(count):
        depth = 0.5 + 2.0 * torch.rand(H, W, generator=generator)
        depth[0, 0] = 0.0  # no measurement
        mask = torch.rand(H, W, generator=generator) > 0.5
        pose = torch.eye(4)
        pose[:3, :3] = rotation_about_y(torch.tensor([0.3 * k]))[0]
        pose[:3, 3] = torch.tensor([0.1 * k, -0.2, 1.5])
        frames.append((depth, mask, intrinsics, pose))
    return frames


@pytest.fixture
def folder(tmp_path):
    return write_depth_folder(tmp_path / "frames", make_frames())


def test_round_trip(folder):
    frames = make_frames()
    read = read_depth_folder(folder)
    assert frame_names(folder) == ["000000", "000001", "000002"] and len(read) == 3
    for (depth, mask, intrinsics, pose), got in zip(frames, read, strict=True):
        assert got.depth.dtype == torch.float32 and got.depth.shape == (H, W)
        torch.testing.assert_close(got.depth, depth, rtol=0, atol=1e-3)  # millimetres
        assert got.depth[0, 0] == 0
        assert got.mask.dtype == torch.bool and torch.equal(got.mask, mask)
        assert torch.equal(got.intrinsics, intrinsics) and torch.equal(got.world_from_camera, pose)
    depth, mask, intrinsics, pose = read[1]  # unpacks as add_frame's arguments


def test_frames_in_sorted_name_order(tmp_path):
    frames = make_frames(2)
    folder = write_depth_folder(tmp_path / "f", frames, names=["b", "a"])
    read = read_depth_folder(folder)
    assert frame_names(folder) == ["a", "b"]
    assert torch.equal(read[0].world_from_camera, frames[1][3])


def test_numbered_frames_come_in_numeric_order(tmp_path):
    """ScanNet's frame files are unpadded (0 … 11): as text 10 and 11 came before 2."""
    frames = make_frames(12)
    folder = write_depth_folder(tmp_path / "f", frames, names=[str(i) for i in range(12)])
    assert frame_names(folder) == [str(i) for i in range(12)]
    assert torch.equal(read_depth_folder(folder)[2].world_from_camera, frames[2][3])
    mixed = write_depth_folder(
        tmp_path / "g", make_frames(4), names=["frame10", "frame9", "frame9b", "a"]
    )
    assert frame_names(mixed) == ["a", "frame9", "frame9b", "frame10"]


def _write_text(path, text):
    path.write_text(text)


BAD_FILES = {
    "missing mask": ("mask/000001.png", lambda p: p.unlink(), FileNotFoundError, "mask"),
    "missing pose": ("pose/000002.txt", lambda p: p.unlink(), FileNotFoundError, "pose"),
    "missing intrinsics": ("intrinsics.txt", lambda p: p.unlink(), FileNotFoundError, "intrinsics"),
    "extra pose": (
        "pose/000009.txt",
        lambda p: _write_text(p, "1 0 0 0\n" * 4),
        DepthFolderError,
        "pose",
    ),
    "mask size": (
        "mask/000001.png",
        lambda p: Image.fromarray(np.zeros((H, W + 1), np.uint8)).save(p),
        DepthFolderError,
        "mask: size 9×6",
    ),
    "frame size": (
        "depth/000002.png",
        lambda p: Image.fromarray(np.zeros((H + 1, W), np.uint16)).save(p),
        DepthFolderError,
        "depth: size",
    ),
    "8-bit depth": (
        "depth/000000.png",
        lambda p: Image.fromarray(np.zeros((H, W), np.uint8)).save(p),
        DepthFolderError,
        "depth: expected a 16-bit PNG",
    ),
    "rgb mask": (
        "mask/000000.png",
        lambda p: Image.fromarray(np.zeros((H, W, 3), np.uint8)).save(p),
        DepthFolderError,
        "mask: expected a single-channel",
    ),
    "not a png": (
        "depth/000001.png",
        lambda p: _write_text(p, "hello"),
        DepthFolderError,
        "depth: not a readable",
    ),
    "3×4 pose": (
        "pose/000001.txt",
        lambda p: _write_text(p, "1 0 0 0\n0 1 0 0\n0 0 1 0\n"),
        DepthFolderError,
        "pose: expected 4×4, got 3×4",
    ),
    "non-finite pose": (
        "pose/000000.txt",
        lambda p: _write_text(p, "-inf -inf -inf -inf\n" * 4),
        DepthFolderError,
        "pose: non-finite",
    ),
    "text in pose": (
        "pose/000000.txt",
        lambda p: _write_text(p, "a b c d\n" * 4),
        DepthFolderError,
        "pose: not whitespace-separated numbers",
    ),
    "non-rigid pose": (
        "pose/000001.txt",
        lambda p: _write_text(p, "2 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n"),
        DepthFolderError,
        "pose: the top-left 3×3 is not a rotation",
    ),
    "bad last row": (
        "pose/000001.txt",
        lambda p: _write_text(p, "1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 1 1\n"),
        DepthFolderError,
        "pose: the last row",
    ),
    "4×4 intrinsics": (
        "intrinsics.txt",
        lambda p: _write_text(p, "1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n"),
        DepthFolderError,
        "intrinsics: expected 3×3, got 4×4",
    ),
    "nan intrinsics": (
        "intrinsics.txt",
        lambda p: _write_text(p, "nan 0 1\n0 1 1\n0 0 1\n"),
        DepthFolderError,
        "intrinsics: non-finite",
    ),
    "zero focal length": (
        "intrinsics.txt",
        lambda p: _write_text(p, "0 0 1\n0 1 1\n0 0 1\n"),
        DepthFolderError,
        "intrinsics: focal lengths",
    ),
}


@pytest.mark.parametrize("case", BAD_FILES)
def test_errors_name_the_file_and_the_field(folder, case):
    relative, damage, error, field = BAD_FILES[case]
    damage(folder / relative)
    with pytest.raises(error) as raised:
        read_depth_folder(folder)
    assert str(folder / relative) in str(raised.value) and field in str(raised.value)


def test_missing_folders_are_named(tmp_path, folder):
    with pytest.raises(FileNotFoundError, match="no such depth folder"):
        read_depth_folder(tmp_path / "nowhere")
    for path in (folder / "mask").iterdir():
        path.unlink()
    (folder / "mask").rmdir()
    with pytest.raises(FileNotFoundError, match=f"{folder / 'mask'}: no such folder"):
        read_depth_folder(folder)


def test_writing_refuses_what_the_layout_cannot_hold(tmp_path):
    frames = make_frames(2)
    with pytest.raises(ValueError, match="intrinsics differ"):
        write_depth_folder(
            tmp_path / "a", [frames[0], (*frames[1][:2], frames[1][2] * 2, frames[1][3])]
        )
    with pytest.raises(ValueError, match="depth must be finite"):
        write_depth_folder(tmp_path / "b", [(frames[0][0] * float("nan"), *frames[0][1:])])
    with pytest.raises(ValueError, match="65.535"):
        write_depth_folder(tmp_path / "c", [(frames[0][0] + 100, *frames[0][1:])])
