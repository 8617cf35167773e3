"""Classical joint shape and pose optimisation through DeepDDF, on TransPoser's trajectories, view
schedule and initial estimates: Adam (lr 0.01, 50 steps: the authors' optimisation baseline; the
paper's text gives no numbers) and Levenberg–Marquardt. The paper's claim these references answer:
the learned optimiser takes 0.06 s per iteration, ELLIPSDF's classical one 0.75 s for its first
step.

**Views.** Iteration t uses the estimation loop's active views
(:func:`estimation.loop.active_views`: the first ``1 + t // views_every`` valid ones), so it sees
what TransPoser's iteration t sees.

**Residuals.** Along a fixed set of rays per view (``pixels_per_view`` pixels drawn once per run,
uniformly without replacement, so the objective is an unbiased sample of the full-image one; None:
every pixel), the observed inverse ray distance ``I_obs`` (0 off the mask:
:func:`estimation.deepddf_losses.inverse_ray_distance`) is compared with DeepDDF's at the estimate,
``I_est`` (:func:`networks.deepddf_rendering.query_camera_rays`'s ``inverse``: not thresholded, 0
for rays that miss the canonical sphere). The masks enter through the background's 0: a predicted
surface where none is observed, or the reverse, is a residual of its inverse distance. Both methods
minimise supplement A.4's Eq. 6 over the active views, ``λ_d · mean |I_est − I_obs| + λ_r ‖z‖``
(:func:`estimation.shape_inference.inverse_distance_objective`, which
:func:`~estimation.shape_inference.infer_latent` minimises over the latent alone, with a known
pose).

**Parameters.** An increment ``δ = (δp, δω, δlog s, δz)`` of P = 9 + Z numbers moves an estimate by
:func:`retract`: ``p + δp`` (world frame), ``R · Exp(δω)`` (a rotation about the object's own axes,
so(3) by kornia's ``axis_angle_to_rotation_matrix``), ``s · exp(δlog s)`` (the scale stays positive;
its logarithm is clamped to :data:`estimation.guards.SCALE_LIMITS`, the learned loop's guard) and
``z + δz``.

- **Adam** optimises one ``δ`` from the initial estimate: ``steps_per_iteration`` steps per
  iteration, one Adam state over the run, so ``iterations × steps_per_iteration`` steps in all (the
  authors' 50 steps = 10 iterations × 5).
- **Levenberg–Marquardt** takes ``steps_per_iteration`` damped Gauss–Newton steps per iteration,
  each from the current estimate, on Eq. 6 by iteratively reweighted least squares: each ``c |r|``
  (c = λ_d / (n M), n the trajectory's active views) is majorised by ``c r² / (2 max(|r|, ε)) +
  const`` and ``λ_r ‖z‖`` likewise (ε = ``residual_floor``), which keeps the objective's value and
  gradient at the estimate. With ρ the reweighted residuals and J their Jacobian at δ = 0
  (:func:`residual_jacobian`), the step solves ``(JᵀJ + Λ_z + λ D) δ = −(Jᵀρ + Λ_z z)`` (Λ_z: the
  latent term's weight on the latent's entries) with Marquardt's ``D = diag(·)`` of the matrix on
  the left, floored (``damping_floor``). A step that lowers Eq. 6 is taken and λ multiplied by
  ``damping_down``; otherwise the estimate stays and λ is multiplied by ``damping_up``; each
  trajectory has its own λ, carried over iterations.

Shapes: B trajectories, K views, H W pixels, M rays per view, Z latent size, P = 9 + Z. Frames:
world = the first camera of each trajectory, ``cam_to_world`` (B, K, 4, 4) OpenCV
(docs/conventions.md); ray directions in each view's camera frame.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, fields

import torch
from kornia.geometry.conversions import axis_angle_to_rotation_matrix
from torch.func import jacfwd, vmap

from estimation.deepddf_losses import inverse_ray_distance
from estimation.guards import SCALE_LIMITS, bounds_of_views, guarded
from estimation.loop import Views, active_views, object_to_world
from estimation.shape_inference import inverse_distance_objective
from geometry.cameras import pixel_rays
from geometry.transforms import invert_affine
from networks.deepddf import DeepDDF
from networks.deepddf_rendering import query_camera_rays
from networks.estimate import Estimate

METHODS = ("adam", "lm")
"""Adam, Levenberg–Marquardt (module docstring)."""
POSE_DIMS = 9
"""δp, δω, δlog s: the pose part of an increment; the latent's Z entries follow."""
LOG_SCALE_LIMITS = tuple(math.log(limit) for limit in SCALE_LIMITS)
DAMPING_LIMITS = (1e-10, 1e10)
"""λ stays within these, so that a long run of rejected (or taken) steps cannot overflow it."""


