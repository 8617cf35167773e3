"""Pinhole cameras in the OpenCV convention (x right, y down, z forward).

Intrinsics ``K`` are ``(..., 3, 3)`` with pixel centres at integer coordinates: pixel ``(u, v)`` =
(column, row) is the point ``u`` right and ``v`` down of the centre of the top-left pixel. A depth
image holds z-depth (0 = no measurement); a *ray distance* is the Euclidean distance along the unit
ray. Camera poses are ``T_world_cam`` (camera → world, 4×4).
"""

from __future__ import annotations

import math

import torch
from kornia.geometry.camera import project_points, unproject_points
from kornia.geometry.depth import depth_to_3d_v2


def intrinsics_from_fov(
    fov_degrees: float, height: int, width: int, dtype: torch.dtype = torch.float32
) -> torch.Tensor:
    """``K`` (3, 3) of a camera with square pixels whose horizontal field of view is
    ``fov_degrees``.

    The image spans ``[-0.5, width - 0.5]`` in ``u``, so ``fx = fy = (width / 2) / tan(fov / 2)``
    and the principal point is the image centre ``((width - 1) / 2, (height - 1) / 2)``.
    """
    if not 0.0 < fov_degrees < 180.0:
        raise ValueError(f"fov_degrees must lie in (0, 180), got {fov_degrees}")
    if height <= 0 or width <= 0:
        raise ValueError(f"image size must be positive, got height={height}, width={width}")
    focal = (width / 2.0) / math.tan(math.radians(fov_degrees) / 2.0)
    return torch.tensor(
        [[focal, 0.0, (width - 1) / 2.0], [0.0, focal, (height - 1) / 2.0], [0.0, 0.0, 1.0]],
        dtype=dtype,
    )


def pixel_grid(
    height: int, width: int, device=None, dtype: torch.dtype = torch.float32
) -> torch.Tensor:
    """(H, W, 2) pixel coordinates ``(u, v)`` = (column, row) of every pixel centre."""
    v, u = torch.meshgrid(
        torch.arange(height, device=device, dtype=dtype),
        torch.arange(width, device=device, dtype=dtype),
        indexing="ij",
    )
    return torch.stack([u, v], dim=-1)


