"""Scale error: per-axis ratio error and the Scan2CAD benchmark's scale error."""

from __future__ import annotations

from typing import Literal

import torch

from metrics.functional._common import Reduction, check_choice, check_vectors, reduce_values

ScaleKind = Literal["scan2cad", "ratio"]
SCALE_KINDS = ("scan2cad", "ratio")


def scale_error(
    preds: torch.Tensor,
    target: torch.Tensor,
    kind: ScaleKind = "scan2cad",
    reduction: Reduction = "mean",
) -> torch.Tensor:
    """Error between predicted and ground-truth anisotropic scales.

    - ``"scan2cad"``: per sample ``100 · |mean_i(s_i / s_gt_i) − 1|``, in percent (the benchmark's
      definition: the mean of the three ratios, so errors of opposite sign on two axes cancel).
    - ``"ratio"``: per sample and axis ``|s_i / s_gt_i − 1|``, a fraction; shape (B, 3).

    Args:
        preds, target: (B, 3) scales; ``target`` must be positive.
        kind: ``"scan2cad"`` or ``"ratio"``.
        reduction: ``"mean"`` / ``"median"`` over the batch (→ scalar, or (3,) for ``"ratio"``), or
            ``"none"`` (→ (B,), or (B, 3) for ``"ratio"``).

    Raises:
        ValueError: for non-positive ground-truth scales, NaN/inf or shapes other than (B, 3).

    Example:
        >>> preds = torch.tensor([[1.25, 1.0, 0.75], [1.5, 1.5, 1.5]])
        >>> target = torch.ones(2, 3)
        >>> scale_error(preds, target, reduction="none")
        tensor([ 0., 50.])
        >>> scale_error(preds, target, kind="ratio")
        tensor([0.3750, 0.2500, 0.3750])
    """
    check_choice(kind, SCALE_KINDS, "kind")
    check_vectors(preds, target, "scale")
    if (target <= 0).any():
        bad = [int(i) for i in (target <= 0).any(-1).nonzero().flatten()[:10]]
        raise ValueError(f"target scale must be positive (batch indices {bad})")
    ratio = preds / target
    errors = 100.0 * (ratio.mean(-1) - 1.0).abs() if kind == "scan2cad" else (ratio - 1.0).abs()
    return reduce_values(errors, reduction)