@dataclass(frozen=True)
class ClassicalSettings:
    """How :func:`optimise_shape_and_pose` optimises (module docstring).

    Attributes:
        method: ``"adam"`` or ``"lm"`` (Levenberg–Marquardt).
        steps_per_iteration: Adam steps, or damped Gauss–Newton steps, per iteration.
        lr: Adam's learning rate (the authors' 0.01).
        damping, damping_up, damping_down: Levenberg–Marquardt's starting λ and its factors after a
            rejected and a taken step.
        damping_floor: the damping's scaling is ``D = max(diag(A), floor · max diag(A))`` of the
            step's matrix A: 0 is Marquardt's (scale-invariant, but a direction the rays barely see
            may take a huge step), 1 Levenberg's λ times the largest curvature; 0.1 damps every
            direction at least like a tenth of the best-seen one.
        residual_floor: ε of Levenberg–Marquardt's reweighting (inverse-distance units; also bounds
            ``‖z‖``).
        pixels_per_view: M rays per view, drawn once per run; None: every pixel (H·W rays per view).
        lambda_depth, lambda_latent: λ_d and λ_r of supplement A.4 (10, 1).
        seed: seeds the rays drawn.
    """

    method: str = "adam"
    steps_per_iteration: int = 5
    lr: float = 0.01
    damping: float = 1.0
    damping_up: float = 10.0
    damping_down: float = 0.5
    damping_floor: float = 0.1
    residual_floor: float = 0.01
    pixels_per_view: int | None = 256
    lambda_depth: float = 10.0
    lambda_latent: float = 1.0
    seed: int = 0

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")
        if self.steps_per_iteration < 1:
            raise ValueError(
                f"steps_per_iteration must be at least 1, got {self.steps_per_iteration}"
            )
        if self.pixels_per_view is not None and self.pixels_per_view < 1:
            raise ValueError(
                "pixels_per_view must be at least 1 (or None: every pixel), got "
                f"{self.pixels_per_view}"
            )
        if not (self.lr > 0 and self.damping > 0 and self.residual_floor > 0):
            raise ValueError(
                f"lr, damping and residual_floor must be positive, got lr={self.lr}, "
                f"damping={self.damping}, residual_floor={self.residual_floor}"
            )
        if not 0 <= self.damping_floor <= 1:
            raise ValueError(f"damping_floor must lie in [0, 1], got {self.damping_floor}")
        if not (self.damping_up > 1 and 0 < self.damping_down < 1):
            raise ValueError(
                f"damping_up must exceed 1 and damping_down lie in (0, 1), got {self.damping_up} "
                f"and {self.damping_down}"
            )
        if self.lambda_depth < 0 or self.lambda_latent < 0:
            raise ValueError(
                f"lambda_depth and lambda_latent must not be negative, got {self.lambda_depth} and "
                f"{self.lambda_latent}"
            )


DEFAULT_SETTINGS = ClassicalSettings()
"""Adam, 5 steps per iteration at lr 0.01 (the authors' 50 steps over 10 iterations), 256 rays per
view."""


@dataclass
class PixelSample:
    """The fixed rays of a run. directions: (B, K, M, 3) unit, camera frame; target: (B, K, M)
    observed inverse ray distance (0 off the mask)."""

    directions: torch.Tensor
    target: torch.Tensor


@dataclass
class ClassicalResult:
    """``estimates``: the T + 1 (B, ·) estimates, the initial one first, detached (as
    :class:`estimation.loop.EstimationResult`'s); ``seconds``: the wall-clock time of each of the T
    iterations for the whole batch (the rays drawn before the first are not counted)."""

    estimates: list[Estimate]
    seconds: list[float]

    @property
    def attention(self) -> list[None]:
        """One None per iteration: a classical optimiser attends to no view (TransPoser's evaluation
        skips it)."""
        return [None] * len(self.seconds)


