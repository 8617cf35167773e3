"""How well an estimate explains what was observed: one number per estimate, from run-time inputs
only.

The **score** of an estimate is DeepDDF's rendering at the estimate compared with the observed
views, pixel by pixel over the union of the two silhouettes (the observed mask and the rendered
one): a pixel inside both costs its depth residual ``|d_obs − d_est|`` over ``depth_tolerance``,
capped at 1; a pixel inside exactly one costs 1 (a silhouette mismatch is as bad as a residual
beyond the tolerance). The score is the mean cost over the union pixels of all of a trajectory's
scored views: 0 = the rendering explains every observed pixel within a fraction of the tolerance and
draws nothing else, 1 = the silhouettes do not overlap (or every residual is beyond the tolerance).
Lower is better. It needs no ground truth, so multi-start ranks hypotheses by it
(:mod:`estimation.multi_start`) and a user reads it as a confidence signal (docs/confidence.md).

Shapes: B trajectories, K views, H W pixels. Depth in the world's units (metres), 0 = no
measurement.
"""

from __future__ import annotations

import torch

from estimation.loop import Views, render_views
from networks.deepddf import DeepDDF
from networks.estimate import Estimate

DEPTH_TOLERANCE = 0.05
"""The depth residual (world units: 5 cm) at which an overlapping pixel costs as much as a
silhouette miss."""


def silhouette_depth_cost(
    observed_depth: torch.Tensor,
    observed_mask: torch.Tensor,
    rendered_depth: torch.Tensor,
    rendered_mask: torch.Tensor,
    depth_tolerance: float = DEPTH_TOLERANCE,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per image, the summed pixel cost over the union of the silhouettes and the union's pixel
    count (module docstring). All inputs (N, H, W): depths z-depth, masks bool. Returns two (N,)
    tensors."""
    if depth_tolerance <= 0:
        raise ValueError(f"depth_tolerance must be positive, got {depth_tolerance}")
    union, both = observed_mask | rendered_mask, observed_mask & rendered_mask
    residual = ((observed_depth - rendered_depth).abs() / depth_tolerance).clamp(max=1.0)
    cost = torch.where(both, residual, union.to(residual.dtype))
    return cost.flatten(1).sum(1), union.flatten(1).sum(1).to(cost.dtype)


def estimate_score(
    deepddf: DeepDDF,
    estimate: Estimate,
    views: Views,
    scored: torch.Tensor,
    depth_tolerance: float = DEPTH_TOLERANCE,
) -> torch.Tensor:
    """(B,) the score of each of the B estimates on its (B, K) ``scored`` views (module docstring);
    DeepDDF renders the whole image at the estimate (the rendered silhouette may leave the observed
    object's box).

    Raises:
        ValueError: when a trajectory has no scored view.
    """
    batch, count, height, width = views.depth.shape
    if not scored.any(1).all():
        raise ValueError(
            f"scored: trajectories {(~scored.any(1)).nonzero().flatten().tolist()} have no view"
        )
    flat = scored.reshape(-1)
    rendered, _ = render_views(deepddf, estimate, views, scored)
    cost, pixels = silhouette_depth_cost(
        views.depth.reshape(-1, height, width)[flat],
        views.mask.reshape(-1, height, width)[flat],
        rendered.depth,
        rendered.mask,
        depth_tolerance,
    )
    trajectory = torch.arange(batch, device=scored.device).repeat_interleave(count)[flat]
    total = cost.new_zeros(batch).index_add_(0, trajectory, cost)
    union = pixels.new_zeros(batch).index_add_(0, trajectory, pixels)
    return total / union.clamp_min(1.0)
