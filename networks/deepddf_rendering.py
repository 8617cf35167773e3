"""Depth images, inverse-distance images and normals from DeepDDF for cameras anywhere.

A camera ray is mapped into the canonical object frame (``cam_to_obj``, which may carry anisotropic
scale: directions are renormalised and distances rescaled, see ``geometry.transforms``), intersected
with the canonical unit sphere, and DeepDDF is queried from the entry point; the camera's distance
is the entry distance plus DeepDDF's distance from the entry point (main text, "Deep Directional
Distance Function"). Rays that miss the sphere, whose predicted inverse distance is below the
network's ``hit_threshold``, or whose predicted surface point lies farther than the network's
``surface_radius`` from the origin (no surface can: the canonical frame puts objects within 0.5 of
it) have no surface.

Shapes: B batch, N rays, H W pixels, Z latent size. Directions are unit vectors in the OpenCV camera
frame; depth is z-depth; distances are Euclidean along the ray (docs/conventions.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from geometry.cameras import pixel_rays
from geometry.sphere import ray_sphere_intersection
from geometry.transforms import transform_directions
from networks.deepddf import DeepDDF

NORMAL_OFFSET_RADIANS = 1e-3 * math.pi
"""Angle between a ray and the neighbouring rays (right and down) used for normals."""


@dataclass
class RayDistances:
    """DeepDDF along camera rays. All (B, N).

    Attributes:
        inverse: camera-frame inverse ray distance predicted for every ray that enters the sphere,
            *not* thresholded (training losses need its gradient on every ray); 0 for rays that miss
            the sphere or whose surface would lie behind the camera.
        distance: camera-frame ray distance where ``hit``, else 0.
        hit: where a surface is predicted in front of the camera, with an inverse above
            ``hit_threshold``, at a point within ``surface_radius`` of the object frame's origin.
    """

    inverse: torch.Tensor
    distance: torch.Tensor
    hit: torch.Tensor


@dataclass
class SphereCrossings:
    """Camera rays in the canonical object frame and where they cross its unit sphere. All (B, N) or
    (B, N, 3).

    Attributes:
        directions: unit ray directions in the object frame. factor: object-frame distance per
            camera-frame distance along each ray (anisotropic scale). t_near: object-frame distance
            from the camera centre to the sphere's entry (negative for a camera inside the sphere).
            on_sphere: the ray crosses the sphere ahead of the camera. entry: the entry points on
                the sphere.
    """

    directions: torch.Tensor
    factor: torch.Tensor
    t_near: torch.Tensor
    on_sphere: torch.Tensor
    entry: torch.Tensor


def sphere_crossings(cam_to_obj: torch.Tensor, directions: torch.Tensor) -> SphereCrossings:
    """Map (B, N, 3) camera-frame unit ray directions into the object frame of ``cam_to_obj`` (B, 4,
    4) and intersect them with the unit sphere (the rays DeepDDF is queried on)."""
    object_dirs, factor = transform_directions(cam_to_obj, directions)
    origins = cam_to_obj[:, None, :3, 3].expand_as(object_dirs)
    t_near, _, on_sphere = ray_sphere_intersection(origins, object_dirs)
    entry = origins + t_near[..., None] * object_dirs
    return SphereCrossings(object_dirs, factor, t_near, on_sphere, entry)


def query_camera_rays(
    model: DeepDDF,
    latent: torch.Tensor,
    cam_to_obj: torch.Tensor,
    directions: torch.Tensor,
    grid: torch.Tensor | None = None,
    wanted: torch.Tensor | None = None,
) -> RayDistances:
    """DeepDDF's surface along rays from the camera centre.

    Args:
        latent: (B, Z). cam_to_obj: (B, 4, 4) ``T_obj_cam`` (affine, ``[[R·diag(s), p], [0, 1]]``
            form).
        directions: (B, N, 3) unit ray directions in the camera frame.
        grid: the voxel grid of ``latent`` if already computed.
        wanted: (B, N) bool, the rays to query (None: all); the others are not evaluated and get no
            surface (as rays that miss the sphere). The wanted rays' values are those of a call on
            all rays.
    """
    rays = sphere_crossings(cam_to_obj, directions)
    queried = rays.on_sphere if wanted is None else rays.on_sphere & wanted
    inverse_from_entry = query_entering_rays(
        model, latent, rays.entry, rays.directions, queried, grid
    )
    # > 0 iff the surface lies in front of the camera
    denominator = 1.0 + inverse_from_entry * rays.t_near
    valid = queried & (denominator > 1e-6)
    safe_denominator = torch.where(valid, denominator, torch.ones_like(denominator))
    inverse = torch.where(
        valid, rays.factor * inverse_from_entry / safe_denominator, torch.zeros_like(denominator)
    )
    ahead = inverse_from_entry > 0
    from_entry = 1.0 / torch.where(ahead, inverse_from_entry, torch.ones_like(inverse_from_entry))
    # the predicted surface, object frame
    point = rays.entry + from_entry[..., None] * rays.directions
    within = ahead & (point.square().sum(dim=-1) <= model.config.surface_radius**2)
    hit = valid & (inverse_from_entry > model.config.hit_threshold) & within
    safe_inverse = torch.where(hit, inverse, torch.ones_like(inverse))
    distance = torch.where(hit, 1.0 / safe_inverse, torch.zeros_like(inverse))
    return RayDistances(inverse=inverse, distance=distance, hit=hit)


def crosses_surface_ball(
    cam_to_obj: torch.Tensor, directions: torch.Tensor, radius: float
) -> torch.Tensor:
    """(B, N) bool: which camera rays ((B, N, 3) unit directions, camera frame) cross the
    object-frame ball of ``radius`` ahead of the camera (tangent rays do not); ``cam_to_obj`` (B, 4,
    4) as :func:`sphere_crossings`."""
    object_dirs, _ = transform_directions(cam_to_obj, directions)
    origins = cam_to_obj[:, None, :3, 3].expand_as(object_dirs)
    return ray_sphere_intersection(origins, object_dirs, radius)[2]


def query_entering_rays(
    model: DeepDDF,
    latent: torch.Tensor,
    entry: torch.Tensor,
    directions: torch.Tensor,
    on_sphere: torch.Tensor,
    grid: torch.Tensor | None = None,
) -> torch.Tensor:
    """DeepDDF's inverse distance from the entry point, computed only for rays that enter the
    sphere.

    In CPU inference the entering rays of all images are packed into one list (``DeepDDF.forward``'s
    ``image``). Otherwise the rays of each image are reordered so that those entering the sphere
    come first and the model runs on the first ``max_b(count_b)`` of every image. The other rays get
    0 (their value is never used: callers mask them with ``on_sphere``). A camera far from the
    object sees the sphere in a small part of the image, so this skips most of the work there; where
    every ray enters (cameras close to the object), it is one plain model call. Values and gradients
    at the entering rays are those of a call on all rays.

    Args:
        latent: (B, Z). entry, directions: (B, N, 3) in the canonical frame. on_sphere: (B, N) bool.
        grid: the voxel grid of ``latent`` if already computed.

    Returns:
        (B, N) inverse distances, 0 where not ``on_sphere``.
    """
    if on_sphere.all():
        return model(latent, entry, directions, grid=grid)
    # CPU inference: no padding at all
    if entry.device.type == "cpu" and not torch.is_grad_enabled():
        image, ray = on_sphere.nonzero(as_tuple=True)
        if model.config.use_voxel_grid:
            inverse = model(
                latent, entry[image, ray], directions[image, ray], grid=grid, image=image
            )
        else:  # one ray per latent: the plain call (also for a subclass that overrides forward)
            inverse = model(
                latent[image], entry[image, ray][:, None], directions[image, ray][:, None]
            )[:, 0]
        return inverse.new_zeros(on_sphere.shape).index_put((image, ray), inverse)
    count = int(on_sphere.sum(dim=1).max())
    # entering rays first
    order = torch.argsort((~on_sphere).to(torch.uint8), dim=1, stable=True)[:, :count]
    rows = order[..., None].expand(-1, -1, 3)
    inverse = model(latent, entry.gather(1, rows), directions.gather(1, rows), grid=grid)
    inverse = torch.where(on_sphere.gather(1, order), inverse, torch.zeros_like(inverse))
    return inverse.new_zeros(on_sphere.shape).scatter(1, order, inverse)


def neighbour_directions(
    directions: torch.Tensor, angle: float = NORMAL_OFFSET_RADIANS
) -> tuple[torch.Tensor, torch.Tensor]:
    """Camera-frame directions turned by ``angle`` to the right (about the camera y axis) and down
    (about the x axis), each (..., 3)."""
    c, s = math.cos(angle), math.sin(angle)
    x, y, z = directions.unbind(-1)
    right = torch.stack([c * x + s * z, y, -s * x + c * z], dim=-1)
    down = torch.stack([x, c * y + s * z, -s * y + c * z], dim=-1)
    return right, down


def normals_from_neighbours(
    model: DeepDDF,
    latent: torch.Tensor,
    cam_to_obj: torch.Tensor,
    directions: torch.Tensor,
    grid: torch.Tensor | None = None,
    centre: RayDistances | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Camera-frame unit normals ``(down − p) × (right − p)`` from DeepDDF's points on neighbouring
    rays.

    The neighbours lie ``NORMAL_OFFSET_RADIANS`` apart, so the differences of their distances are
    ~10⁻³ of the distances: below bf16's resolution (8 bits of mantissa). Under autocast (e.g.
    ``bf16-mixed`` training) the three queries therefore run in fp32 with autocast off — the voxel
    grid, the latent and the camera cast to fp32, the centre ray recomputed rather than taken from
    ``centre`` — while the rest of the model stays in the autocast dtype (the normal rays are a
    fraction of a batch's rays).

    Returns:
        ``(normals, valid)``: (B, N, 3) facing the camera (0 where invalid) and (B, N) bool where
        all three rays hit.
    """
    if grid is None and model.config.use_voxel_grid:
        grid = model.voxel_grid(latent)
    device_type = directions.device.type
    if torch.is_autocast_enabled(device_type):
        with torch.autocast(device_type, enabled=False):
            return normals_from_neighbours(
                model,
                latent.float(),
                cam_to_obj.float(),
                directions.float(),
                None if grid is None else grid.float(),
            )
    centre = centre or query_camera_rays(model, latent, cam_to_obj, directions, grid)
    right_dirs, down_dirs = neighbour_directions(directions)
    right = query_camera_rays(model, latent, cam_to_obj, right_dirs, grid)
    down = query_camera_rays(model, latent, cam_to_obj, down_dirs, grid)
    point = centre.distance[..., None] * directions
    normals = torch.linalg.cross(
        down.distance[..., None] * down_dirs - point,
        right.distance[..., None] * right_dirs - point,
        dim=-1,
    )
    valid = centre.hit & right.hit & down.hit
    length = torch.linalg.vector_norm(normals, dim=-1, keepdim=True)
    valid = valid & (length[..., 0] > 0)
    normals = torch.where(
        valid[..., None], normals / torch.where(valid[..., None], length, 1.0), 0.0
    )
    return normals, valid


