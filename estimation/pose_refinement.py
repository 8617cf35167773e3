"""A classical pose refinement after the learned iterations: Adam on the pose alone, through the
frozen DeepDDF.

The learned optimiser ends close to the true pose but not on it (docs/benchmarks.md, "The
learned optimiser near the truth"): its update at a small residual is imprecise. Supplement A.4's
objective (Eq. 6, :mod:`estimation.classical`) compares DeepDDF's inverse ray distance at the
estimate with the observed one along a fixed set of rays; from a start within ~15° its gradient in
the pose points the right way, so a few Adam steps on the pose, with the latent kept at the learned
estimate's, take the rotation further towards the truth.

**What moves.** An increment ``(δp, δω, δlog s)`` of :func:`estimation.classical.retract`
(world-frame translation, a rotation about the object's own axes, the logarithm of the scale), from
zero; the latent stays the learned estimate's (moving it together with the pose undoes part of the
rotation's gain: docs/benchmarks.md), unless ``latent_rounds`` asks for phases on the latent alone
between pose phases. All valid views of each trajectory are used. The result is guarded as every
iteration's (:func:`estimation.guards.guarded`).

Shapes: B trajectories, K views, Z latent size. Frames: world = the first camera of each trajectory.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from estimation.classical import (
    DEFAULT_SETTINGS,
    POSE_DIMS,
    autograd_copies,
    objective,
    retract,
    sample_pixels,
)
from estimation.guards import bounds_of_views, guarded
from estimation.loop import Views
from networks.deepddf import DeepDDF
from networks.estimate import Estimate


@dataclass(frozen=True)
class PoseRefinement:
    """How :func:`refine_pose` refines (module docstring).

    Attributes:
        steps: Adam steps on the pose (0: no refinement, the learned estimate is final).
        lr: Adam's learning rate for the pose.
        rays_per_view: rays drawn uniformly without replacement per view, once per phase, the same
            pixels in the k-th view of every trajectory (a trajectory's result does not depend on
            its batch); None: every pixel.
        rotation_only: move the rotation alone (translation and scale stay the learned estimate's).
        latent_rounds: after the first pose phase, this many rounds of ``latent_steps`` Adam steps
            on the latent alone (at ``latent_lr``, the pose kept) followed by ``steps`` on the pose
            again (0: the latent is the learned estimate's).
        latent_steps, latent_lr: the latent phases' steps and learning rate.
        seed: seeds the rays drawn (each phase its own draw).
    """

    steps: int = 0
    lr: float = 0.01
    rays_per_view: int | None = 512
    rotation_only: bool = False
    latent_rounds: int = 0
    latent_steps: int = 60
    latent_lr: float = 0.003
    seed: int = 0

    def __post_init__(self):
        if self.steps < 0 or self.latent_rounds < 0 or self.latent_steps < 0:
            raise ValueError(
                "refinement steps, latent_rounds and latent_steps must not be negative, got "
                f"{self.steps}, {self.latent_rounds} and {self.latent_steps}"
            )
        if not self.lr > 0 or not self.latent_lr > 0:
            raise ValueError(
                f"refinement lr and latent_lr must be positive, got {self.lr} and {self.latent_lr}"
            )
        if self.rays_per_view is not None and self.rays_per_view < 1:
            raise ValueError(
                "refinement rays_per_view must be at least 1 (or None: every pixel), got "
                f"{self.rays_per_view}"
            )

    @property
    def enabled(self) -> bool:
        return self.steps > 0


NO_REFINEMENT = PoseRefinement()
"""No refinement: the learned loop's last estimate is the result."""


def pose_and_latent_masks(
    latent_size: int, rotation_only: bool = False, like: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """The (9 + Z,) masks of :func:`adam_phase` that move the pose (δp, δω, δlog s; only δω with
    ``rotation_only``) and the latent alone, with ``like``'s dtype and device."""
    options = {} if like is None else {"dtype": like.dtype, "device": like.device}
    pose = torch.zeros(POSE_DIMS + latent_size, **options)
    pose[3:6] = 1.0
    if not rotation_only:
        pose[:POSE_DIMS] = 1.0
    latent = torch.zeros_like(pose)
    latent[POSE_DIMS:] = 1.0
    return pose, latent


def adam_phase(
    deepddf: DeepDDF,
    views: Views,
    start: Estimate,
    moving: torch.Tensor,
    steps: int,
    lr: float,
    rays_per_view: int | None,
    seed: int,
) -> Estimate:
    """``start`` after ``steps`` Adam steps on the entries of its increment (δp, δω, δlog s, δz)
    where the (9 + Z,) ``moving`` is 1 (:func:`pose_and_latent_masks`), through A.4's objective (its
    default λ_d, λ_r) on rays drawn once for the phase (:class:`PoseRefinement`'s ``rays_per_view``,
    ``seed``). Needs autograd-enabled copies of the views and estimate
    (:func:`estimation.classical.autograd_copies`)."""
    sample = sample_pixels(views, rays_per_view, seed, per_view_position=True)
    delta = start.p.new_zeros(len(start.p), len(moving), requires_grad=True)
    optimiser = torch.optim.Adam([delta], lr=lr)
    for _ in range(steps):
        value = objective(
            deepddf, retract(start, delta * moving), views, sample, views.valid, DEFAULT_SETTINGS
        ).sum()
        (delta.grad,) = torch.autograd.grad(value, [delta])
        optimiser.step()
    return retract(start, delta.detach() * moving)


def refine_pose(
    deepddf: DeepDDF, views: Views, estimate: Estimate, settings: PoseRefinement
) -> Estimate:
    """The (B, ·) ``estimate`` after ``settings.steps`` Adam steps on its pose over all valid views
    (module docstring), and ``settings.latent_rounds`` rounds of latent then pose steps, detached;
    without rounds its latent is ``estimate.z``. Runs with autograd also inside
    ``torch.inference_mode``.

    Raises:
        FloatingPointError: when the refined estimate is not finite
            (:func:`estimation.guards.guarded`).
    """
    if not settings.enabled:
        return estimate.detach()
    with torch.inference_mode(False), torch.enable_grad():
        copies, refined = autograd_copies(views, estimate)
        pose, latent = pose_and_latent_masks(refined.z.shape[1], settings.rotation_only, refined.p)
        refined = adam_phase(
            deepddf,
            copies,
            refined,
            pose,
            settings.steps,
            settings.lr,
            settings.rays_per_view,
            settings.seed,
        )
        for round_ in range(1, settings.latent_rounds + 1):
            refined = adam_phase(
                deepddf,
                copies,
                refined,
                latent,
                settings.latent_steps,
                settings.latent_lr,
                settings.rays_per_view,
                settings.seed + 2 * round_ - 1,
            )
            refined = adam_phase(
                deepddf,
                copies,
                refined,
                pose,
                settings.steps,
                settings.lr,
                settings.rays_per_view,
                settings.seed + 2 * round_,
            )
    # the caller's views: their boxes may be computed already
    bounds = bounds_of_views(views.boxes, views.valid)
    try:
        return guarded(refined.detach(), settings.steps, bounds)
    except FloatingPointError as error:
        raise FloatingPointError(f"the pose refinement's estimate after {error}") from None
