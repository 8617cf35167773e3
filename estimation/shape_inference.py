"""Shape from depth with a trained DeepDDF: latent inference, point-cloud fusion, PLY export.

- :func:`infer_latent` — supplement A.4: with known camera and object pose, optimise the latent code
  ``z* = argmin λ_d |I_obs − I_est(z)| + λ_r ‖z‖`` over inverse-distance images (Adam, lr 1e-3, 200
  steps, λ_d 10, λ_r 1), from one or several views, starting from the mean training latent; its
  objective is :func:`inverse_distance_objective` (also minimised over pose and latent by
  :mod:`estimation.classical`).
- :func:`fuse_point_cloud` — the reconstruction as points: DeepDDF depth images from evenly spread
  viewpoints around the object (6, the octahedron's vertices, as in the paper), unprojected into the
  object frame.

Shapes: B instances, K views per instance, H W pixels, Z latent size.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch
import trimesh

from estimation.deepddf_losses import inverse_ray_distance
from geometry.cameras import intrinsics_from_fov, look_at, pixel_rays
from geometry.transforms import transform_points
from metrics.functional.chamfer import chamfer_distance
from networks.deepddf import DeepDDF
from networks.deepddf_rendering import query_camera_rays, render_depth

OCTAHEDRON_DIRECTIONS = torch.tensor(
    [[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0], [0, 0, 1.0], [0, 0, -1.0]]
)
"""Six viewpoints spread uniformly around the object."""


def infer_latent(
    model: DeepDDF,
    initial_latent: torch.Tensor,
    depth: torch.Tensor,
    mask: torch.Tensor,
    intrinsics: torch.Tensor,
    cam_to_obj: torch.Tensor,
    steps: int = 200,
    lr: float = 1e-3,
    lambda_depth: float = 10.0,
    lambda_latent: float = 1.0,
) -> torch.Tensor:
    """Fit one latent per instance to its observed views; the network stays fixed.

    Args:
        initial_latent: (B, Z), typically the mean training latent.
        depth: (B, K, H, W) observed z-depth (0 = background). mask: (B, K, H, W) bool.
        intrinsics: (B, K, 3, 3). cam_to_obj: (B, K, 4, 4) camera → canonical object frame.

    Returns:
        (B, Z) detached latents.
    """
    batch, views, height, width = depth.shape
    requires_grad = [p.requires_grad for p in model.parameters()]
    model.requires_grad_(False)
    try:
        # test/predict loops run under inference mode: clone the inputs into ordinary tensors for
        # autograd
        with torch.inference_mode(False), torch.enable_grad():
            depth, mask, intrinsics, cam_to_obj, initial_latent = (
                t.clone() for t in (depth, mask, intrinsics, cam_to_obj, initial_latent)
            )
            target = inverse_ray_distance(
                _merge_views(depth), _merge_views(mask), _merge_views(intrinsics)
            )
            target = target.reshape(batch * views, -1)
            directions, _ = pixel_rays(_merge_views(intrinsics), height, width)
            directions = directions.reshape(batch * views, -1, 3)
            cam_to_obj = _merge_views(cam_to_obj)
            latent = initial_latent.requires_grad_(True)
            optimizer = torch.optim.Adam([latent], lr=lr)
            for _ in range(steps):
                per_view = latent.repeat_interleave(views, dim=0)
                predicted = query_camera_rays(model, per_view, cam_to_obj, directions).inverse
                loss = inverse_distance_objective(
                    predicted.reshape(batch, views, -1),
                    target.reshape(batch, views, -1),
                    latent,
                    lambda_depth,
                    lambda_latent,
                ).sum()
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
    finally:
        for parameter, flag in zip(model.parameters(), requires_grad, strict=True):
            parameter.requires_grad_(flag)
    return latent.detach()


def inverse_distance_objective(
    predicted: torch.Tensor,
    target: torch.Tensor,
    latent: torch.Tensor,
    lambda_depth: float = 10.0,
    lambda_latent: float = 1.0,
    views: torch.Tensor | None = None,
) -> torch.Tensor:
    """Supplement A.4's Eq. 6 per instance, ``λ_d · mean |I_est − I_obs| + λ_r ‖z‖``: the mean taken
    over each view's rays, then over the instance's views.

    Args:
        predicted, target: (B, K, N) inverse ray distances along the same rays (DeepDDF's; the
            observed, 0 off the mask). latent: (B, Z).
        views: (B, K) bool, the views that count (default all); an instance without any has a data
            term of 0.

    Returns:
        (B,) objective values.
    """
    per_view = (predicted - target).abs().mean(-1)
    if views is None:
        data = per_view.mean(-1)
    else:
        weights = views.to(per_view.dtype)
        data = (per_view * weights).sum(-1) / weights.sum(-1).clamp_min(1.0)
    return lambda_depth * data + lambda_latent * torch.linalg.vector_norm(latent, dim=-1)


def _merge_views(tensor: torch.Tensor) -> torch.Tensor:
    """(B, K, ...) → (B·K, ...)."""
    return tensor.reshape(-1, *tensor.shape[2:])


def sphere_cameras(
    image_size: int, fov_degrees: float = 60.0, directions: torch.Tensor = OCTAHEDRON_DIRECTIONS
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(intrinsics (3, 3), cam_to_obj (V, 4, 4))`` of square cameras on the unit sphere at
    ``directions`` (V, 3), looking at the origin (OpenCV axes; ``directions``' dtype and device)."""
    eyes = directions / directions.norm(dim=-1, keepdim=True)
    poses = look_at(eyes, torch.zeros_like(eyes))
    return intrinsics_from_fov(fov_degrees, image_size, image_size).to(directions), poses


