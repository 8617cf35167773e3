"""A plain folder of depth frames of one object over a trajectory, read and written without any
dataset code.

Layout (every frame ``<frame>`` has one file in each of the three sub-folders; frames are taken in
natural name order — runs of digits compared as numbers, so ScanNet's unpadded ``0``, ``1``, …,
``10``, ``11`` come in that order as ``000000``, ``000001``, … do)::

    <folder>/
        intrinsics.txt      3×3 K, whitespace-separated rows (OpenCV, pixels; one camera for all
                            frames)
        depth/<frame>.png   uint16 z-depth in millimetres, 0 = no measurement
        mask/<frame>.png    8- or 16-bit single channel, non-zero = the object's pixels (same size
                            as depth)
        pose/<frame>.txt    4×4 T_world_cam, camera-to-world, rigid, whitespace-separated rows
                            (the ScanNet SensReader convention: x_world = T @ x_cam, metres)

Cameras are OpenCV (x right, y down, z forward) and depth is z-depth (docs/conventions.md). The
world frame is whatever the poses share. :func:`read_depth_folder` returns what
:meth:`estimation.online.OnlineEstimator.add_frame` takes: ``(depth (H, W) float32 metres, mask (H,
W) bool, K (3, 3), T_world_cam (4, 4))`` per frame. Every problem is a :class:`DepthFolderError` (or
``FileNotFoundError`` for a missing file) naming the file and the field.

:func:`write_depth_folder` writes the layout (to convert data, and in tests): depth is rounded to
whole millimetres (so depth below 0.5 mm becomes 0, no measurement), at most 65.535 m.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch

MILLIMETRES_PER_METRE = 1000.0
RIGID_TOLERANCE = 1e-3
"""The largest |RᵀR − I| entry (and |det R − 1|) a pose's rotation part may have."""


class DepthFolderError(ValueError):
    """A file of a depth folder that cannot be used, with the file and the field in the message."""


class DepthFrame(NamedTuple):
    """One frame, as :meth:`~estimation.online.OnlineEstimator.add_frame` takes it."""

    depth: torch.Tensor  # (H, W) float32 metres, 0 = no measurement
    mask: torch.Tensor  # (H, W) bool
    intrinsics: torch.Tensor  # (3, 3) float32
    world_from_camera: torch.Tensor  # (4, 4) float32 T_world_cam


def natural_key(name: str) -> list:
    """Sort key of a frame name: its runs of digits as integers, the rest as text (``"2" <
    "10"``)."""
    return [
        (0, int(part), part) if part.isdigit() else (1, 0, part)
        for part in re.split(r"(\d+)", name)
    ]


