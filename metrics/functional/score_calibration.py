"""How well a per-estimate score (lower = better, e.g. :mod:`estimation.estimate_score`) tells good
estimates from bad ones, given which estimates succeeded.

* ``auroc``: the probability that a random success scores lower than a random failure (torchmetrics'
  ``binary_auroc`` of ``−score``; 0.5 = no better than chance, 1 = every success below every
  failure).
* ``reliability``: the estimates sorted by score and cut into ``bins`` groups of (nearly) equal
  count (score deciles by default); per group its largest score, its count and its success rate — a
  well-behaved score has success rates falling from the first group to the last.
* ``threshold``: the largest score ``τ`` such that the estimates with score ≤ τ succeed at least
  ``precision`` of the time (0.9), with the fraction of all successes they keep (``recall``) and of
  all estimates (``accepted``); None when even the best-scored estimate alone misses the precision.
"""

from __future__ import annotations

import math

import torch
from torchmetrics.functional.classification import binary_auroc


def score_calibration(
    score: torch.Tensor, success: torch.Tensor, bins: int = 10, precision: float = 0.9
) -> dict:
    """The calibration of the (N,) ``score`` against the (N,) bool ``success`` (module docstring).

    Returns:
        ``{"auroc", "reliability": [{"score_max", "count", "success_rate"}, …], "threshold":
        {"score", "precision", "recall", "accepted"} or None, "success_rate", "count"}``; ``auroc``
        is NaN when all estimates succeeded or all failed (it is undefined).

    Raises:
        ValueError: for shapes that differ, non-finite scores, ``bins`` < 1 or ``precision`` outside
            (0, 1].
    """
    if score.shape != success.shape or score.ndim != 1:
        raise ValueError(
            f"score and success must be (N,) alike, got {tuple(score.shape)} and "
            f"{tuple(success.shape)}"
        )
    if not torch.isfinite(score).all():
        raise ValueError("score holds NaN or inf")
    if bins < 1 or not 0.0 < precision <= 1.0:
        raise ValueError(
            f"bins must be at least 1 and precision in (0, 1], got {bins} and {precision}"
        )
    score, success = score.double().cpu(), success.bool().cpu()
    count = len(score)
    mixed = bool(success.any()) and not bool(success.all())
    auroc = float(binary_auroc(-score, success.long())) if mixed else math.nan
    order = score.argsort(stable=True)
    ranked_score, ranked_success = score[order], success[order].double()
    reliability = [
        {
            "score_max": float(ranked_score[part[-1]]),
            "count": len(part),
            "success_rate": float(ranked_success[part].mean()),
        }
        for part in torch.arange(count).tensor_split(min(bins, count))
        if len(part)
    ]
    kept = torch.arange(1, count + 1, dtype=torch.float64)
    running = ranked_success.cumsum(0) / kept
    # cut after ties
    last_tie = torch.cat([ranked_score[1:] != ranked_score[:-1], torch.ones(1, dtype=torch.bool)])
    good = ((running >= precision) & last_tie).nonzero().flatten()
    threshold = None
    if len(good):
        cut = int(good[-1])
        threshold = {
            "score": float(ranked_score[cut]),
            "precision": float(running[cut]),
            "recall": float(ranked_success[: cut + 1].sum() / ranked_success.sum()),
            "accepted": (cut + 1) / count,
        }
    return {
        "auroc": auroc,
        "reliability": reliability,
        "threshold": threshold,
        "success_rate": float(ranked_success.mean()) if count else math.nan,
        "count": count,
    }
