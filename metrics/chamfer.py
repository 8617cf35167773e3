"""``ChamferDistance``: scale-normalised bidirectional Chamfer distance (and F-score) as a
``Metric``."""

from __future__ import annotations

from typing import Any

import torch

from metrics._per_sample import PerSampleMetric
from metrics.functional._common import Reduction, check_choice
from metrics.functional.chamfer import (
    DEFAULT_CHUNK_SIZE,
    SEARCHES,
    PointsInput,
    Search,
    bidirectional_distances,
    chamfer_from_distances,
    f_score_from_distances,
)


class ChamferDistance(PerSampleMetric):
    """Bidirectional Chamfer distance normalised by object scale; optionally the F-score too.

    The paper's shape metric (reported ×10⁻³): by default the sum over both directions of the mean
    squared nearest-neighbour distance, after dividing both clouds by the ground-truth cloud's
    bounding-box diagonal. The exact definitions are in :mod:`metrics.functional.chamfer`, and so is
    the exact nearest-neighbour search: a float64 k-d tree for CPU tensors (memory O(N + M)), blocks
    of at most ``chunk_size`` × ``chunk_size`` float64 distances on other devices.

    Args:
        squared: squared distances (default, DeepSDF's and the paper's) or plain distances.
        normalize: divide by the ground truth's bbox diagonal (or by ``scale`` given to ``update``).
        f_score_threshold: also compute the F-score at this distance (normalised units).
        chunk_size: block size of the ``"blocks"`` search (bounded by the cloud sizes).
        search: ``"auto"`` (k-d tree on the CPU, blocks elsewhere), ``"kdtree"`` or ``"blocks"``.
        reduction: ``"mean"`` (default), ``"median"`` or ``"none"`` (per-sample values, (N,)).

    Update:
        ``preds``, ``target``: B clouds each, lists of (N_i, 3) tensors or padded (B, N, 3) tensors
        with ``preds_lengths`` / ``target_lengths`` (B,); ``scale``: optional (B,) per-sample
        divisor.

    Compute:
        The Chamfer distance; with ``f_score_threshold`` a dict ``{"chamfer": ..., "f_score":
        ...}``.

    Example:
        >>> metric = ChamferDistance(normalize=False, f_score_threshold=0.5)
        >>> metric.update([torch.zeros(1, 3)], [torch.tensor([[0.0, 0.0, 1.0]])])
        >>> metric.update([torch.zeros(2, 3)], [torch.zeros(3, 3)])
        >>> {name: float(value) for name, value in metric.compute().items()}
        {'chamfer': 1.0, 'f_score': 0.5}
    """

    chamfer_sum: torch.Tensor
    chamfer_values: list[torch.Tensor]
    f_score_sum: torch.Tensor
    f_score_values: list[torch.Tensor]

    def __init__(
        self,
        squared: bool = True,
        normalize: bool = True,
        f_score_threshold: float | None = None,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        reduction: Reduction = "mean",
        search: Search = "auto",
        **kwargs: Any,
    ):
        check_choice(search, SEARCHES, "search")
        if chunk_size < 1:
            raise ValueError(f"chunk_size must be positive, got {chunk_size}")
        quantities = (
            {"chamfer": ()} if f_score_threshold is None else {"chamfer": (), "f_score": ()}
        )
        super().__init__(quantities, reduction, **kwargs)
        self.squared = squared
        self.normalize = normalize
        self.f_score_threshold = f_score_threshold
        self.chunk_size = chunk_size
        self.search = search

    def update(
        self,
        preds: PointsInput,
        target: PointsInput,
        preds_lengths: torch.Tensor | None = None,
        target_lengths: torch.Tensor | None = None,
        scale: torch.Tensor | None = None,
    ) -> None:
        """Add a batch of cloud pairs (shapes in the class docstring)."""
        pairs = bidirectional_distances(
            preds,
            target,
            preds_lengths=preds_lengths,
            target_lengths=target_lengths,
            scale=scale,
            normalize=self.normalize,
            chunk_size=self.chunk_size,
            search=self.search,
        )
        values = {
            "chamfer": torch.stack([chamfer_from_distances(pair, self.squared) for pair in pairs])
        }
        if self.f_score_threshold is not None:
            values["f_score"] = torch.stack(
                [f_score_from_distances(pair, self.f_score_threshold) for pair in pairs]
            )
        self._accumulate(**values)

    def compute(self) -> torch.Tensor | dict[str, torch.Tensor]:
        """The reduced Chamfer distance, or ``{"chamfer", "f_score"}`` when an F-score threshold is
        set."""
        if self.f_score_threshold is None:
            return self._reduced("chamfer")
        return {"chamfer": self._reduced("chamfer"), "f_score": self._reduced("f_score")}
