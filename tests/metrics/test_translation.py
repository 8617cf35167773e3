"""TranslationError / translation_error against numpy."""

import numpy as np
import pytest
import torch

from metrics import TranslationError
from metrics.functional import translation_error


def _data(n: int = 11, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    generator = torch.Generator().manual_seed(seed)
    return torch.randn(n, 3, generator=generator), torch.randn(n, 3, generator=generator)


def test_mse_is_mean_over_components_and_samples():
    preds, target = _data()
    expected = np.mean((preds.numpy() - target.numpy()) ** 2)
    assert translation_error(preds, target).item() == pytest.approx(expected, rel=1e-6)
    # the paper's loss L_p is torch's mse_loss with its default reduction: the same number
    assert translation_error(preds, target).item() == pytest.approx(
        torch.nn.functional.mse_loss(preds, target).item()
    )


def test_per_sample_values_and_median():
    preds, target = _data()
    squared = (preds.numpy() - target.numpy()) ** 2
    np.testing.assert_allclose(
        translation_error(preds, target, reduction="none").numpy(), squared.mean(1), rtol=1e-6
    )
    distance = np.linalg.norm(preds.numpy() - target.numpy(), axis=1)
    euclidean = translation_error(preds, target, kind="euclidean", reduction="none")
    np.testing.assert_allclose(euclidean.numpy(), distance, rtol=1e-6)
    median = translation_error(preds, target, kind="euclidean", reduction="median")
    assert median.item() == pytest.approx(np.median(distance), rel=1e-6)
    even = translation_error(preds[:4], target[:4], kind="euclidean", reduction="median")
    assert even.item() == pytest.approx(np.median(distance[:4]), rel=1e-6)  # interpolated, as numpy


@pytest.mark.parametrize("kind", ["mse", "euclidean"])
@pytest.mark.parametrize("reduction", ["mean", "median", "none"])
def test_metric_batches_equal_one_shot(kind, reduction):
    preds, target = _data(13, 1)
    metric = TranslationError(kind=kind, reduction=reduction)
    for chunk_preds, chunk_target in zip(preds.split(5), target.split(5), strict=True):
        metric.update(chunk_preds, chunk_target)
    torch.testing.assert_close(metric.compute(), translation_error(preds, target, kind, reduction))


def test_bad_input_is_named():
    preds, target = _data(3)
    preds[2, 1] = torch.nan
    with pytest.raises(
        ValueError, match=r"preds translation contains NaN or inf \(batch indices \[2\]\)"
    ):
        translation_error(preds, target)
    with pytest.raises(
        ValueError, match=r"translation: preds and target must both have shape \(B, 3\)"
    ):
        translation_error(target[:, :2], target[:, :2])
    with pytest.raises(ValueError, match="kind must be one of"):
        TranslationError(kind="mae")
