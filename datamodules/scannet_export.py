"""Reading ScanNet scenes as exported by its SensReader, and ScanNet's scene lists.

One scene folder ``<scannet_root>/<id_scan>/`` holds (docs/data_formats.md):

- ``depth/<i>.png``: 16-bit single-channel PNG, depth in millimetres, 0 = no measurement;
- ``pose/<i>.txt``: 4 × 4 camera-to-scan ``T_scan_cam`` (OpenCV camera axes, scan coordinates z-up,
  metres); frames where tracking was lost hold ``-inf`` or NaN;
- ``intrinsic/intrinsic_depth.txt``: 4 × 4 ``[[fx, 0, cx, 0], [0, fy, cy, 0], [0, 0, 1, 0], [0, 0,
  0, 1]]``.

Frame indices ``i`` are plain integers, not zero-padded: they are sorted numerically. Unusable
frames are skipped and counted by reason (:data:`SKIP_REASONS`), with one warning per scene;
malformed files are errors that name the file.
"""

from __future__ import annotations

import logging
import re
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from PIL import Image, UnidentifiedImageError

logger = logging.getLogger(__name__)

SCENE_ID = re.compile(r"scene\d{4}_\d{2}")
INTRINSICS_FILE = Path("intrinsic") / "intrinsic_depth.txt"
SKIP_REASONS = ("missing_pose", "lost_tracking", "missing_depth", "depth_size")
"""Why :meth:`ScanNetScene.frames` skips a frame, in the order the checks are made."""
_DEPTH_MODES = ("I;16", "I;16B", "I;16L", "I")  # Pillow < 10 opens 16-bit grey PNGs as "I"


def read_scene_list(path: str | Path) -> list[str]:
    """Scene ids of a ``scannetv2_<split>.txt`` (one a line, blank lines skipped), in file order.

    Raises:
        ValueError: naming the file and line of a line that is not a scene id (``scene0000_00``) or
            that repeats an earlier one.
    """
    path = Path(path)
    scenes: list[str] = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        scene = line.strip()
        if not scene:
            continue
        if not SCENE_ID.fullmatch(scene):
            raise ValueError(
                f"{path}, line {number}: {scene!r} is not a ScanNet scene id like 'scene0000_00'"
            )
        if scene in scenes:
            raise ValueError(f"{path}, line {number}: scene {scene} is listed twice")
        scenes.append(scene)
    return scenes


def _read_numbers(path: Path, counts: tuple[int, ...], what: str) -> torch.Tensor:
    """The whitespace-separated numbers of a text file as (n,) float64; ``n`` must be one of
    ``counts``."""
    words = path.read_text().split()
    try:
        values = [float(word) for word in words]
    except ValueError as error:
        raise ValueError(f"{path}: {what}: {error}") from None
    if len(values) not in counts:
        expected = " or ".join(str(n) for n in counts)
        raise ValueError(f"{path}: {what}: expected {expected} numbers, got {len(values)}")
    return torch.tensor(values, dtype=torch.float64)


def read_intrinsics(path: str | Path) -> torch.Tensor:
    """``K`` (3, 3) float64 of an ``intrinsic_depth.txt`` (the 4 × 4 of the export, or a plain 3 ×
    3).

    Raises:
        ValueError: naming the file and the entry when a number is missing or non-finite, ``fx`` or
            ``fy`` is not positive, or the matrix is not of the form ``[[fx, s, cx], [0, fy, cy],
            [0, 0, 1]]`` (padded with ``[0, 0, 0, 1]`` for the 4 × 4).
    """
    path = Path(path)
    values = _read_numbers(path, (16, 9), "intrinsics")
    size = 4 if len(values) == 16 else 3
    matrix = values.reshape(size, size)
    if not torch.isfinite(matrix).all():
        raise ValueError(f"{path}: intrinsics contain NaN or inf: {matrix.tolist()}")
    template = torch.eye(size, dtype=torch.float64)
    fixed = torch.ones(size, size, dtype=torch.bool)  # entries that must equal the template
    fixed[0, :3] = fixed[1, 1:3] = False
    wrong = (fixed & ((matrix - template).abs() > 1e-6)).nonzero()
    if len(wrong):
        row, column = wrong[0].tolist()
        raise ValueError(
            f"{path}: intrinsics entry [{row}, {column}] = {matrix[row, column].item()}, expected "
            f"{template[row, column].item()} (layout [[fx, 0, cx, 0], [0, fy, cy, 0], [0, 0, 1, "
            "0], [0, 0, 0, 1]])"
        )
    for name, value in (("fx", matrix[0, 0]), ("fy", matrix[1, 1])):
        if value <= 0:
            raise ValueError(f"{path}: intrinsics {name} = {value.item()} must be positive")
    return matrix[:3, :3].clone()


def read_camera_pose(path: str | Path) -> torch.Tensor | None:
    """``T_scan_cam`` (4, 4) float64 of a ``pose/<i>.txt``, or None when tracking was lost (any
    entry non-finite: the export writes ``-inf``, some copies NaN).

    Raises:
        ValueError: naming the file when it does not hold 16 numbers, the last row is not ``0 0 0
            1`` (within 1e-6), or the rotation is not a proper orthonormal matrix (within 1e-3).
    """
    path = Path(path)
    pose = _read_numbers(path, (16,), "camera pose").reshape(4, 4)
    if not torch.isfinite(pose).all():
        return None
    bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=torch.float64)
    if (pose[3] - bottom).abs().max() > 1e-6:
        raise ValueError(
            f"{path}: camera pose last row is {pose[3].tolist()}, expected [0, 0, 0, 1]"
        )
    rotation = pose[:3, :3]
    error = (rotation.T @ rotation - torch.eye(3, dtype=torch.float64)).abs().max().item()
    if error > 1e-3 or torch.linalg.det(rotation) <= 0:
        raise ValueError(
            f"{path}: camera pose rotation is not a proper rotation (|RᵀR − I| = {error:.2e}, det "
            f"= {torch.linalg.det(rotation).item():.4f})"
        )
    return pose


