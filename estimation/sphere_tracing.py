"""Depth and normal images of any signed distance function by differentiable sphere tracing, after
DIST (Liu et al., CVPR 2020), the paper's Table 2 baseline for single-view shape reconstruction with
DeepSDF.

One ray per pixel centre (DIST's sampling parameter K = 1, which the paper used) leaves the camera
centre, is intersected with the bounding sphere (:attr:`TracingSettings.radius`) and marched from
its entry by enhanced sphere tracing (over-relaxed steps, undone where the unbounding spheres of two
points do not overlap), coarse to fine (each level to convergence, or DIST's few steps per coarse
level: :attr:`TracingSettings.level_steps`), evaluating only the rays still marching. The march runs
without autograd; the last :attr:`TracingSettings.grad_steps` steps are then recomputed with it, so
the depth is differentiable w.r.t. the SDF's parameters, e.g. a latent code. Rays that miss the
sphere, leave it, or do not converge within ``max_steps`` are background. Settings and defaults:
:mod:`estimation.sphere_tracing_settings`; the method and its cost counters: docs/sphere_tracing.md.

The SDF is a callable ``sdf(points (N, 3)) -> (N,)`` in the canonical object frame (negative
inside); its values are cast to the points' dtype and device. Everything follows ``cam_to_obj``'s
dtype and device.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch.nn import functional as F

from estimation.sphere_tracing_settings import TracedDepth, TracingSettings
from geometry.cameras import pixel_rays
from geometry.sphere import ray_sphere_intersection
from geometry.transforms import transform_directions

SDF = Callable[[torch.Tensor], torch.Tensor]


def trace_depth(
    sdf: SDF,
    intrinsics: torch.Tensor,
    cam_to_obj: torch.Tensor,
    height: int,
    width: int,
    settings: TracingSettings | None = None,
) -> TracedDepth:
    """Sphere-trace the SDF's surface from one camera.

    Args:
        sdf: ``points (N, 3) -> (N,)`` signed distances in the canonical object frame.
        intrinsics: (3, 3) ``K``, pixel centres at integer coordinates (geometry/cameras.py).
        cam_to_obj: (4, 4) ``T_obj_cam``, OpenCV camera → canonical object frame (affine
            ``[[R·diag(s), p], [0, 1]]`` allowed: distances are converted per ray).
        height, width: image size in pixels.
        settings: :class:`TracingSettings` (DIST's defaults).

    Returns:
        :class:`TracedDepth`: (H, W) z-depth and mask, (H, W, 3) camera-frame normals, the cost
        counters.
    """
    settings = settings or TracingSettings()
    _check_inputs(sdf, intrinsics, cam_to_obj, height, width)
    field = _CountedField(sdf, settings.chunk_points)
    steps = 0
    focal = float(torch.min(intrinsics[0, 0], intrinsics[1, 1]))
    linear = torch.linalg.svdvals(cam_to_obj[:3, :3].detach())
    with torch.no_grad():
        start, coarse = None, None
        for level, stride in enumerate(settings.levels):
            rays = _level_rays(intrinsics, cam_to_obj, height, width, stride, settings.radius)
            if coarse is not None:
                coarse_start, coarse_shape, coarse_stride = coarse
                start = _start_from_coarse(
                    coarse_start,
                    coarse_shape,
                    coarse_stride // stride,
                    rays,
                    neighbourhood=settings.level_steps is None,
                )
            # the next level's rays pass within gap_per_distance · t of this level's (in the object
            # frame)
            gap_per_distance = (
                settings.start_margin * stride / focal * float(linear[0] / linear[-1])
            )
            distance, hit, safe, level_steps = _march(
                field, rays, start, gap_per_distance, settings, settings.steps_of_level(level)
            )
            steps += level_steps
            # the exact setting starts the next level where it is proven safe, DIST's where this
            # level stopped
            reached = (
                safe if settings.level_steps is None else torch.where(rays.crosses, distance, 0.0)
            )
            coarse = (reached, rays.shape, stride)
    # now with autograd
    rays = _level_rays(intrinsics, cam_to_obj, height, width, 1, settings.radius)
    hits = hit.nonzero()[:, 0]
    directions = rays.directions[hits]
    distance = distance[hits]
    for _ in range(settings.grad_steps if len(hits) else 0):
        distance = distance + field(rays.origin + distance[:, None] * directions)
    points = rays.origin + distance[:, None] * directions
    depth = distance / rays.factor[hits] * rays.z_per_distance[hits]
    pixels = height * width
    normals = None
    if settings.normals != "none":
        gradient = _sdf_gradient(field, points, settings) if len(hits) else torch.zeros_like(points)
        normals = gradient @ cam_to_obj[:3, :3]  # A^T ∇sdf: the gradient w.r.t. camera-frame points
        normals = normals / torch.linalg.vector_norm(normals, dim=-1, keepdim=True).clamp_min(1e-12)
        normals = normals.new_zeros(pixels, 3).index_put((hits,), normals).reshape(height, width, 3)
    return TracedDepth(
        depth=depth.new_zeros(pixels).index_put((hits,), depth).reshape(height, width),
        mask=hit.reshape(height, width),
        normals=normals,
        sdf_points=field.points,
        steps=steps,
    )


class _CountedField:
    """The user's SDF with its output checked and cast to the points' dtype and device, counting
    points, called on at most ``chunk_points`` points at a time (None: all at once)."""

    def __init__(self, sdf: SDF, chunk_points: int | None = None):
        self.sdf, self.chunk_points, self.points = sdf, chunk_points, 0

    def __call__(self, points: torch.Tensor) -> torch.Tensor:
        if self.chunk_points is not None and len(points) > self.chunk_points:
            return torch.cat([self(chunk) for chunk in points.split(self.chunk_points)])
        values = self.sdf(points)
        if not isinstance(values, torch.Tensor) or values.shape != (len(points),):
            shape = (
                tuple(values.shape) if isinstance(values, torch.Tensor) else type(values).__name__
            )
            raise ValueError(
                f"sdf must return a tensor of shape ({len(points)},) for points ({len(points)}, "
                f"3), got {shape}"
            )
        finite = torch.isfinite(values)
        if not finite.all():
            first = points[~finite][0].tolist()
            raise ValueError(
                f"sdf returned {int((~finite).sum())} non-finite values (NaN or inf) for "
                f"{len(points)} points, the first at {first}"
            )
        self.points += len(points)
        return values.to(points)


@dataclass
class _Rays:
    """One level's pixel rays in the object frame. origin: (3,) the camera centre; directions: (N,
    3) unit; factor: (N,) object-frame distance per camera-frame distance; z_per_distance: (N,)
       camera z per camera
    distance; entry, exit: (N,) object-frame distances where the ray enters (≥ 0) and leaves the
    bounding sphere; crosses: (N,) bool, the ray crosses it ahead of the camera; shape: the level's
    (h, w)."""

    origin: torch.Tensor
    directions: torch.Tensor
    factor: torch.Tensor
    z_per_distance: torch.Tensor
    entry: torch.Tensor
    exit: torch.Tensor
    crosses: torch.Tensor
    shape: tuple[int, int]


def _level_rays(
    intrinsics: torch.Tensor,
    cam_to_obj: torch.Tensor,
    height: int,
    width: int,
    stride: int,
    radius: float,
) -> _Rays:
    """Rays through the centres of ``stride × stride`` pixel blocks (the image padded to whole
    blocks)."""
    shape = (math.ceil(height / stride), math.ceil(width / stride))
    shift = torch.eye(3, dtype=intrinsics.dtype, device=intrinsics.device)
    # block (i, j) is centred at full-resolution pixel stride·(j, i) + shift
    shift[:2, 2] = -(stride - 1) / 2.0
    block_intrinsics = (
        torch.diag(intrinsics.new_tensor([1.0 / stride, 1.0 / stride, 1.0])) @ shift @ intrinsics
    )
    camera_dirs, z_per_distance = pixel_rays(block_intrinsics, *shape)
    directions, factor = transform_directions(cam_to_obj, camera_dirs.reshape(-1, 3))
    origin = cam_to_obj[:3, 3]
    t_near, t_far, crosses = ray_sphere_intersection(origin, directions, radius)
    return _Rays(
        origin,
        directions,
        factor,
        z_per_distance.reshape(-1),
        t_near.clamp_min(0.0),
        t_far,
        crosses,
        shape,
    )


def _start_from_coarse(
    reached: torch.Tensor,
    coarse_shape: tuple[int, int],
    ratio: int,
    rays: _Rays,
    neighbourhood: bool,
) -> torch.Tensor:
    """(N,) start distances of a level's rays from the coarser level's (N_coarse,) distances
    ``reached``: the smallest in the coarse pixel's 3 × 3 neighbourhood (``neighbourhood``) or the
    coarse pixel's own, and at least the ray's sphere entry."""
    nearest = reached.reshape(1, 1, *coarse_shape)
    if neighbourhood:
        nearest = -F.max_pool2d(-nearest, 3, stride=1, padding=1)  # the padding is ignored
    nearest = nearest[0, 0].repeat_interleave(ratio, 0).repeat_interleave(ratio, 1)
    return torch.maximum(nearest[: rays.shape[0], : rays.shape[1]].reshape(-1), rays.entry)


def _march(
    field: _CountedField,
    rays: _Rays,
    start: torch.Tensor | None,
    gap_per_distance: float,
    settings: TracingSettings,
    max_steps: int,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, int]:
    """Enhanced sphere tracing of one level's rays (no autograd), at most ``max_steps`` steps.

    Besides the distances it returns how far each ray's unbounding spheres, narrowed by the gap
    ``gap_per_distance · t`` to the next level's rays, cover the ray without a break (``safe``): a
    ray of the next level that passes within that gap meets no surface before it (a ball of radius d
    around a point at distance t holds the next ray over ``t ± (d − gap)``).

    Args:
        start: (N,) start distances, at least the sphere entries (None: the entries). A ray that
            starts at or beyond its sphere exit is not marched.

    Returns:
        ``(distance, hit, safe, steps)``: (N,) object-frame distances reached, (N,) bool converged,
        (N,) covered distances (0 for rays that miss the sphere), iterations run.
    """
    distance = rays.entry.clone() if start is None else start.clone()
    hit = torch.zeros_like(rays.crosses)
    safe = torch.where(rays.crosses, distance, 0.0)
    index = (rays.crosses & (distance < rays.exit)).nonzero()[:, 0]  # the rays still marching
    t, directions = distance[index], rays.directions[index]
    entry, exit_ = rays.entry[index], rays.exit[index]
    covered, blocked = t.clone(), torch.zeros_like(t, dtype=torch.bool)
    previous_t, previous_d = t.clone(), torch.zeros_like(t)
    omega = torch.full_like(t, settings.omega)
    # the finished rays' last points, evaluated again without pruning
    frozen = directions.new_zeros(0, 3)
    steps = 0
    while len(index) and steps < max_steps:
        points = rays.origin + t[:, None] * directions
        d = field(points if settings.prune else torch.cat([points, frozen]))[: len(points)]
        if settings.max_step is not None:
            # still a bound on the distance to the surface
            d = d.clamp(-settings.max_step, settings.max_step)
        # the unbounding spheres of this point and the previous one do not overlap: a surface may
        # lie between
        overshot = (omega > 1.0) & (d.abs() + previous_d.abs() < (t - previous_t).abs())
        reach = d - gap_per_distance * t
        blocked = blocked | (reach <= 0)
        extend = ~blocked & (t - reach <= covered)
        covered = torch.where(extend, torch.maximum(covered, t + reach), covered)
        converged = (d.abs() < settings.threshold) & ~overshot
        # negative d steps back
        stepped = torch.where(overshot, previous_t + previous_d, t + omega * d)
        previous_t, previous_d = (
            torch.where(overshot, previous_t, t),
            torch.where(overshot, previous_d, d),
        )
        omega = torch.where(overshot, 1.0, omega)
        t = torch.where(converged, t, stepped)
        done = converged | (t > exit_) | (t < entry)
        distance[index[done]], safe[index[done]] = t[done], covered[done]
        hit[index[converged]] = True
        if not settings.prune:
            frozen = torch.cat([frozen, points[done]])
        running = ~done
        index, t, directions, entry, exit_, covered, blocked, previous_t, previous_d, omega = (
            x[running]
            for x in (
                index,
                t,
                directions,
                entry,
                exit_,
                covered,
                blocked,
                previous_t,
                previous_d,
                omega,
            )
        )
        steps += 1
    distance[index], safe[index] = t, covered
    return distance, hit, safe, steps


def _sdf_gradient(
    field: _CountedField, points: torch.Tensor, settings: TracingSettings
) -> torch.Tensor:
    """(N, 3) object-frame SDF gradient at (N, 3) points, by autograd (differentiable itself when
    autograd is on) or by central differences."""
    if settings.normals == "central":
        offsets = settings.normal_step * torch.eye(3, dtype=points.dtype, device=points.device)
        shifted = torch.cat(
            [points[None] + offsets[:, None], points[None] - offsets[:, None]]
        ).reshape(-1, 3)
        values = field(shifted).reshape(2, 3, -1)
        return (values[0] - values[1]).T / (2.0 * settings.normal_step)
    if torch.is_inference_mode_enabled():
        raise RuntimeError(
            "autograd normals cannot be computed under torch.inference_mode(): trace under "
            "torch.no_grad() instead, or use TracingSettings(normals='central')"
        )
    create_graph = torch.is_grad_enabled()
    with torch.enable_grad():
        inputs = points if points.requires_grad else points.detach().requires_grad_(True)
        values = field(inputs)
        if not values.requires_grad:
            raise ValueError(
                "the sdf's values carry no autograd graph, so its gradient cannot give the "
                "normals: use TracingSettings(normals='central')"
            )
        (gradient,) = torch.autograd.grad(values.sum(), inputs, create_graph=create_graph)
    return gradient


def _check_inputs(
    sdf: SDF, intrinsics: torch.Tensor, cam_to_obj: torch.Tensor, height: int, width: int
) -> None:
    if not callable(sdf):
        raise TypeError(f"sdf must be a callable points (N, 3) -> (N,), got {type(sdf).__name__}")
    for name, value, shape in (
        ("intrinsics", intrinsics, (3, 3)),
        ("cam_to_obj", cam_to_obj, (4, 4)),
    ):
        if (
            not isinstance(value, torch.Tensor)
            or tuple(value.shape) != shape
            or not value.is_floating_point()
        ):
            got = (
                f"{tuple(value.shape)} {value.dtype}"
                if isinstance(value, torch.Tensor)
                else type(value).__name__
            )
            raise ValueError(f"{name} must be a floating-point tensor of shape {shape}, got {got}")
        if not torch.isfinite(value).all():
            raise ValueError(f"{name} contains NaN or inf")
    if intrinsics.dtype != cam_to_obj.dtype or intrinsics.device != cam_to_obj.device:
        raise ValueError(
            f"intrinsics ({intrinsics.dtype}, {intrinsics.device}) and cam_to_obj "
            f"({cam_to_obj.dtype}, {cam_to_obj.device}) must share dtype and device"
        )
    if not (intrinsics[0, 0] > 0 and intrinsics[1, 1] > 0):
        raise ValueError(
            f"intrinsics must have positive focal lengths, got fx={float(intrinsics[0, 0])}, "
            f"fy={float(intrinsics[1, 1])}"
        )
    if abs(float(torch.linalg.det(cam_to_obj[:3, :3]))) < 1e-12:
        raise ValueError("cam_to_obj's linear part is singular")
    if not all(isinstance(n, int) and n > 0 for n in (height, width)):
        raise ValueError(
            f"image size must be positive integers, got height={height!r}, width={width!r}"
        )
