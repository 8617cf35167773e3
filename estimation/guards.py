"""Guards on the estimate after every update, shared by the learned loop (:mod:`estimation.loop`)
and the classical optimisers (:mod:`estimation.classical`): non-finite values are named, the scale
is clamped to :data:`SCALE_LIMITS` and the translation to the box of the observed points widened by
:data:`TRANSLATION_MARGIN` (:func:`view_boxes`, :func:`bounds_of_views`). Neither clamp is in the
paper (docs/paper_map.md, departures); both bind only on estimates that have run away.

Frames: world = the first camera of each trajectory (as in the loop); ``x_world = R (s ⊙ x_obj) +
p``.
"""

from __future__ import annotations

from dataclasses import replace

import torch

from geometry.cameras import depth_to_points
from geometry.transforms import transform_points
from networks.estimate import Estimate

SCALE_LIMITS = (0.05, 20.0)
"""Guard on the estimated scale (world units per canonical unit): an untrained or diverging network
can drive ``s ← s ⊙ Δs`` towards 0 or ∞ within a few iterations, where surface maps (divided by
``s``) and the rendering overflow. True scales are ~1 (synthetic data: 0.8–1.2), so the limits never
bind on sane estimates."""

TRANSLATION_MARGIN = 1.0
"""Guard on the estimated translation: ``p`` is kept inside the axis-aligned box of the active
views' observed object points, widened on every side by this factor times the box's largest side.
The object's centre lies inside its own bounding box, which the observed surface points span in all
but the unseen depth, so a sane estimate is never clamped. A diverging one stays near the object,
where DeepDDF still renders it: ``p ← p + R (s ⊙ Δp)`` grows with a runaway scale (seen: a
root-mean-square translation error of ~25 m after 6 iterations in a validation epoch of the tiny
TransPoser)."""


def view_boxes(
    depth: torch.Tensor, mask: torch.Tensor, intrinsics: torch.Tensor, cam_to_world: torch.Tensor
) -> torch.Tensor:
    """(B, K, 2, 3) the world-frame lower and upper corners of each view's observed object points
    (mask set, depth > 0), unwidened; ``(+inf, −inf)`` for a view with no such point. Computed once
    per trajectory batch (:attr:`estimation.loop.Views.boxes`); :func:`bounds_of_views` combines the
    active ones.

    Args:
        depth, mask: (B, K, H, W) observed z-depth (0 = no measurement) and object mask.
        intrinsics: (B, K, 3, 3). cam_to_world: (B, K, 4, 4) OpenCV cameras.
    """
    batch, count, height, width = depth.shape
    points = depth_to_points(depth.reshape(-1, height, width), intrinsics.reshape(-1, 3, 3))
    points = transform_points(cam_to_world.reshape(-1, 4, 4), points.reshape(batch * count, -1, 3))
    points = points.reshape(batch, count, height * width, 3)
    observed = (mask & (depth > 0)).reshape(batch, count, -1, 1)
    lower = torch.where(observed, points, torch.inf).amin(2)
    upper = torch.where(observed, points, -torch.inf).amax(2)
    return torch.stack([lower, upper], dim=2)


def bounds_of_views(boxes: torch.Tensor, active: torch.Tensor) -> torch.Tensor:
    """The world-frame box that the guard keeps ``p`` in, per trajectory: (B, 2, 3) the lower and
    upper corners of the box of the (B, K) ``active`` views' observed points (their (B, K, 2, 3)
    :func:`view_boxes`), each widened by ``TRANSLATION_MARGIN`` × its largest side; ``(−inf, +inf)``
    for a trajectory with no such point (nothing to guard against)."""
    lower = torch.where(active[..., None], boxes[:, :, 0], torch.inf).amin(1)
    upper = torch.where(active[..., None], boxes[:, :, 1], -torch.inf).amax(1)
    seen = torch.isfinite(lower).all(1, keepdim=True)
    margin = TRANSLATION_MARGIN * torch.where(seen, upper - lower, 0.0).amax(1, keepdim=True)
    lower = torch.where(seen, lower - margin, -torch.inf)
    upper = torch.where(seen, upper + margin, torch.inf)
    return torch.stack([lower, upper], dim=1)


def guarded(estimate: Estimate, iteration: int, bounds: torch.Tensor | None = None) -> Estimate:
    """The estimate with its scale clamped to :data:`SCALE_LIMITS` and, given the (B, 2, 3)
    ``bounds`` of :func:`bounds_of_views`, its translation clamped into them.

    Raises:
        FloatingPointError: naming the iteration and the parameter, if any value is NaN or inf.
    """
    values = estimate.as_tuple()
    if not torch.isfinite(
        torch.cat([value.flatten(1) for value in values], 1)
    ).all():  # one read-back
        name = next(
            name
            for name, value in zip(("p", "d_g", "d_r", "s", "z"), values, strict=True)
            if not torch.isfinite(value).all()
        )
        raise FloatingPointError(f"iteration {iteration}: the estimate's {name} is not finite")
    p = estimate.p if bounds is None else estimate.p.clamp(bounds[:, 0], bounds[:, 1])
    return replace(estimate, p=p, s=estimate.s.clamp(*SCALE_LIMITS))
