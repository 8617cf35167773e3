"""Camera paths of the synthetic TransPoser trajectories (supplement B.4, "Data Preparation").

The paper: "camera trajectories by randomly sampling points on a regular grid inside the upper
hemisphere around the object. The center of the sphere coincides with that of the object instance's
bounding box, and its radius is 1.5. The interval of the grids is set to 0.3. The viewpoint starts
at a random grid point, and randomly moves up to 2 grid points for each movement. We randomize the
view direction while ensuring that at least 2 % of the pixels capture the target object."

What it leaves open, and what is done here (all in the *object-centred frame*: the object's
canonical axes, +Y up, origin at the canonical origin; the object is given by its axis-aligned,
already scaled bounding box ``[box_min, box_max]``):

- **Grid**: points ``c + grid_step · (i, j, k)``, integers, with ``c`` the box centre, ``j ≥ 0``
  (upper hemisphere, y ≥ 0 relative to ``c``: the equator plane is included) and ``grid_step · |(i,
  j, k)| ≤ radius``. Points inside the box dilated by ``clearance`` (0.1, on every side) are
  excluded; this removes the centre itself and keeps every camera at least ``clearance`` from the
  object, beyond the renderer's near plane (0.05).
- **Start**: a uniformly random grid point. **Moves**: each coordinate changes by at most
  ``max_move`` grid steps (Chebyshev distance 1 … ``max_move``: never staying put), uniformly over
  the offsets that land on a grid point; revisiting an earlier point is allowed (with a new view
  direction).
- **View direction**: the camera looks at a uniformly random point of the object's bounding box (so
  the object is always ahead, near the image centre or off it), with a roll about the optical axis
  uniform in ``±max_roll_degrees`` (10°) from "world +Y up" (``geometry.cameras.look_at``); looking
  straight down is handled by ``look_at``.
- **≥ 2 % of the pixels on the object**: a candidate view whose projected bounding box (convex hull
  of the 8 corners, clipped to the image) covers less than ``min_object_fraction`` of the image is
  rejected without rendering (the object's silhouette lies inside that hull). The caller's
  ``accept`` callback then makes the final decision (the dataset renders the mask and counts
  pixels). A rejected view draws a new target and roll; after ``tries_per_position`` rejections at
  one grid point the move (or, for the first view, the start) is drawn again; after ``max_attempts``
  candidates for one view a ``RuntimeError`` says so.

Everything is numpy, deterministic in the ``numpy.random.Generator`` passed in (and in ``accept``'s
answers).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from geometry.cameras import look_at
from geometry.polygons import clip_to_rectangle, convex_hull, polygon_area


@dataclass(frozen=True)
class CameraPath:
    """K cameras of one trajectory, in the object-centred frame (float64).

    Attributes:
        grid_index: (K, 3) int64 grid coordinates relative to the box centre.
        positions: (K, 3) camera centres ``centre + grid_step · grid_index``.
        targets: (K, 3) the looked-at points (inside the object's bounding box).
        rolls: (K,) roll about the optical axis, radians.
        cam_to_objframe: (K, 4, 4) OpenCV poses ``T_objframe_cam``.
        centre: (3,) the hemisphere's centre (the bounding box centre).
    """

    grid_index: np.ndarray
    positions: np.ndarray
    targets: np.ndarray
    rolls: np.ndarray
    cam_to_objframe: np.ndarray
    centre: np.ndarray


def hemisphere_grid(
    box_min, box_max, radius: float = 1.5, grid_step: float = 0.3, clearance: float = 0.1
) -> np.ndarray:
    """(M, 3) int64 grid coordinates of the admissible camera positions (see the module
    docstring)."""
    box_min, box_max = np.asarray(box_min, np.float64), np.asarray(box_max, np.float64)
    if radius <= 0 or grid_step <= 0 or clearance < 0:
        raise ValueError(
            f"need radius > 0, grid_step > 0, clearance ≥ 0; got {radius}, {grid_step}, {clearance}"
        )
    n = int(math.floor(radius / grid_step + 1e-9))
    axis = np.arange(-n, n + 1)
    index = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3)
    offset = index * grid_step
    half = (box_max - box_min) / 2.0
    inside_sphere = np.linalg.norm(offset, axis=-1) <= radius + 1e-9
    outside_box = (np.abs(offset) > half + clearance).any(axis=-1)
    return index[inside_sphere & (index[:, 1] >= 0) & outside_box].astype(np.int64)


def box_corners(box_min, box_max) -> np.ndarray:
    """(8, 3) corners of an axis-aligned box."""
    return np.array(list(itertools.product(*zip(box_min, box_max, strict=True))), dtype=np.float64)


def projected_box_fraction(
    box_min, box_max, cam_to_frame: np.ndarray, intrinsics: np.ndarray, height: int, width: int
) -> float:
    """Fraction of the image covered by the projected box (an upper bound of the object's pixels).

    Returns 1.0 (no bound) when a corner is not in front of the camera (z ≤ 1e-6).
    """
    frame_to_cam = np.linalg.inv(cam_to_frame)
    corners = box_corners(box_min, box_max) @ frame_to_cam[:3, :3].T + frame_to_cam[:3, 3]
    if (corners[:, 2] <= 1e-6).any():
        return 1.0
    pixels = corners @ np.asarray(intrinsics, np.float64).T
    polygon = clip_to_rectangle(
        convex_hull(pixels[:, :2] / pixels[:, 2:]), -0.5, -0.5, width - 0.5, height - 0.5
    )
    return polygon_area(polygon) / float(height * width)


def camera_pose(position: np.ndarray, target: np.ndarray, roll: float) -> np.ndarray:
    """(4, 4) OpenCV ``T_frame_cam`` at ``position`` looking at ``target``, +Y up, rolled by
    ``roll`` rad."""
    pose = look_at(
        torch.from_numpy(np.asarray(position, np.float64)),
        torch.from_numpy(np.asarray(target, np.float64)),
    ).numpy()
    c, s = math.cos(roll), math.sin(roll)
    pose[:3, :3] = pose[:3, :3] @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return pose


def sample_camera_path(
    rng: np.random.Generator,
    box_min,
    box_max,
    num_views: int,
    intrinsics,
    image_size: tuple[int, int],
    radius: float = 1.5,
    grid_step: float = 0.3,
    max_move: int = 2,
    min_object_fraction: float = 0.02,
    clearance: float = 0.1,
    max_roll_degrees: float = 10.0,
    accept: Callable[[int, np.ndarray], bool] | None = None,
    tries_per_position: int = 10,
    max_attempts: int = 200,
) -> CameraPath:
    """Sample one trajectory's cameras around the box ``[box_min, box_max]`` (module docstring).

    Args:
        rng: the random generator (consumed).
        box_min, box_max: (3,) the scaled object's bounding box in the object-centred frame.
        num_views: K ≥ 1. intrinsics: (3, 3) ``K``. image_size: ``(H, W)``.
        radius, grid_step, max_move: hemisphere radius (1.5), grid interval (0.3), largest move per
            axis in grid steps (2) — supplement B.4.
        min_object_fraction: at least this fraction of the pixels on the object (0.02, B.4).
        clearance: minimum gap between a camera and the bounding box. max_roll_degrees: roll range.
        accept: ``accept(view, T_objframe_cam) -> bool``, the final visibility check (e.g. a
            rendered mask); None keeps every view that passes the projected-box bound.
        tries_per_position, max_attempts: retry limits (see the module docstring).

    Raises:
        ValueError: for bad arguments or when no grid point is admissible.
        RuntimeError: when ``max_attempts`` candidates for one view were all rejected.
    """
    if num_views < 1 or max_move < 1:
        raise ValueError(f"need num_views ≥ 1 and max_move ≥ 1, got {num_views}, {max_move}")
    box_min, box_max = np.asarray(box_min, np.float64), np.asarray(box_max, np.float64)
    centre, half = (box_min + box_max) / 2.0, (box_max - box_min) / 2.0
    grid = hemisphere_grid(box_min, box_max, radius, grid_step, clearance)
    if len(grid) == 0:
        raise ValueError(
            f"no grid point (step {grid_step}) in the hemisphere of radius {radius} lies outside "
            f"the object's box (half extents {half.round(3).tolist()}) + clearance {clearance}"
        )
    # occupancy of the admissible points, padded by one move
    extent = int(np.abs(grid).max()) + max_move
    admissible = np.zeros((2 * extent + 1,) * 3, dtype=bool)
    admissible[tuple((grid + extent).T)] = True
    span = np.arange(-max_move, max_move + 1)
    moves = np.array([m for m in itertools.product(span, span, span) if any(m)], dtype=np.int64)
    height, width = image_size
    intrinsics = np.asarray(intrinsics, np.float64)
    max_roll = math.radians(max_roll_degrees)
    indices, positions, targets, rolls, poses = [], [], [], [], []
    for view in range(num_views):
        attempts = 0
        while True:
            if view == 0:
                index = grid[rng.integers(len(grid))]
            else:
                candidates = indices[-1] + moves
                candidates = candidates[admissible[tuple((candidates + extent).T)]]
                # cannot happen for a hemisphere of ≥ 2 steps; stated for clarity
                if not len(candidates):
                    raise RuntimeError(f"grid point {indices[-1].tolist()} has no admissible move")
                index = candidates[rng.integers(len(candidates))]
            position = centre + grid_step * index
            found = False
            for _ in range(tries_per_position):
                attempts += 1
                target = centre + rng.uniform(-1.0, 1.0, 3) * half
                roll = float(rng.uniform(-max_roll, max_roll))
                pose = camera_pose(position, target, roll)
                if projected_box_fraction(
                    box_min, box_max, pose, intrinsics, height, width
                ) >= min_object_fraction and (accept is None or accept(view, pose)):
                    found = True
                    break
                if attempts >= max_attempts:
                    raise RuntimeError(
                        f"view {view}: no camera with ≥ {min_object_fraction:.1%} of the pixels on "
                        f"the object after {attempts} candidates"
                    )
            if found:
                break
        indices.append(index)
        positions.append(position)
        targets.append(target)
        rolls.append(roll)
        poses.append(pose)
    return CameraPath(
        np.stack(indices),
        np.stack(positions),
        np.stack(targets),
        np.array(rolls),
        np.stack(poses),
        centre,
    )
