"""``PerIteration``: one copy of a metric per iteration of an iterative estimator (or per any
index).

TransPoser reports every error after each iteration t = 0 … T (0 = the initial estimate); this
wrapper keeps the T + 1 metrics in one ``ModuleList`` (so Lightning moves them with the module and
each syncs its own states across processes) instead of string-keyed dictionaries.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from torch import nn
from torchmetrics import Metric
from torchmetrics.wrappers.abstract import WrapperMetric


class PerIteration(WrapperMetric):
    """``count`` independent metrics built by ``factory``; ``update(t, ...)`` feeds the t-th.

    Nesting works: ``PerIteration(lambda: PerIteration(MeanMetric, K), T)`` is a (T, K) table
    updated with ``update(t, k, values)``.

    Args:
        factory: builds one metric (a ``Metric`` class or a function of no arguments).
        count: how many.

    Example:
        >>> from torchmetrics import MeanMetric
        >>> errors = PerIteration(MeanMetric, 3)
        >>> errors.update(0, torch.tensor([1.0, 3.0]))
        >>> errors.update(2, torch.tensor([4.0]))
        >>> errors.compute()
        tensor([2., nan, 4.])
    """

    def __init__(self, factory: Callable[[], Metric], count: int, **kwargs: Any):
        super().__init__(**kwargs)
        if count < 1:
            raise ValueError(f"PerIteration needs count >= 1, got {count}")
        self.metrics = nn.ModuleList(factory() for _ in range(count))

    def __len__(self) -> int:
        return len(self.metrics)

    def __getitem__(self, index: int) -> Metric:
        return self.metrics[index]

    @property
    def update_called(self) -> bool:
        """Whether any of the metrics was updated."""
        return any(metric.update_called for metric in self.metrics)

    def update(self, index: int, *args: Any, **kwargs: Any) -> None:
        """Update metric ``index`` with the remaining arguments."""
        if not 0 <= index < len(self.metrics):
            raise IndexError(
                f"PerIteration: index {index} out of range for {len(self.metrics)} metrics"
            )
        self.metrics[index].update(*args, **kwargs)

    def compute(self) -> torch.Tensor:
        """The metrics' values stacked, (count, ...); NaN for a metric that was never updated."""
        values = []
        for metric in self.metrics:
            if metric.update_called:
                values.append(torch.as_tensor(metric.compute(), dtype=torch.float32))
            else:
                values.append(None)
        shape = next((v.shape for v in values if v is not None), torch.Size())
        return torch.stack([torch.full(shape, torch.nan) if v is None else v.cpu() for v in values])

    def reset(self) -> None:
        for metric in self.metrics:
            metric.reset()
        super().reset()
