"""score_calibration against naive references: the AUROC as the fraction of (success, failure) pairs
ordered right (ties count half), the reliability groups by hand, and the threshold by trying every
cut."""

import math

import numpy as np
import pytest
import torch

from metrics.functional.score_calibration import score_calibration


def pair_auroc(score: np.ndarray, success: np.ndarray) -> float:
    good, bad = score[success], score[~success]
    return float(np.mean([(g < b) + 0.5 * (g == b) for g in good for b in bad]))


def brute_threshold(score: np.ndarray, success: np.ndarray, precision: float):
    best = None
    for tau in np.unique(score):
        accepted = score <= tau
        if success[accepted].mean() >= precision:
            best = tau
    return best


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_auroc_and_threshold_match_naive_references(seed):
    rng = np.random.default_rng(seed)
    score = np.round(rng.random(60), 1)  # ties on purpose
    success = rng.random(60) < 1.2 - score  # lower scores succeed more often
    result = score_calibration(torch.as_tensor(score), torch.as_tensor(success), precision=0.8)
    # torchmetrics: float32
    assert result["auroc"] == pytest.approx(pair_auroc(score, success), abs=1e-6)
    tau = brute_threshold(score, success, 0.8)
    assert result["threshold"]["score"] == pytest.approx(tau)
    accepted = score <= tau
    assert result["threshold"]["precision"] == pytest.approx(success[accepted].mean())
    assert result["threshold"]["recall"] == pytest.approx(success[accepted].sum() / success.sum())
    assert result["threshold"]["accepted"] == pytest.approx(accepted.mean())
    assert result["count"] == 60 and result["success_rate"] == pytest.approx(success.mean())


def test_reliability_groups_are_score_deciles_by_hand():
    score = torch.tensor([0.9, 0.1, 0.5, 0.3, 0.7, 0.2, 0.8, 0.4, 0.6, 0.0, 1.0])
    success = score < 0.45
    rows = score_calibration(score, success, bins=4)["reliability"]
    # sorted: 0.0 0.1 0.2 | 0.3 0.4 0.5 | 0.6 0.7 0.8 | 0.9 1.0 (tensor_split: the first groups get
    # the extra)
    assert [r["count"] for r in rows] == [3, 3, 3, 2]
    assert [r["score_max"] for r in rows] == pytest.approx([0.2, 0.5, 0.8, 1.0])
    assert [r["success_rate"] for r in rows] == pytest.approx([1.0, 2 / 3, 0.0, 0.0])
    assert score_calibration(score, success)["auroc"] == 1.0


def test_undefined_cases_and_bad_input():
    all_good = score_calibration(torch.tensor([0.1, 0.2]), torch.tensor([True, True]))
    assert math.isnan(all_good["auroc"]) and all_good["threshold"]["score"] == pytest.approx(0.2)
    assert (
        score_calibration(torch.tensor([0.1, 0.2]), torch.tensor([False, True]))["threshold"]
        is None
    )
    with pytest.raises(ValueError, match="NaN or inf"):
        score_calibration(torch.tensor([math.nan]), torch.tensor([True]))
    with pytest.raises(ValueError, match=r"\(N,\) alike"):
        score_calibration(torch.zeros(3), torch.zeros(2, dtype=torch.bool))
