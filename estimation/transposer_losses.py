"""TransPoser's per-iteration loss (supplement B.1), symmetry-aware.

    L = λ_p MSE(p, p_gt) + λ_g (1 − cos(d_g, d_g,gt)) + λ_r (1 − cos(d_r, d_r,gt)) + λ_s MSE(s,
    s_gt)
        + λ_z MSE(z, z_gt)

with λ_p = 10 and the others 1 (λ_r = 0.1 for tables). For objects with a Scan2CAD symmetry about
their up axis the red axis is ambiguous (FS-Net-style handling, as in the authors' public code;
docs/paper_map.md):

- ``__SYM_ROTATE_UP_2/4``: the red-axis term is the minimum over the ground truth turned by the
  symmetry rotations ``R_gt · R_y(2πk/m)``; for a quarter turn (k odd, m = 4) the object's x and z
  scales swap, so the scale target follows the chosen turn.
- ``__SYM_ROTATE_UP_INF``: the red-axis term is dropped; the up axis is the only rotation target.

Shapes: B trajectories, Z latent size. Symmetries are given as indices into
:data:`geometry.rotations.SYMMETRY_LABELS`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch.nn import functional as F

from geometry.rotations import SYMMETRY_LABELS, SYMMETRY_ORDERS, rotation_about_y
from networks.estimate import Estimate

INF_CODE = SYMMETRY_LABELS.index("__SYM_ROTATE_UP_INF")


@dataclass(frozen=True)
class LossWeights:
    """λ_p, λ_g, λ_r, λ_s, λ_z (supplement B.1; use ``r=0.1`` for tables)."""

    p: float = 10.0
    g: float = 1.0
    r: float = 1.0
    s: float = 1.0
    z: float = 1.0


PAPER_WEIGHTS = LossWeights()
"""The paper's weights: the one place their defaults are set (the modules' ``lambda_*`` arguments
default to them)."""


def symmetric_red_targets(
    rotation: torch.Tensor, scale: torch.Tensor, symmetry: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """All red-axis (and matching scale) targets the symmetry allows, padded to 4 per sample.

    Args:
        rotation: (B, 3, 3) ground-truth rotation. scale: (B, 3). symmetry: (B,) label indices.

    Returns:
        ``(red, scales, valid)``: (B, 4, 3) red axes ``(R_gt R_y(2πk/m))[:, 0]``, (B, 4, 3) scale
        targets, (B, 4) bool — k < m (for NONE and INF only k = 0).
    """
    orders = torch.tensor(
        [SYMMETRY_ORDERS[label] or 1 for label in SYMMETRY_LABELS], device=symmetry.device
    )
    order = orders[symmetry]  # (B,)
    k = torch.arange(4, device=symmetry.device)
    angles = 2.0 * torch.pi * k[None, :] / order[:, None]  # (B, 4)
    turned = rotation[:, None] @ rotation_about_y(angles.to(rotation.dtype))  # (B, 4, 3, 3)
    quarter = (order[:, None] == 4) & (k[None, :] % 2 == 1)
    swapped = scale[:, [2, 1, 0]]
    scales = torch.where(quarter[..., None], swapped[:, None], scale[:, None].expand(-1, 4, -1))
    return turned[..., :, 0], scales, k[None, :] < order[:, None]


def transposer_loss(
    estimate: Estimate, target: dict[str, torch.Tensor], weights: LossWeights = PAPER_WEIGHTS
) -> dict[str, torch.Tensor]:
    """The weighted loss of one iteration's estimate and its terms.

    Args:
        estimate: p, d_g, d_r, s (B, 3) and z (B, Z), as the network output them (d_g, d_r not
            normalised).
        target: ``translation`` (B, 3), ``rotation`` (B, 3, 3), ``scale`` (B, 3), ``latent`` (B, Z),
            ``symmetry`` (B,) label indices.

    Returns:
        ``{"loss", "p", "g", "r", "s", "z"}`` scalars (means over the batch).
    """
    p, d_g, d_r, s, z = estimate.as_tuple()
    rotation, symmetry = target["rotation"], target["symmetry"]
    red, scales, valid = symmetric_red_targets(rotation, target["scale"], symmetry)
    red_loss = 1.0 - F.cosine_similarity(d_r[:, None], red, dim=-1)  # (B, 4)
    red_loss = torch.where(valid, red_loss, torch.full_like(red_loss, torch.inf))
    best = red_loss.argmin(dim=1)
    rows = torch.arange(len(best), device=best.device)
    chosen_red = torch.where(
        symmetry == INF_CODE, torch.zeros_like(best, dtype=red_loss.dtype), red_loss[rows, best]
    )
    terms = {
        "p": F.mse_loss(p, target["translation"]),
        "g": (1.0 - F.cosine_similarity(d_g, rotation[..., :, 1], dim=-1)).mean(),
        "r": chosen_red.mean(),
        "s": F.mse_loss(s, scales[rows, best]),
        "z": F.mse_loss(z, target["latent"]),
    }
    loss = sum(getattr(weights, name) * value for name, value in terms.items())
    return {"loss": loss, **terms}
