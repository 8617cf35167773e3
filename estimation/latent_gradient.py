"""The descent direction of the observation objective in DeepDDF's latent space, at the current
pose.

Input of the gradient-informed latent step (``TransPoserConfig.latent_gradient_step``; not in the
paper, see docs/latent_update.md): per trajectory, the gradient of supplement A.4's objective (the
one :func:`estimation.shape_inference.infer_latent` minimises: mean |DeepDDF's inverse ray distance
− the observed one| over the pixels of the active views, plus ``λ_r ‖z‖``) with respect to the
latent ``z``, with the camera → object transforms of the current pose estimate held fixed, and
without the regulariser by default (``lambda_latent`` 0): the regulariser's descent direction is a
unit vector towards z = 0 (not towards the mean latent), as large as the data term's gradient, and
with it the latent error after 6 steps at the true pose stayed at 0.36 instead of falling from 0.37
to 0.27 (docs/latent_update.md). The gradient is negated and divided by its root mean square, so
that one unit of step moves every latent entry by about 1 whatever the objective's scale; the
network then decides how far to go along it.

Shapes: B trajectories, K views, H W pixels, Z latent size. Frames: world = the first camera;
``cam_to_world`` (B, K, 4, 4) OpenCV.
"""

from __future__ import annotations

import torch

from estimation.deepddf_losses import inverse_ray_distance
from estimation.shape_inference import inverse_distance_objective
from geometry.cameras import pixel_rays
from geometry.transforms import invert_affine, sim3_matrix
from networks.deepddf import DeepDDF
from networks.deepddf_rendering import query_camera_rays
from networks.estimate import Estimate


def latent_descent_direction(
    deepddf: DeepDDF,
    estimate: Estimate,
    depth: torch.Tensor,
    mask: torch.Tensor,
    intrinsics: torch.Tensor,
    cam_to_world: torch.Tensor,
    active: torch.Tensor,
    lambda_depth: float = 10.0,
    lambda_latent: float = 0.0,
    ray_stride: int = 2,
) -> torch.Tensor:
    """(B, Z) ``−∇_z objective / rms(∇_z objective)`` per trajectory (0 where the gradient is 0: no
    ray of its active views reaching the object's sphere, with ``lambda_latent`` 0); no gradient
    flows out of it.

    Args:
        deepddf: the frozen shape model. estimate: the current (B, ·) estimate (its pose and
            latent).
        depth: (B, K, H, W) observed z-depth; mask: (B, K, H, W) bool; intrinsics (B, K, 3, 3);
            cam_to_world (B, K, 4, 4). active: (B, K) bool, the views that count (this iteration's).
        lambda_depth, lambda_latent: the objective's weights (A.4's are 10 and 1; see the module
            docstring for the 0).
        ray_stride: the objective is taken on every ``ray_stride``-th pixel of each row and column
            (2: a quarter of the rays; the gradient is a mean over pixels, and a backward pass
            through every ray of every view costs ~3 renders).
    """
    batch, count, height, width = depth.shape
    # validation/test run under inference mode: ordinary tensors for autograd (the values are the
    # same)
    with torch.inference_mode(False), torch.enable_grad():
        flat = active.clone().reshape(-1)
        per_view = torch.arange(batch, device=depth.device).repeat_interleave(count)[flat]
        pose = sim3_matrix(estimate.rotation(), estimate.s, estimate.p).detach().clone()
        cam_to_obj = (invert_affine(pose)[:, None] @ cam_to_world.clone()).reshape(-1, 4, 4)[flat]
        views_intrinsics = intrinsics.clone().reshape(-1, 3, 3)[flat]
        target = inverse_ray_distance(
            depth.clone().reshape(-1, height, width)[flat],
            mask.clone().reshape(-1, height, width)[flat],
            views_intrinsics,
        )
        target = target[:, ::ray_stride, ::ray_stride].reshape(len(per_view), -1)
        directions, _ = pixel_rays(views_intrinsics, height, width)
        directions = directions[:, ::ray_stride, ::ray_stride].reshape(len(per_view), -1, 3)
        latent = estimate.z.detach().clone().requires_grad_(True)
        predicted = query_camera_rays(deepddf, latent[per_view], cam_to_obj, directions)
        full_predicted = predicted.inverse.new_zeros(batch * count, target.shape[-1])
        full_target = torch.zeros_like(full_predicted)
        full_predicted[flat], full_target[flat] = predicted.inverse, target
        objective = inverse_distance_objective(
            full_predicted.reshape(batch, count, -1),
            full_target.reshape(batch, count, -1),
            latent,
            lambda_depth,
            lambda_latent,
            views=flat.reshape(batch, count),
        )
        (gradient,) = torch.autograd.grad(objective.sum(), latent)
    rms = gradient.square().mean(dim=-1, keepdim=True).sqrt()
    return torch.where(
        rms > 0, -gradient / rms.clamp_min(torch.finfo(gradient.dtype).tiny), 0.0
    ).detach()
