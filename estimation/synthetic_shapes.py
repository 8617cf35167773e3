"""Latent augmentation for small shape sets: training trajectories of shapes that exist only in
DeepDDF's latent space.

With a few dozen training shapes the latent update does not learn to read the shape from the
residual (docs/benchmarks.md, "Why S does not move": the latent error of both TransPoser and the
baseline rises with the iterations, on unseen chairs and on their own training chairs). This gives
it unlimited shapes whose observations a latent explains exactly — at the tiny size that did not
help either (same section). A fraction of each training batch gets a new shape: the latent
``z = z_a + α (z_b − z_a)``, α ~ U[0, 1], between the trajectory's own true latent ``z_a`` and
another training instance's ``z_b``, observed as DeepDDF's rendering of ``z`` at the true pose
through the trajectory's cameras, so the target latent is exact. A trajectory keeps its real views
when any rendered view covers less than ``min_object_fraction`` of the image (the sampler's 2 %
rule, supplement B.4).

Not in the paper, which trains on thousands of ShapeNet shapes; off (fraction 0) in the paper's
configs. Shapes: B trajectories, K views, H W pixels, Z latent size, N latent-table rows.
"""

from __future__ import annotations

from dataclasses import replace

import torch

from estimation.loop import Views, render_views
from networks.deepddf import DeepDDF
from networks.estimate import Estimate


def mix_latents(
    latent: torch.Tensor, table: torch.Tensor, generator: torch.Generator | None = None
) -> torch.Tensor:
    """(B, Z) points drawn uniformly on the segments from each (B, Z) ``latent`` to a random row of
    the (N, Z) ``table``."""
    partner = table[torch.randint(len(table), (len(latent),), generator=generator).to(table.device)]
    alpha = torch.rand(len(latent), 1, generator=generator).to(latent)
    return latent + alpha * (partner - latent)


def synthetic_shape_views(
    deepddf: DeepDDF,
    views: Views,
    truth: Estimate,
    table: torch.Tensor,
    fraction: float,
    min_object_fraction: float = 0.02,
    generator: torch.Generator | None = None,
) -> tuple[Views, torch.Tensor, torch.Tensor]:
    """Replace about ``fraction`` of the trajectories by latent-mixed shapes seen through DeepDDF.

    Args:
        views: the batch's real observations. truth: the (B, ·) true pose with the true latents
            ``z``.
        table: (N, Z) the training instances' latents (the partners of the mix).

    Returns:
        ``(views, latent, replaced)``: the observations with the replaced trajectories' depth and
        mask rendered by DeepDDF, the (B, Z) target latents (mixed where replaced) and the (B,) bool
        of replaced trajectories.
    """
    chosen = torch.rand(len(truth.z), generator=generator).to(truth.z.device) < fraction
    if not chosen.any():
        return views, truth.z, chosen
    mixed = torch.where(chosen[:, None], mix_latents(truth.z, table, generator), truth.z)
    selected = chosen[:, None] & views.valid
    rendered, _ = render_views(deepddf, replace(truth, z=mixed), views, selected)
    enough = torch.ones_like(selected)
    enough[selected] = rendered.mask.flatten(1).float().mean(1) >= min_object_fraction
    replaced = chosen & enough.all(dim=1)
    swap = selected & replaced[:, None]
    kept = replaced[:, None].expand_as(selected)[selected]
    depth, mask = views.depth.clone(), views.mask.clone()
    depth[swap] = rendered.depth[kept].to(depth.dtype)
    mask[swap] = rendered.mask[kept].to(mask.dtype)
    latent = torch.where(replaced[:, None], mixed, truth.z)
    return replace(views, depth=depth, mask=mask), latent, replaced
