"""ScaleError / scale_error against numpy."""

import numpy as np
import pytest
import torch

from metrics import ScaleError
from metrics.functional import scale_error


def _data(n: int = 10, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    generator = torch.Generator().manual_seed(seed)
    return 0.5 + torch.rand(n, 3, generator=generator), 0.5 + torch.rand(n, 3, generator=generator)


def test_scan2cad_error_is_percent_of_mean_ratio():
    preds, target = _data()
    ratio = preds.numpy() / target.numpy()
    expected = 100 * np.abs(ratio.mean(1) - 1)
    np.testing.assert_allclose(
        scale_error(preds, target, reduction="none").numpy(), expected, rtol=1e-5
    )
    # opposite errors on two axes cancel in the benchmark's definition
    assert scale_error(torch.tensor([[1.3, 1.0, 0.7]]), torch.ones(1, 3)).item() == pytest.approx(
        0.0, abs=1e-5
    )


def test_ratio_error_is_per_axis():
    preds, target = _data()
    expected = np.abs(preds.numpy() / target.numpy() - 1)
    np.testing.assert_allclose(
        scale_error(preds, target, "ratio", "none").numpy(), expected, rtol=1e-5
    )
    np.testing.assert_allclose(
        scale_error(preds, target, "ratio").numpy(), expected.mean(0), rtol=1e-5
    )
    np.testing.assert_allclose(
        scale_error(preds, target, "ratio", "median").numpy(), np.median(expected, 0), rtol=1e-5
    )


@pytest.mark.parametrize("kind", ["scan2cad", "ratio"])
@pytest.mark.parametrize("reduction", ["mean", "median", "none"])
def test_metric_batches_equal_one_shot(kind, reduction):
    preds, target = _data(9, 1)
    metric = ScaleError(kind=kind, reduction=reduction)
    for chunk_preds, chunk_target in zip(preds.split(4), target.split(4), strict=True):
        metric.update(chunk_preds, chunk_target)
    torch.testing.assert_close(metric.compute(), scale_error(preds, target, kind, reduction))


def test_bad_input_is_named():
    preds, target = _data(3)
    with pytest.raises(ValueError, match=r"target scale must be positive \(batch indices \[1\]\)"):
        scale_error(preds, torch.tensor([[1.0, 1, 1], [1, 0, 1], [1, 1, 1]]))
    preds[0, 0] = torch.inf
    with pytest.raises(
        ValueError, match=r"preds scale contains NaN or inf \(batch indices \[0\]\)"
    ):
        scale_error(preds, target)
    with pytest.raises(ValueError, match="kind must be one of"):
        ScaleError(kind="log")