def project(intrinsics: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Camera-frame points (..., 3) → pixel coordinates (..., 2) (kornia), ``K`` broadcastable (...,
    3, 3)."""
    batch = torch.broadcast_shapes(points.shape[:-1], intrinsics.shape[:-2])
    flat = project_points(
        points.expand(*batch, 3).reshape(-1, 3), intrinsics.expand(*batch, 3, 3).reshape(-1, 3, 3)
    )
    return flat.reshape(*batch, 2)


def unproject(intrinsics: torch.Tensor, pixels: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
    """Pixels (..., 2) at z-depth (...) → camera-frame points (..., 3) (kornia)."""
    batch = torch.broadcast_shapes(pixels.shape[:-1], depth.shape, intrinsics.shape[:-2])
    flat = unproject_points(
        pixels.expand(*batch, 2).reshape(-1, 2),
        depth.expand(batch).reshape(-1, 1),
        intrinsics.expand(*batch, 3, 3).reshape(-1, 3, 3),
    )
    return flat.reshape(*batch, 3)


def depth_to_points(depth: torch.Tensor, intrinsics: torch.Tensor) -> torch.Tensor:
    """Camera-frame points of every pixel of z-depth images (kornia's ``depth_to_3d_v2``).

    Args:
        depth: (B, H, W) z-depth. intrinsics: (B, 3, 3).

    Returns:
        (B, H, W, 3); pixels with depth 0 give the camera centre (0, 0, 0).
    """
    return depth_to_3d_v2(depth, intrinsics)


def pixel_rays(
    intrinsics: torch.Tensor, height: int, width: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Unit ray directions through every pixel centre, in the camera frame.

    Args:
        intrinsics: (..., 3, 3).

    Returns:
        ``(directions, z_per_distance)``: (..., H, W, 3) unit vectors and (..., H, W) their z
        components, which convert a ray distance to z-depth (``z = distance · z_per_distance``).
    """
    pixels = pixel_grid(height, width, device=intrinsics.device, dtype=intrinsics.dtype)
    homogeneous = torch.cat([pixels, torch.ones_like(pixels[..., :1])], dim=-1)
    k_inv = torch.linalg.inv(intrinsics)[..., None, None, :, :]
    rays = (k_inv @ homogeneous[..., None]).squeeze(-1)
    directions = rays / torch.linalg.vector_norm(rays, dim=-1, keepdim=True)
    return directions, directions[..., 2]


def world_rays(
    intrinsics: torch.Tensor, cam_to_world: torch.Tensor, height: int, width: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Ray origins and unit directions in the world frame for a rigid camera pose ``T_world_cam``.

    Args:
        intrinsics: (..., 3, 3). cam_to_world: (..., 4, 4), rigid.

    Returns:
        ``(origins, directions)``: (..., 3) camera centres and (..., H, W, 3) unit directions.
    """
    directions, _ = pixel_rays(intrinsics, height, width)
    rotation = cam_to_world[..., None, None, :3, :3]
    return cam_to_world[..., :3, 3], (rotation @ directions[..., None]).squeeze(-1)


def z_depth_to_ray_distance(depth: torch.Tensor, intrinsics: torch.Tensor) -> torch.Tensor:
    """(..., H, W) z-depth → Euclidean distance along each pixel's ray; 0 (no measurement) stays
    0."""
    _, z_per_distance = pixel_rays(intrinsics, depth.shape[-2], depth.shape[-1])
    return depth / z_per_distance


def ray_distance_to_z_depth(distance: torch.Tensor, intrinsics: torch.Tensor) -> torch.Tensor:
    """(..., H, W) distance along each pixel's ray → z-depth; 0 stays 0."""
    _, z_per_distance = pixel_rays(intrinsics, distance.shape[-2], distance.shape[-1])
    return distance * z_per_distance


def look_at(
    eye: torch.Tensor, target: torch.Tensor, up: torch.Tensor | None = None
) -> torch.Tensor:
    """OpenCV camera pose ``T_world_cam`` at ``eye`` looking at ``target``, image "up" towards
    ``up``.

    Columns of the rotation are right ``x = normalise(f × up)``, down ``y = f × x`` and forward
    ``z = f``. When ``f`` is parallel to ``up`` (looking straight down or up) the world +Z axis is
    used as ``up`` instead, so the result is always a proper rotation.

    Args:
        eye, target: (..., 3). up: (3,) or (..., 3), default world +Y.

    Returns:
        (..., 4, 4) rigid poses.

    Raises:
        ValueError: where ``eye`` and ``target`` coincide.
    """
    if up is None:
        up = torch.tensor([0.0, 1.0, 0.0], dtype=eye.dtype, device=eye.device)
    offset = target - eye
    length = torch.linalg.vector_norm(offset, dim=-1, keepdim=True)
    if (length < 1e-9).any():
        raise ValueError("look_at: eye and target coincide")
    forward = offset / length
    up = up.expand_as(forward)
    right = torch.linalg.cross(forward, up, dim=-1)
    parallel = torch.linalg.vector_norm(right, dim=-1, keepdim=True) < 1e-6
    alternative = torch.linalg.cross(
        forward, torch.tensor([0.0, 0.0, 1.0], dtype=eye.dtype).expand_as(forward), dim=-1
    )
    right = torch.where(parallel, alternative, right)
    right = right / torch.linalg.vector_norm(right, dim=-1, keepdim=True)
    down = torch.linalg.cross(forward, right, dim=-1)
    pose = torch.zeros(*forward.shape[:-1], 4, 4, dtype=eye.dtype, device=eye.device)
    pose[..., :3, :3] = torch.stack([right, down, forward], dim=-1)
    pose[..., :3, 3] = eye
    pose[..., 3, 3] = 1.0
    return pose