def sample_pixels(
    views: Views, pixels_per_view: int | None, seed: int = 0, per_view_position: bool = False
) -> PixelSample:
    """Draw ``pixels_per_view`` pixels of every view, uniformly without replacement (None, or at
    least H·W: all, in order). ``per_view_position``: the same pixels in the k-th view of every
    trajectory, so that what a trajectory gets does not depend on the other trajectories of its
    batch (else each view draws its own)."""
    batch, count, height, width = views.depth.shape
    if pixels_per_view is None or pixels_per_view >= height * width:
        pixels = torch.arange(height * width, device=views.depth.device).expand(batch * count, -1)
    else:
        generator = torch.Generator().manual_seed(seed)
        rows = count if per_view_position else batch * count
        pixels = torch.rand(rows, height * width, generator=generator).argsort(-1)[
            :, :pixels_per_view
        ]
        pixels = (pixels.repeat(batch, 1) if per_view_position else pixels).to(views.depth.device)
    intrinsics = views.intrinsics.reshape(-1, 3, 3)
    directions, _ = pixel_rays(intrinsics, height, width)
    target = inverse_ray_distance(
        views.depth.reshape(-1, height, width), views.mask.reshape(-1, height, width), intrinsics
    ).reshape(batch * count, -1)
    directions = directions.reshape(batch * count, -1, 3).gather(
        1, pixels[..., None].expand(-1, -1, 3)
    )
    shape = (batch, count, pixels.shape[1])
    return PixelSample(directions.reshape(*shape, 3), target.gather(1, pixels).reshape(shape))


def retract(estimate: Estimate, delta: torch.Tensor) -> Estimate:
    """The (B, ·) estimate moved by the (B, P) increment ``δ = (δp, δω, δlog s, δz)`` (module
    docstring)."""
    rotation = estimate.rotation() @ axis_angle_to_rotation_matrix(delta[:, 3:6])
    scale = (estimate.s.log() + delta[:, 6:9]).clamp(*LOG_SCALE_LIMITS).exp()
    return Estimate.from_pose(
        rotation, scale, estimate.p + delta[:, :3], estimate.z + delta[:, POSE_DIMS:]
    )


