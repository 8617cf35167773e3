"""PerIteration against a naive per-index mean, nested, and reset."""

import pytest
import torch
from torchmetrics import MeanMetric

from metrics.per_iteration import PerIteration
from metrics.translation import TranslationError


def test_each_index_is_its_own_metric():
    generator = torch.Generator().manual_seed(0)
    metric = PerIteration(TranslationError, 4)
    seen = {t: [] for t in range(4)}
    for _ in range(5):
        for t in (0, 1, 3):
            preds, target = (
                torch.randn(6, 3, generator=generator),
                torch.randn(6, 3, generator=generator),
            )
            metric.update(t, preds, target)
            seen[t].append((preds - target).pow(2).mean(-1))
    values = metric.compute()
    for t in (0, 1, 3):
        torch.testing.assert_close(values[t], torch.cat(seen[t]).mean())
    assert torch.isnan(values[2])  # never updated
    assert metric.update_called and len(metric) == 4
    metric.reset()
    assert not metric.update_called and not metric[0].update_called


def test_nested_tables_and_bad_indices():
    table = PerIteration(lambda: PerIteration(MeanMetric, 2), 3)
    table.update(0, 1, torch.tensor([1.0, 3.0]))
    table.update(2, 0, torch.tensor([5.0]))
    values = table.compute()
    assert values.shape == (3, 2)
    assert values[0, 1] == 2.0 and values[2, 0] == 5.0
    assert torch.isnan(values[1]).all() and torch.isnan(values[0, 0])
    with pytest.raises(IndexError, match="index 3 out of range for 3"):
        table.update(3, 0, torch.tensor([1.0]))
    with pytest.raises(ValueError, match="count >= 1"):
        PerIteration(MeanMetric, 0)