def frame_names(folder: str | Path) -> list[str]:
    """The frames of ``folder`` in natural order (:func:`natural_key`): the stems of
    ``depth/*.png``, checked against ``mask/*.png`` and ``pose/*.txt`` (the same names in all
    three)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: no such depth folder")
    found = {}
    for sub, suffix in (("depth", ".png"), ("mask", ".png"), ("pose", ".txt")):
        if not (folder / sub).is_dir():
            raise FileNotFoundError(
                f"{folder / sub}: no such folder ({sub}/<frame>{suffix} expected)"
            )
        found[sub] = {path.stem for path in (folder / sub).glob(f"*{suffix}") if path.is_file()}
    names = sorted(found["depth"], key=natural_key)
    if not names:
        raise DepthFolderError(f"{folder / 'depth'}: depth: no <frame>.png files")
    for sub, suffix in (("mask", ".png"), ("pose", ".txt")):
        missing, extra = sorted(found["depth"] - found[sub]), sorted(found[sub] - found["depth"])
        if missing:
            raise FileNotFoundError(
                f"{folder / sub / (missing[0] + suffix)}: {sub}: missing for depth/{missing[0]}.png"
                + (f" (and {len(missing) - 1} more frames)" if len(missing) > 1 else "")
            )
        if extra:
            raise DepthFolderError(
                f"{folder / sub / (extra[0] + suffix)}: {sub}: no depth/{extra[0]}.png for it"
                + (f" (and {len(extra) - 1} more files)" if len(extra) > 1 else "")
            )
    return names


def read_depth_folder(folder: str | Path) -> list[DepthFrame]:
    """Every frame of ``folder`` (layout in the module docstring), in natural name order.

    Raises:
        FileNotFoundError: a missing folder, ``intrinsics.txt`` or per-frame file (named).
        DepthFolderError: a file that cannot be read or holds the wrong thing: depth not a uint16
            single-channel PNG, a mask of another size than its depth, frames of different sizes,
            intrinsics not 3×3 or a pose not 4×4, non-finite values, a pose that is not rigid
            (named, with the field).
    """
    folder = Path(folder)
    names = frame_names(folder)
    intrinsics = _read_matrix(folder / "intrinsics.txt", "intrinsics", (3, 3))
    if not (intrinsics[0, 0] > 0 and intrinsics[1, 1] > 0):
        raise DepthFolderError(
            f"{folder / 'intrinsics.txt'}: intrinsics: focal lengths must be positive, got "
            f"fx={intrinsics[0, 0]}, fy={intrinsics[1, 1]}"
        )
    frames, size = [], None
    for name in names:
        depth_path, mask_path = folder / "depth" / f"{name}.png", folder / "mask" / f"{name}.png"
        depth = _read_png(depth_path, "depth")
        if depth.dtype != np.uint16:
            raise DepthFolderError(
                f"{depth_path}: depth: expected a 16-bit PNG of millimetres, got {depth.dtype}"
            )
        if size is not None and depth.shape != size:
            raise DepthFolderError(
                f"{depth_path}: depth: size {depth.shape[1]}×{depth.shape[0]} (W×H) differs from "
                f"the first frame's {size[1]}×{size[0]}"
            )
        size = depth.shape
        mask = _read_png(mask_path, "mask")
        if mask.shape != depth.shape:
            raise DepthFolderError(
                f"{mask_path}: mask: size {mask.shape[1]}×{mask.shape[0]} (W×H) differs from the "
                f"depth's {depth.shape[1]}×{depth.shape[0]} ({depth_path})"
            )
        pose_path = folder / "pose" / f"{name}.txt"
        pose = _read_matrix(pose_path, "pose", (4, 4))
        _check_rigid(pose, pose_path)
        metres = depth.astype(np.float32) / np.float32(MILLIMETRES_PER_METRE)
        frames.append(
            DepthFrame(
                torch.from_numpy(metres),
                torch.from_numpy(mask != 0),
                torch.from_numpy(intrinsics),
                torch.from_numpy(pose),
            )
        )
    return frames


def write_depth_folder(
    folder: str | Path, frames: Iterable[Sequence], names: Sequence[str] | None = None
) -> Path:
    """Write ``frames`` — ``(depth (H, W) metres, mask (H, W), K (3, 3), T_world_cam (4, 4))``
    tensors or arrays, one ``K`` for all — in the layout of the module docstring; ``names`` default
    to ``000000``, ``000001``, …. Existing files of the same names are replaced (others are left:
    write to an empty folder)."""
    folder = Path(folder)
    frames = [
        tuple(np.asarray(torch.as_tensor(part).detach().cpu()) for part in frame)
        for frame in frames
    ]
    names = [f"{index:06d}" for index in range(len(frames))] if names is None else list(names)
    if len(names) != len(frames) or len(set(names)) != len(names):
        raise ValueError(f"names: expected {len(frames)} distinct names, got {names}")
    if not frames:
        raise ValueError("frames: nothing to write")
    intrinsics = frames[0][2]
    for sub in ("depth", "mask", "pose"):
        (folder / sub).mkdir(parents=True, exist_ok=True)
    for name, (depth, mask, frame_intrinsics, pose) in zip(names, frames, strict=True):
        if frame_intrinsics.shape != (3, 3) or not np.array_equal(frame_intrinsics, intrinsics):
            raise ValueError(
                f"frame {name}: intrinsics differ from the first frame's (one intrinsics.txt for "
                "all)"
            )
        if depth.ndim != 2 or mask.shape != depth.shape:
            raise ValueError(
                f"frame {name}: depth {depth.shape} and mask {mask.shape} must be the same (H, W)"
            )
        if not np.isfinite(depth).all() or (depth < 0).any() or depth.max(initial=0) > 65.535:
            raise ValueError(f"frame {name}: depth must be finite, in [0, 65.535] metres")
        if pose.shape != (4, 4):
            raise ValueError(f"frame {name}: pose must be 4×4, got {pose.shape}")
        millimetres = np.round(depth.astype(np.float64) * MILLIMETRES_PER_METRE).astype(np.uint16)
        _write_png(folder / "depth" / f"{name}.png", millimetres)
        _write_png(folder / "mask" / f"{name}.png", np.where(mask != 0, 255, 0).astype(np.uint8))
        np.savetxt(folder / "pose" / f"{name}.txt", pose, fmt=_number_format(pose))
    np.savetxt(folder / "intrinsics.txt", intrinsics, fmt=_number_format(intrinsics))
    return folder


def _number_format(array: np.ndarray) -> str:
    """Enough digits for the array's values to read back exactly (float32: 9, else 17)."""
    return "%.9g" if array.dtype == np.float32 else "%.17g"