def _selected(views: Views, active: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(flat view indices, their trajectories)`` of the (B, K) ``active`` views, in (b, k) order:
    each (V,)."""
    index = active.reshape(-1).nonzero().flatten()
    return index, index // views.depth.shape[1]


def predicted_inverse(
    deepddf: DeepDDF, estimate: Estimate, views: Views, sample: PixelSample, active: torch.Tensor
) -> torch.Tensor:
    """(B, K, M) DeepDDF's inverse ray distance along the sample's rays at the estimate, 0 in
    inactive views (differentiable in the estimate)."""
    batch, count, rays = sample.target.shape
    index, trajectory = _selected(views, active)
    cam_to_obj = (
        invert_affine(object_to_world(estimate))[trajectory]
        @ views.cam_to_world.reshape(-1, 4, 4)[index]
    )
    inverse = query_camera_rays(
        deepddf, estimate.z[trajectory], cam_to_obj, sample.directions.reshape(-1, rays, 3)[index]
    ).inverse
    full = inverse.new_zeros(batch * count, rays)
    full[index] = inverse
    return full.reshape(batch, count, rays)


def objective(
    deepddf: DeepDDF,
    estimate: Estimate,
    views: Views,
    sample: PixelSample,
    active: torch.Tensor,
    settings: ClassicalSettings,
) -> torch.Tensor:
    """(B,) Eq. 6 at the estimate over the (B, K) ``active`` views (module docstring)."""
    return inverse_distance_objective(
        predicted_inverse(deepddf, estimate, views, sample, active),
        sample.target,
        estimate.z,
        settings.lambda_depth,
        settings.lambda_latent,
        active,
    )


def residual_jacobian(
    deepddf: DeepDDF, estimate: Estimate, views: Views, sample: PixelSample, active: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """The residuals ``I_est − I_obs`` along the sample's rays and their Jacobian w.r.t. the
    increment δ of :func:`retract` at δ = 0: (B, K·M) and (B, K·M, P), rows (b, k, m) in order, 0
    for inactive views.

    One backward pass gives every row: each ray is rendered with its own copy of the pose increment
    and of the latent's voxel grid (a ray depends on no other ray's copies), so the gradient of the
    rays' sum w.r.t. the copies holds each ray's derivatives. The grid's rows become latent rows
    through the decoder's Jacobian (forward mode, Z columns per trajectory); a DeepDDF without a
    voxel grid copies the latent itself. Memory: the grid copies take (rays × grid size) numbers.
    """
    batch, count, rays = sample.target.shape
    index, trajectory = _selected(views, active)
    ray_trajectory = trajectory.repeat_interleave(rays)
    per_ray = estimate.detach().rows(ray_trajectory)
    pose_delta = per_ray.p.new_zeros(len(ray_trajectory), POSE_DIMS, requires_grad=True)
    moved = retract(per_ray, torch.cat([pose_delta, torch.zeros_like(per_ray.z)], dim=1))
    cam_to_world = views.cam_to_world.reshape(-1, 4, 4)[index].repeat_interleave(rays, dim=0)
    cam_to_obj = invert_affine(object_to_world(moved)) @ cam_to_world
    directions = sample.directions.reshape(-1, rays, 3)[index].reshape(-1, 1, 3)
    if deepddf.config.use_voxel_grid:
        with torch.no_grad():
            grid = deepddf.voxel_grid(estimate.z)
            # (B, C, G, G, G, Z)
            grid_jacobian = vmap(jacfwd(lambda z: deepddf.voxel_grid(z[None])[0]))(estimate.z)
        copies = grid[ray_trajectory].requires_grad_(True)
        inverse = query_camera_rays(
            deepddf, per_ray.z, cam_to_obj, directions, grid=copies
        ).inverse[:, 0]
    else:
        copies = per_ray.z.clone().requires_grad_(True)
        inverse = query_camera_rays(deepddf, copies, cam_to_obj, directions).inverse[:, 0]
    pose_rows, copy_rows = torch.autograd.grad(inverse.sum(), [pose_delta, copies])
    if deepddf.config.use_voxel_grid:
        latent_rows = copy_rows.new_empty(len(copy_rows), estimate.z.shape[1])
        for b in trajectory.unique().tolist():
            rows = ray_trajectory == b
            latent_rows[rows] = copy_rows[rows].flatten(1) @ grid_jacobian[b].flatten(0, -2)
    else:
        latent_rows = copy_rows
    jacobian = pose_rows.new_zeros(batch * count, rays, POSE_DIMS + estimate.z.shape[1])
    jacobian[index] = torch.cat([pose_rows, latent_rows], dim=1).reshape(len(index), rays, -1)
    residual = inverse.new_zeros(batch * count, rays)
    residual[index] = (
        inverse.detach().reshape(len(index), rays) - sample.target.reshape(-1, rays)[index]
    )
    return residual.reshape(batch, -1), jacobian.reshape(batch, count * rays, -1)


def autograd_copies(views: Views, estimate: Estimate) -> tuple[Views, Estimate]:
    """Copies of ``views`` and of the detached ``estimate`` that autograd may use (tensors made
    inside ``torch.inference_mode``, as Lightning's test and predict loops make them, cannot enter a
    graph). Call inside ``torch.inference_mode(False)``."""
    return (
        Views(*(getattr(views, field.name).clone() for field in fields(Views))),
        Estimate(*(value.clone() for value in estimate.detach().as_tuple())),
    )


def _clock(device: torch.device) -> float:
    """``time.perf_counter()`` once the device's queued work is done."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    return time.perf_counter()


def optimise_shape_and_pose(
    deepddf: DeepDDF,
    views: Views,
    initial: Estimate,
    iterations: int = 10,
    views_every: int = 2,
    settings: ClassicalSettings = DEFAULT_SETTINGS,
    on_iteration: Callable[[int, Estimate], None] | None = None,
) -> ClassicalResult:
    """Optimise the (B, ·) ``initial`` estimates through the frozen DeepDDF for ``iterations``
    iterations, a view added every ``views_every`` (module docstring). DeepDDF's parameters are not
    changed and get no gradient. Runs with autograd also inside ``torch.inference_mode``
    (Lightning's test and predict loops).

    Args:
        views: the trajectories' observations (:class:`estimation.loop.Views`).
        on_iteration: called with ``(t, estimate after iteration t)``, t = 0 … T − 1, as the loop's.

    Returns:
        A :class:`ClassicalResult`: ``estimates[t + 1]`` follows iteration t, as in
        :func:`estimation.loop.estimate_shape_and_pose`.
    """
    if iterations < 1 or views_every < 1:
        raise ValueError(
            f"iterations and views_every must be at least 1, got {iterations} and {views_every}"
        )
    with torch.inference_mode(False), torch.enable_grad():
        views, estimate = autograd_copies(views, initial)
        sample = sample_pixels(views, settings.pixels_per_view, settings.seed)
        method = _adam if settings.method == "adam" else _levenberg_marquardt
        step = method(deepddf, estimate, settings)
        estimates, seconds = [estimate], []
        for t in range(iterations):
            started = _clock(views.depth.device)
            active = active_views(views, t, views_every)
            estimate = step(estimate, views, sample, active)
            bounds = bounds_of_views(views.boxes, active)
            estimate = guarded(estimate.detach(), t, bounds)
            seconds.append(_clock(views.depth.device) - started)
            if on_iteration is not None:
                on_iteration(t, estimate)
            estimates.append(estimate)
    return ClassicalResult(estimates, seconds)


