"""DIST-style shape inference: a DeepSDF latent fitted to observed depth through the sphere tracer.

The paper's Table 2 baseline (supplement A.4): the same objective, optimiser and steps as DeepDDF's
:func:`estimation.shape_inference.infer_latent` — Adam on ``λ_d · mean |I_est − I_obs| + λ_r ‖z‖``
over inverse ray distances, the camera and object poses known — but the estimated image ``I_est`` is
DeepSDF sphere-traced (:func:`estimation.sphere_tracing.trace_depth`) instead of DeepDDF's direct
output. As in the paper, DIST's normal term is left out. A pixel the tracer misses has ``I_est = 0``
and no gradient (the silhouette is not differentiable in sphere tracing; DIST's own answer to it is
not part of the comparison).

The tracer's settings default to :data:`DEEPSDF_TRACING`: DIST's step schedule (50 steps in all,
3/3/44 over the strides 4/2/1), with every step clamped to DeepSDF's training clamp δ = 0.1 (a
learned SDF's values beyond it are extrapolation: the tiny DeepSDF overestimates 84 % of the
distances beyond 0.1, docs/deepsdf.md) and no normals (neither the depth objective nor the point
clouds use them). :data:`DEEPSDF_EXACT_TRACING` traces every level to convergence instead (the
reference setting; docs/sphere_tracing.md compares the two).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch

from estimation.deepddf_losses import inverse_ray_distance
from estimation.shape_inference import (
    OCTAHEDRON_DIRECTIONS,
    depth_views_to_points,
    inverse_distance_objective,
    sphere_cameras,
)
from estimation.sphere_tracing import trace_depth
from estimation.sphere_tracing_settings import DIST_LEVEL_STEPS, TracingSettings
from networks.deepsdf import DeepSDF

DEEPSDF_EXACT_TRACING = TracingSettings(max_step=0.1, normals="none")
"""Every level traced to convergence, for a DeepSDF trained with clamp 0.1, depth only (module
docstring)."""

DEEPSDF_TRACING = TracingSettings(max_step=0.1, normals="none", level_steps=DIST_LEVEL_STEPS)
"""DIST's step schedule for a DeepSDF trained with clamp 0.1, depth only (module docstring)."""


@contextmanager
def frozen_for_inference(model: DeepSDF) -> Iterator[None]:
    """The network in eval mode (no dropout) without parameter gradients, with autograd on (the
    tracer's final steps and normals need it, also inside ``torch.inference_mode``); all restored on
    exit."""
    requires_grad = [p.requires_grad for p in model.parameters()]
    was_training = model.training
    model.requires_grad_(False).eval()
    try:
        with torch.inference_mode(False), torch.enable_grad():
            yield
    finally:
        model.train(was_training)
        for parameter, flag in zip(model.parameters(), requires_grad, strict=True):
            parameter.requires_grad_(flag)


def traced_inverse_distance(
    model: DeepSDF,
    latent: torch.Tensor,
    intrinsics: torch.Tensor,
    cam_to_obj: torch.Tensor,
    height: int,
    width: int,
    settings: TracingSettings | None = None,
) -> torch.Tensor:
    """(V, H·W) inverse ray distances of the latent's (Z,) surface traced from V cameras:
    ``intrinsics`` (V, 3, 3), ``cam_to_obj`` (V, 4, 4) (OpenCV camera → canonical object frame); 0
    where a ray misses. Differentiable w.r.t. ``latent`` through the tracer's final steps."""
    settings = settings or DEEPSDF_TRACING
    field = model.sdf_of(latent)
    images = []
    for view_intrinsics, pose in zip(intrinsics, cam_to_obj, strict=True):
        traced = trace_depth(field, view_intrinsics, pose, height, width, settings)
        images.append(
            inverse_ray_distance(
                traced.depth[None], traced.mask[None], view_intrinsics[None]
            ).reshape(-1)
        )
    return torch.stack(images)


def infer_sdf_latent(
    model: DeepSDF,
    initial_latent: torch.Tensor,
    depth: torch.Tensor,
    mask: torch.Tensor,
    intrinsics: torch.Tensor,
    cam_to_obj: torch.Tensor,
    steps: int = 200,
    lr: float = 1e-3,
    lambda_depth: float = 10.0,
    lambda_latent: float = 1.0,
    settings: TracingSettings | None = None,
) -> torch.Tensor:
    """Fit one DeepSDF latent to V observed views of one object; the network stays fixed
    (:func:`frozen_for_inference`).

    Args:
        initial_latent: (Z,), typically the mean training latent.
        depth: (V, H, W) observed z-depth (0 = background). mask: (V, H, W) bool.
        intrinsics: (V, 3, 3). cam_to_obj: (V, 4, 4) camera → canonical object frame.
        steps, lr, lambda_depth, lambda_latent: supplement A.4's Adam settings (200, 1e-3, 10, 1).
        settings: the tracer's (:data:`DEEPSDF_TRACING`).

    Returns:
        (Z,) detached latent.
    """
    views, height, width = depth.shape
    with frozen_for_inference(model):
        depth, mask, intrinsics, cam_to_obj, initial_latent = (
            t.clone() for t in (depth, mask, intrinsics, cam_to_obj, initial_latent)
        )
        target = inverse_ray_distance(depth, mask, intrinsics).reshape(1, views, -1)
        latent = initial_latent.requires_grad_(True)
        optimizer = torch.optim.Adam([latent], lr=lr)
        for _ in range(steps):
            predicted = traced_inverse_distance(
                model, latent, intrinsics, cam_to_obj, height, width, settings
            )
            loss = inverse_distance_objective(
                predicted[None], target, latent[None], lambda_depth, lambda_latent
            ).sum()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
    return latent.detach()


def traced_point_cloud(
    model: DeepSDF,
    latent: torch.Tensor,
    image_size: int = 128,
    fov_degrees: float = 60.0,
    directions: torch.Tensor = OCTAHEDRON_DIRECTIONS,
    settings: TracingSettings | None = None,
) -> torch.Tensor:
    """(N, 3) object-frame points of the latent's (Z,) surface sphere-traced from the viewpoints
    ``directions`` (V, 3) on the unit sphere looking at the origin — the same cameras as DeepDDF's
    :func:`estimation.shape_inference.fuse_point_cloud`, so both models' clouds are built alike."""
    settings = settings or DEEPSDF_TRACING
    intrinsics, poses = sphere_cameras(image_size, fov_degrees, directions.to(latent))
    depths, masks = [], []
    with frozen_for_inference(model):
        field = model.sdf_of(latent.detach().clone())
        for pose in poses:
            traced = trace_depth(field, intrinsics, pose, image_size, image_size, settings)
            depths.append(traced.depth.detach())
            masks.append(traced.mask)
    return depth_views_to_points(torch.stack(depths), torch.stack(masks), intrinsics, poses)