def render_views(
    model: DeepDDF,
    latent: torch.Tensor,
    image_size: int = 128,
    fov_degrees: float = 60.0,
    directions: torch.Tensor = OCTAHEDRON_DIRECTIONS,
) -> dict[str, torch.Tensor]:
    """DeepDDF's views of one latent (Z,) from the viewpoints ``directions`` (V, 3) on the unit
    sphere, looking at the origin: ``depth`` (V, H, W) z-depth, ``mask`` (V, H, W), ``intrinsics``
    (3, 3) and ``cam_to_obj`` (V, 4, 4) (camera → object frame, OpenCV axes), with H = W =
    ``image_size``."""
    views = directions.shape[0]
    intrinsics, poses = sphere_cameras(image_size, fov_degrees, directions.to(latent))
    with torch.no_grad():
        image = render_depth(
            model,
            latent[None].expand(views, -1),
            intrinsics.expand(views, 3, 3),
            poses,
            image_size,
            image_size,
        )
    return {"depth": image.depth, "mask": image.mask, "intrinsics": intrinsics, "cam_to_obj": poses}


def fuse_point_cloud(
    model: DeepDDF,
    latent: torch.Tensor,
    image_size: int = 128,
    fov_degrees: float = 60.0,
    directions: torch.Tensor = OCTAHEDRON_DIRECTIONS,
) -> list[torch.Tensor]:
    """Object-frame points of DeepDDF depth images from viewpoints on the unit sphere looking at 0
    (:func:`render_views`).

    Args:
        latent: (B, Z). directions: (V, 3) viewpoint directions.

    Returns:
        B tensors (N_b, 3) of surface points (N_b may be 0 for a latent with no surface).
    """
    clouds = []
    for code in latent:
        views = render_views(model, code, image_size, fov_degrees, directions)
        clouds.append(
            depth_views_to_points(
                views["depth"], views["mask"], views["intrinsics"], views["cam_to_obj"]
            )
        )
    return clouds


def fused_shape_errors(
    model: DeepDDF, latent: torch.Tensor, truth: list[torch.Tensor], image_size: int
) -> torch.Tensor:
    """(B,) Chamfer distance of DeepDDF's fused shape (:func:`fuse_point_cloud` at ``image_size``)
    for each (B, Z) latent to the (N_b, 3) ``truth`` clouds, in the canonical frame; NaN where
    DeepDDF predicts no surface."""
    clouds = fuse_point_cloud(model, latent, image_size)
    truth = [points.to(latent) for points in truth]
    empty = torch.tensor([c.shape[0] == 0 for c in clouds])
    clouds = [c if c.shape[0] else torch.zeros(1, 3, dtype=latent.dtype) for c in clouds]
    errors = chamfer_distance(clouds, truth, reduction="none")
    return torch.where(empty.to(errors.device), torch.full_like(errors, math.nan), errors)


def depth_views_to_points(
    depth: torch.Tensor, mask: torch.Tensor, intrinsics: torch.Tensor, cam_to_obj: torch.Tensor
) -> torch.Tensor:
    """(N, 3) object-frame points of V z-depth views: ``depth``, ``mask`` (V, H, W), ``intrinsics``
    (3, 3) or (V, 3, 3), ``cam_to_obj`` (V, 4, 4) (OpenCV camera → object frame); the masked pixels
    only."""
    views, height, width = depth.shape
    ray_dirs, _ = pixel_rays(intrinsics, height, width)
    distance = depth / ray_dirs[..., 2]
    camera_points = (distance[..., None] * ray_dirs).reshape(views, -1, 3)
    return transform_points(cam_to_obj, camera_points)[mask.reshape(views, -1)]


def sample_surface(mesh: trimesh.Trimesh, count: int, seed: int = 0) -> torch.Tensor:
    """``count`` points uniformly on the mesh surface (area-weighted), deterministic in ``seed``:
    (count, 3)."""
    points, _ = trimesh.sample.sample_surface(mesh, count, seed=seed)
    return torch.from_numpy(np.asarray(points, dtype=np.float32))


EMPTY_PLY = (
    b"ply\nformat binary_little_endian 1.0\nelement vertex 0\n"
    b"property float x\nproperty float y\nproperty float z\nend_header\n"
)
"""A valid PLY point cloud of no points (trimesh cannot export an empty one)."""


def write_ply(points: torch.Tensor, path: str | Path) -> Path:
    """Write (N, 3) points as a float32 PLY point cloud (opens in MeshLab, Blender, CloudCompare); N
    may be 0. The format does not depend on ``path``'s suffix, so a temporary name can be written
    and renamed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    points = points.detach().cpu().numpy().astype(np.float32)
    path.write_bytes(
        trimesh.PointCloud(points).export(file_type="ply") if len(points) else EMPTY_PLY
    )
    return path
