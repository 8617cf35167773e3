"""Surface maps (the paper's NOCS maps): per-pixel object-frame coordinates of a depth image.

The object frame is the canonical one (bbox-centred, unit bbox diagonal, +Y up, −Z front), so a
surface point of an object of the estimated shape lies in about [-0.5, 0.5]³. Unlike NOCS (Wang et
al. 2019) no 0.5 offset is added: the background value 0 is then the bbox centre, and the mask
channel tells it apart.
"""

from __future__ import annotations

import torch

from geometry.cameras import depth_to_points
from geometry.transforms import transform_points


def surface_map(
    depth: torch.Tensor,
    mask: torch.Tensor,
    intrinsics: torch.Tensor,
    cam_to_world: torch.Tensor,
    rotation: torch.Tensor,
    scale: torch.Tensor,
    translation: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Object-frame coordinates ``x_obj = diag(1/s) Rᵀ (x_world − p)`` of every masked pixel.

    Dividing by the estimated scale ``s`` is what makes the map comparable with DeepDDF's unit
    shape.

    Args:
        depth: (B, H, W) z-depth, 0 = no measurement. mask: (B, H, W) bool object mask.
        intrinsics: (B, 3, 3). cam_to_world: (B, 4, 4) ``T_world_cam``.
        rotation: (B, 3, 3), scale: (B, 3) (positive), translation: (B, 3): the object-pose estimate
            in the world frame.

    Returns:
        ``(points, valid)``: (B, H, W, 3) coordinates, exactly 0 outside ``valid``; (B, H, W) bool
        ``valid = mask & (depth > 0)``. An empty mask gives an all-zero map.
    """
    valid = mask & (depth > 0)
    height, width = depth.shape[-2:]
    camera_points = depth_to_points(depth, intrinsics).reshape(depth.shape[0], -1, 3)
    world_points = transform_points(cam_to_world, camera_points)
    object_points = ((world_points - translation[:, None, :]) @ rotation) / scale[:, None, :]
    object_points = object_points.reshape(depth.shape[0], height, width, 3)
    return torch.where(valid[..., None], object_points, torch.zeros_like(object_points)), valid


def surface_map_difference(
    points_a: torch.Tensor, valid_a: torch.Tensor, points_b: torch.Tensor, valid_b: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Difference of two surface maps and the XOR of their masks.

    Args:
        points_a, points_b: (B, H, W, 3), each zero outside its mask. valid_a, valid_b: (B, H, W)
            bool.

    Returns:
        ``(difference, mask)``: ``points_a − points_b`` (B, H, W, 3) — where only one map is valid
        this is that map's point (or its negative) — and (B, H, W) ``valid_a XOR valid_b``, the
        pixels where the silhouettes disagree.
    """
    return points_a - points_b, valid_a ^ valid_b
