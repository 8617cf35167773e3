"""Base class of the error metrics: accumulate per-sample values, reduce them by mean or median."""

from __future__ import annotations

from typing import Any

import torch
from torchmetrics import Metric
from torchmetrics.utilities import dim_zero_cat

from metrics.functional._common import REDUCTIONS, Reduction, check_choice, reduce_values


class PerSampleMetric(Metric):
    """Accumulates the per-sample values of the quantities named in ``quantities``.

    For each quantity ``q`` of per-sample shape ``shape`` (``()`` or e.g. ``(3,)``), the states are
    ``q_sum`` (``shape``, sum-reduced across processes) and, unless ``reduction="mean"``,
    ``q_values`` (a list of (B, *shape) tensors, concatenated across processes); ``count`` (scalar,
    sum-reduced) is the number of samples. Values are stored in the states' dtype (float32 unless
    ``set_dtype`` changes it), so the result's dtype does not depend on the reduction. ``compute``
    gives the mean (``q_sum / count``), the median, or all values of every process (``"none"``, in
    process-rank order).
    """

    full_state_update = False
    is_differentiable = False
    higher_is_better = False
    plot_lower_bound = 0.0

    count: torch.Tensor

    def __init__(
        self, quantities: dict[str, tuple[int, ...]], reduction: Reduction = "mean", **kwargs: Any
    ):
        super().__init__(**kwargs)
        check_choice(reduction, REDUCTIONS, "reduction")
        self.reduction = reduction
        self.add_state("count", torch.tensor(0), dist_reduce_fx="sum")
        for name, shape in quantities.items():
            self.add_state(f"{name}_sum", torch.zeros(shape), dist_reduce_fx="sum")
            if reduction != "mean":
                self.add_state(f"{name}_values", [], dist_reduce_fx="cat")

    def _accumulate(self, **values: torch.Tensor) -> None:
        """Add one batch: ``values[q]`` is (B, *shape) for every quantity ``q``."""
        for name, batch in values.items():
            total = getattr(self, f"{name}_sum")
            batch = batch.detach().to(total)
            setattr(self, f"{name}_sum", total + batch.sum(0))
            if self.reduction != "mean":
                getattr(self, f"{name}_values").append(batch)
        self.count += len(next(iter(values.values())))

    def _reduced(self, name: str) -> torch.Tensor:
        """The reduced value of quantity ``name`` over everything accumulated (all processes)."""
        if self.reduction == "mean":
            return getattr(self, f"{name}_sum") / self.count
        return reduce_values(dim_zero_cat(getattr(self, f"{name}_values")), self.reduction)
