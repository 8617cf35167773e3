"""A classical pose refinement after the learned iterations: Adam on the pose alone, through the frozen DeepDDF.

The learned optimiser ends close to the true pose but not on it (docs/benchmarks.md, "Pose refinement"): its
update at a small residual is imprecise. Supplement A.4's objective (Eq. 6, :mod:`estimation.classical`) compares
DeepDDF's inverse ray distance at the estimate with the observed one along a fixed set of rays; from a start
within ~15° its gradient in the pose points the right way, so a few Adam steps on the pose, with the latent
kept at the learned estimate's, take the rotation further towards the truth.

**What moves.** An increment ``(δp, δω, δlog s)`` of :func:`estimation.classical.retract` (world-frame
translation, a rotation about the object's own axes, the logarithm of the scale), from zero; the latent is not
changed (moving it too was measured to undo part of the rotation's gain). All valid views of each trajectory
are used. The result is guarded as every iteration's (:func:`estimation.guards.guarded`).

Shapes: B trajectories, K views, Z latent size. Frames: world = the first camera of each trajectory.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from estimation.classical import DEFAULT_SETTINGS, POSE_DIMS, autograd_copies, objective, retract, sample_pixels
from estimation.guards import bounds_of_views, guarded
from estimation.loop import Views
from networks.deepddf import DeepDDF
from networks.estimate import Estimate


@dataclass(frozen=True)
class PoseRefinement:
    """How :func:`refine_pose` refines (module docstring).

    Attributes:
        steps: Adam steps (0: no refinement, the learned estimate is final).
        lr: Adam's learning rate.
        rays_per_view: rays drawn uniformly without replacement per view, once per call, the same pixels in the
            k-th view of every trajectory (a trajectory's result does not depend on its batch); None: every pixel.
        rotation_only: move the rotation alone (translation and scale stay the learned estimate's).
        seed: seeds the rays drawn.
    """

    steps: int = 0
    lr: float = 0.01
    rays_per_view: int | None = 512
    rotation_only: bool = False
    seed: int = 0

    def __post_init__(self):
        if self.steps < 0:
            raise ValueError(f"refinement steps must not be negative, got {self.steps}")
        if not self.lr > 0:
            raise ValueError(f"refinement lr must be positive, got {self.lr}")
        if self.rays_per_view is not None and self.rays_per_view < 1:
            raise ValueError(f"refinement rays_per_view must be at least 1 (or None: every pixel), got "
                             f"{self.rays_per_view}")

    @property
    def enabled(self) -> bool:
        return self.steps > 0


NO_REFINEMENT = PoseRefinement()
"""No refinement: the learned loop's last estimate is the result."""


def refine_pose(deepddf: DeepDDF, views: Views, estimate: Estimate, settings: PoseRefinement) -> Estimate:
    """The (B, ·) ``estimate`` after ``settings.steps`` Adam steps on its pose over all valid views (module
    docstring), detached; its latent is ``estimate.z``. Runs with autograd also inside ``torch.inference_mode``.

    Raises:
        FloatingPointError: when the refined estimate is not finite (:func:`estimation.guards.guarded`).
    """
    if not settings.enabled:
        return estimate.detach()
    with torch.inference_mode(False), torch.enable_grad():
        views, start = autograd_copies(views, estimate)
        sample = sample_pixels(views, settings.rays_per_view, settings.seed, per_view_position=True)
        pose = start.p.new_zeros(len(start.p), POSE_DIMS, requires_grad=True)
        latent = torch.zeros_like(start.z)
        moving = torch.ones(POSE_DIMS, dtype=pose.dtype, device=pose.device)  # δp, δω, δlog s
        if settings.rotation_only:
            moving[:3], moving[6:] = 0.0, 0.0
        optimiser = torch.optim.Adam([pose], lr=settings.lr)
        for _ in range(settings.steps):
            value = objective(deepddf, retract(start, torch.cat([pose * moving, latent], 1)), views, sample,
                              views.valid, DEFAULT_SETTINGS).sum()  # its λ_d, λ_r: A.4's
            pose.grad, = torch.autograd.grad(value, [pose])
            optimiser.step()
        refined = retract(start, torch.cat([pose.detach() * moving, latent], 1))
    bounds = bounds_of_views(views.boxes, views.valid)
    try:
        return guarded(refined, settings.steps, bounds)
    except FloatingPointError as error:
        raise FloatingPointError(f"the pose refinement's estimate after {error}") from None