Step = Callable[[Estimate, Views, PixelSample, torch.Tensor], Estimate]
"""One iteration of a method: ``(estimate, views, sample, active views) → the next estimate``."""


def _adam(deepddf: DeepDDF, initial: Estimate, settings: ClassicalSettings) -> Step:
    """Adam on one increment δ from ``initial``, its state kept over the iterations; each iteration
    starts from the guarded estimate's translation (a projection: δp ← p − p_initial, which the
    guard alone would not feed back)."""
    delta = initial.p.new_zeros(len(initial.p), POSE_DIMS + initial.z.shape[1], requires_grad=True)
    optimiser = torch.optim.Adam([delta], lr=settings.lr)

    def step(
        estimate: Estimate, views: Views, sample: PixelSample, active: torch.Tensor
    ) -> Estimate:
        with (
            torch.no_grad()
        ):  # only where the guard moved p, so that an unguarded run is Adam's, bit for bit
            moved = estimate.p != initial.p + delta[:, :3]
            delta[:, :3] = torch.where(moved, estimate.p - initial.p, delta[:, :3])
        for _ in range(settings.steps_per_iteration):
            value = objective(
                deepddf, retract(initial, delta), views, sample, active, settings
            ).sum()
            (delta.grad,) = torch.autograd.grad(value, [delta])
            optimiser.step()
        return retract(initial, delta.detach())

    return step


def _levenberg_marquardt(deepddf: DeepDDF, initial: Estimate, settings: ClassicalSettings) -> Step:
    """Damped, reweighted Gauss–Newton steps from the current estimate (module docstring), with a λ
    per trajectory (starting at ``damping``), taken only where Eq. 6 falls."""
    damping = initial.p.new_full((len(initial.p),), settings.damping)

    def step(
        estimate: Estimate, views: Views, sample: PixelSample, active: torch.Tensor
    ) -> Estimate:
        nonlocal damping
        # (B,) c
        per_ray = settings.lambda_depth / (active.sum(1) * sample.target.shape[2]).clamp_min(1)
        latent_entries = torch.cat(
            [estimate.p.new_zeros(POSE_DIMS), estimate.p.new_ones(estimate.z.shape[1])]
        )
        for _ in range(settings.steps_per_iteration):
            residual, jacobian = residual_jacobian(deepddf, estimate, views, sample, active)
            cost = inverse_distance_objective(
                residual.reshape(sample.target.shape),
                torch.zeros_like(sample.target),
                estimate.z,
                settings.lambda_depth,
                settings.lambda_latent,
                active,
            )
            weight = (per_ray[:, None] / residual.abs().clamp_min(settings.residual_floor)).sqrt()
            latent_weight = settings.lambda_latent / estimate.z.norm(dim=1).clamp_min(
                settings.residual_floor
            )
            residual, jacobian = residual * weight, jacobian * weight[..., None]
            normal = jacobian.transpose(1, 2) @ jacobian + latent_weight[
                :, None, None
            ] * torch.diag(latent_entries)
            gradient = (jacobian.transpose(1, 2) @ residual[..., None])[..., 0]
            gradient[:, POSE_DIMS:] += latent_weight[:, None] * estimate.z
            diagonal = normal.diagonal(dim1=1, dim2=2)
            scaling = torch.maximum(
                diagonal, settings.damping_floor * diagonal.amax(1, keepdim=True)
            )
            scaling = scaling.clamp_min(torch.finfo(scaling.dtype).tiny)
            delta = torch.linalg.solve(
                normal + torch.diag_embed(damping[:, None] * scaling), -gradient[..., None]
            )
            candidate = retract(estimate, delta[..., 0])
            with torch.no_grad():
                new_cost = objective(deepddf, candidate, views, sample, active, settings)
            taken = torch.isfinite(new_cost) & (new_cost < cost)
            estimate = Estimate(
                *(
                    torch.where(taken[:, None], new, old)
                    for new, old in zip(candidate.as_tuple(), estimate.as_tuple(), strict=True)
                )
            )
            damping = torch.where(
                taken, damping * settings.damping_down, damping * settings.damping_up
            )
            damping = damping.clamp(*DAMPING_LIMITS)
        return estimate

    return step