@dataclass
class DepthImage:
    """A DeepDDF rendering. depth, inverse_distance: (B, H, W) (z-depth; inverse ray distance), 0
    off the mask; mask: (B, H, W) bool."""

    depth: torch.Tensor
    inverse_distance: torch.Tensor
    mask: torch.Tensor


def render_depth(
    model: DeepDDF,
    latent: torch.Tensor,
    intrinsics: torch.Tensor,
    cam_to_obj: torch.Tensor,
    height: int,
    width: int,
    chunk_rays: int = 16384,
    region: torch.Tensor | None = None,
) -> DepthImage:
    """Render DeepDDF depth images, one query per pixel, in chunks of ``chunk_rays`` rays per image.

    Only rays that cross the ball of the network's ``surface_radius`` are queried: no other ray can
    hit (:func:`query_camera_rays`), so the images are those of a query on every ray.

    Args:
        latent: (B, Z). intrinsics: (B, 3, 3). cam_to_obj: (B, 4, 4) camera → canonical object
            frame.
        region: (B, H, W) bool, the pixels to render (None: all); the others are not queried and
            come out empty (depth 0, off the mask). Inside it the image is that of a full rendering.
    """
    directions, z_per_distance = pixel_rays(intrinsics, height, width)
    directions = directions.reshape(latent.shape[0], -1, 3)
    grid = model.voxel_grid(latent) if model.config.use_voxel_grid else None
    chunks = directions.split(chunk_rays, dim=1)
    regions = (
        [None] * len(chunks)
        if region is None
        else region.reshape(latent.shape[0], -1).split(chunk_rays, 1)
    )
    parts = []
    for chunk, chunk_region in zip(chunks, regions, strict=True):
        wanted = crosses_surface_ball(cam_to_obj, chunk, model.config.surface_radius)
        wanted = wanted if chunk_region is None else wanted & chunk_region
        parts.append(query_camera_rays(model, latent, cam_to_obj, chunk, grid, wanted))
    inverse = torch.cat([p.inverse for p in parts], dim=1).reshape(-1, height, width)
    distance = torch.cat([p.distance for p in parts], dim=1).reshape(-1, height, width)
    mask = torch.cat([p.hit for p in parts], dim=1).reshape(-1, height, width)
    return DepthImage(
        depth=distance * z_per_distance, inverse_distance=torch.where(mask, inverse, 0.0), mask=mask
    )