def read_depth(path: str | Path) -> torch.Tensor:
    """(H, W) float32 z-depth in metres (0 = no measurement) of a 16-bit millimetre
    ``depth/<i>.png``.

    Raises:
        FileNotFoundError: if the file is missing.
        ValueError: naming the file when it is not a PNG, or not 16-bit single-channel.
    """
    path = Path(path)
    try:
        with Image.open(path) as image:
            image_format, mode = image.format, image.mode
            pixels = np.array(image)
    except UnidentifiedImageError as error:
        raise ValueError(f"{path}: depth is not a readable image ({error})") from None
    if image_format != "PNG" or mode not in _DEPTH_MODES:
        raise ValueError(
            f"{path}: depth must be a 16-bit single-channel PNG, got {image_format} mode {mode!r}"
        )
    return torch.from_numpy(pixels.astype(np.float32) / 1000.0)


def _frame_index(path: Path) -> int:
    if not path.stem.isdigit():
        raise ValueError(
            f"{path}: frame file name is not a frame index (expected <i>{path.suffix})"
        )
    return int(path.stem)


@dataclass(frozen=True)
class Frame:
    """One usable frame: its file index, ``depth`` (H, W) float32 metres (0 = no measurement) and
    ``cam_to_scan`` (4, 4) float64 ``T_scan_cam`` (OpenCV camera axes)."""

    index: int
    depth: torch.Tensor
    cam_to_scan: torch.Tensor


class ScanNetScene:
    """One exported scene folder ``<scannet_root>/<id_scan>/``.

    Attributes:
        id_scan: the folder name.
        frame_ids: frame indices in numeric order: every ``depth/<i>.png`` and every
            ``pose/<i>.txt`` (a frame that has only one of the two is counted as skipped by
            :meth:`frames`).
        intrinsics: (3, 3) float64 depth-camera ``K``.
        skipped: ``Counter`` of the frames the last :meth:`frames` iteration skipped, by reason
            (:data:`SKIP_REASONS`).

    Raises:
        FileNotFoundError: naming the path when the scene folder, its ``depth/`` or ``pose/`` folder
            or ``intrinsic/intrinsic_depth.txt`` is missing.
    """

    def __init__(self, scene_dir: str | Path):
        self.scene_dir = Path(scene_dir)
        for folder in (self.scene_dir, self.scene_dir / "depth", self.scene_dir / "pose"):
            if not folder.is_dir():
                raise FileNotFoundError(f"ScanNet scene folder not found: {folder}")
        intrinsics_path = self.scene_dir / INTRINSICS_FILE
        if not intrinsics_path.is_file():
            raise FileNotFoundError(f"ScanNet intrinsics file not found: {intrinsics_path}")
        self.id_scan = self.scene_dir.name
        self.intrinsics = read_intrinsics(intrinsics_path)
        ids = {_frame_index(path) for path in (self.scene_dir / "depth").glob("*.png")}
        ids |= {_frame_index(path) for path in (self.scene_dir / "pose").glob("*.txt")}
        self.frame_ids = sorted(ids)
        self.skipped: Counter[str] = Counter()

    def __repr__(self) -> str:
        return f"ScanNetScene({str(self.scene_dir)!r}, {len(self.frame_ids)} frames)"

    def depth_path(self, index: int) -> Path:
        """``<scene_dir>/depth/<index>.png``."""
        return self.scene_dir / "depth" / f"{index}.png"

    def pose_path(self, index: int) -> Path:
        """``<scene_dir>/pose/<index>.txt``."""
        return self.scene_dir / "pose" / f"{index}.txt"

    def frames(self, depth_size: tuple[int, int] | None = None) -> Iterator[Frame]:
        """The usable frames in numeric order, each file read when its frame is reached.

        A frame is skipped, and counted in :attr:`skipped`, when (checked in this order) its pose
        file is missing, its pose is non-finite (lost tracking), its depth file is missing, or its
        depth is not ``depth_size`` = (H, W) (when None: the size of the first depth read in this
        iteration). One warning summarises the scene's skips when the iteration ends.
        """
        self.skipped = Counter()
        expected = None if depth_size is None else tuple(depth_size)
        for index in self.frame_ids:
            reason, frame = self.read_frame(index, expected)
            if frame is None:
                self.skipped[reason] += 1
                continue
            expected = tuple(frame.depth.shape)
            yield frame
        if self.skipped:
            summary = ", ".join(
                f"{self.skipped[reason]} {reason}"
                for reason in SKIP_REASONS
                if self.skipped[reason]
            )
            logger.warning(
                "%s: skipped %d of %d frames (%s)",
                self.scene_dir,
                sum(self.skipped.values()),
                len(self.frame_ids),
                summary,
            )

    def read_frame(
        self, index: int, depth_size: tuple[int, ...] | None = None
    ) -> tuple[str, Frame | None]:
        """``(skip reason, None)`` or ``("", frame)`` of frame ``index`` (the checks of
        :meth:`frames`)."""
        pose_path, depth_path = self.pose_path(index), self.depth_path(index)
        if not pose_path.is_file():
            return "missing_pose", None
        pose = read_camera_pose(pose_path)
        if pose is None:
            return "lost_tracking", None
        if not depth_path.is_file():
            return "missing_depth", None
        depth = read_depth(depth_path)
        if depth_size is not None and tuple(depth.shape) != depth_size:
            return "depth_size", None
        return "", Frame(index, depth, pose)