def _read_png(path: Path, field: str) -> np.ndarray:
    from PIL import Image

    if not path.is_file():
        raise FileNotFoundError(f"{path}: {field}: no such file")
    try:
        with Image.open(path) as image:
            array = np.array(image)
    except Exception as error:  # noqa: BLE001 (PIL raises many kinds for a bad file)
        raise DepthFolderError(f"{path}: {field}: not a readable PNG ({error})") from error
    if array.ndim != 2:
        raise DepthFolderError(
            f"{path}: {field}: expected a single-channel image, got shape {array.shape}"
        )
    if array.dtype == np.int32 and field == "depth" and array.min() >= 0 and array.max() <= 65535:
        # some PIL versions open 16-bit PNGs as 32-bit integers ("I")
        array = array.astype(np.uint16)
    return array


def _write_png(path: Path, array: np.ndarray) -> None:
    from PIL import Image

    Image.fromarray(array).save(path, format="PNG")


def _read_matrix(path: Path, field: str, shape: tuple[int, int]) -> np.ndarray:
    if not path.is_file():
        raise FileNotFoundError(f"{path}: {field}: no such file")
    try:
        matrix = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except ValueError as error:
        raise DepthFolderError(
            f"{path}: {field}: not whitespace-separated numbers ({error})"
        ) from error
    if matrix.shape != shape:
        hint = (
            " (ScanNet's intrinsic_depth.txt is 4×4: write its top-left 3×3)"
            if field == "intrinsics"
            else ""
        )
        raise DepthFolderError(
            f"{path}: {field}: expected {shape[0]}×{shape[1]}, got "
            f"{'×'.join(map(str, matrix.shape))}{hint}"
        )
    if not np.isfinite(matrix).all():
        raise DepthFolderError(
            f"{path}: {field}: non-finite values (ScanNet marks frames without a pose with -inf; "
            "leave such frames out)"
        )
    return matrix.astype(np.float32)


def _check_rigid(pose: np.ndarray, path: Path) -> None:
    rotation = pose[:3, :3].astype(np.float64)
    if not np.allclose(pose[3], [0, 0, 0, 1], atol=1e-6):
        raise DepthFolderError(
            f"{path}: pose: the last row must be 0 0 0 1, got {pose[3].tolist()}"
        )
    error = np.abs(rotation.T @ rotation - np.eye(3)).max()
    if error > RIGID_TOLERANCE or abs(np.linalg.det(rotation) - 1.0) > RIGID_TOLERANCE:
        raise DepthFolderError(
            f"{path}: pose: the top-left 3×3 is not a rotation (|RᵀR − I| up to {error:.2g}, det "
            f"{np.linalg.det(rotation):.4g}); T_world_cam must be rigid"
        )
