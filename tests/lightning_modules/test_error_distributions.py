"""ErrorDistributions against numpy on hand-made estimates: the medians of T, R, S per iteration and
the success rates at their thresholds (an error exactly at a threshold counts as a success)."""

import math

import numpy as np
import pytest
import torch

from geometry.rotations import rotation_about_y
from lightning_modules.error_distributions import SUCCESS_THRESHOLDS, ErrorDistributions
from networks.estimate import Estimate

ANGLES_DEG = [
    [0.0, 4.0, 5.0, 20.0, 100.0],
    [1.0, 1.0, 14.0, 31.0, 29.0],
]  # per iteration, 5 trajectories
OFFSETS_M = [[0.0, 0.01, 0.02, 0.049, 0.3], [0.5, 0.03, 0.0, 0.05, 0.051]]


def estimates_for(truth_rotation, truth_translation):
    out = []
    for angles, offsets in zip(ANGLES_DEG, OFFSETS_M, strict=True):
        turn = rotation_about_y(torch.tensor(np.radians(angles), dtype=torch.float64))
        p = truth_translation + torch.tensor(offsets, dtype=torch.float64)[:, None] * torch.tensor(
            [0.6, 0.0, 0.8], dtype=torch.float64
        )
        out.append(
            Estimate.from_pose(
                turn @ truth_rotation,
                torch.ones(5, 3, dtype=torch.float64),
                p,
                torch.zeros(5, 2, dtype=torch.float64),
            )
        )
    return out


def test_medians_and_success_rates_match_numpy():
    truth_rotation = torch.eye(3, dtype=torch.float64).expand(5, 3, 3)
    truth_translation = torch.randn(
        5, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64
    )
    batch = {"rotation": truth_rotation, "translation": truth_translation}
    distributions = ErrorDistributions(2, with_shape=True)
    shapes = [
        torch.tensor([1e-3, 2e-3, math.nan, 8e-3, 4e-3]),
        torch.tensor([5e-3, 1e-3, 1e-3, 2e-3, 9e-3]),
    ]
    # two batches: the first 2 trajectories, then the other 3
    for rows in (slice(0, 2), slice(2, 5)):
        part = {k: v[rows] for k, v in batch.items()}
        estimates = [
            Estimate.from_pose(e.rotation()[rows], e.s[rows], e.p[rows], e.z[rows])
            for e in estimates_for(truth_rotation, truth_translation)
        ]
        distributions.update(
            estimates, part, ["__SYM_NONE"] * len(part["rotation"]), [s[rows] for s in shapes]
        )
    summary = distributions.summary()
    angles, offsets = np.radians(ANGLES_DEG), np.array(OFFSETS_M)
    np.testing.assert_allclose(
        summary["median_per_iteration"]["R"], np.median(angles, axis=1) / 0.1, rtol=1e-5
    )
    np.testing.assert_allclose(
        summary["median_per_iteration"]["T"], np.median(offsets**2 / 3, axis=1) / 1e-2, rtol=1e-4
    )
    np.testing.assert_allclose(
        summary["median_per_iteration"]["S"],
        [np.nanmedian(s.numpy()) / 1e-3 for s in shapes],
        rtol=1e-5,
    )
    for name, (quantity, threshold) in SUCCESS_THRESHOLDS.items():
        values = angles if quantity == "R" else offsets
        expected = (values <= threshold + 1e-9).mean(axis=1)
        np.testing.assert_allclose(summary["success_per_iteration"][name], expected, err_msg=name)
    assert summary["success_per_iteration"]["R_within_5deg"] == [0.6, 0.4]  # 5.0° exactly counts
    assert ErrorDistributions(2).summary()["median_per_iteration"]["R"] == pytest.approx(
        [math.nan] * 2, nan_ok=True
    )


def pair_auroc(score, success):
    """The fraction of (success, failure) pairs whose success scores lower (ties count half)."""
    pairs = [
        (s, f)
        for s, ok in zip(score, success, strict=True)
        if ok
        for f, bad in zip(score, success, strict=True)
        if not bad
    ]
    return sum(1.0 if s < f else 0.5 if s == f else 0.0 for s, f in pairs) / len(pairs)


def test_the_score_aurocs_rank_the_final_estimates_for_both_successes():
    truth_rotation = torch.eye(3, dtype=torch.float64).expand(5, 3, 3)
    truth_translation = torch.zeros(5, 3, dtype=torch.float64)
    distributions = ErrorDistributions(2)
    score = [0.3, 0.1, 0.5, 0.45, 0.2]
    distributions.update(
        estimates_for(truth_rotation, truth_translation),
        {"rotation": truth_rotation, "translation": truth_translation},
        ["__SYM_NONE"] * 5,
        score=torch.tensor(score),
    )
    summary = distributions.summary()
    angles, offsets = ANGLES_DEG[-1], OFFSETS_M[-1]
    # [F, T, T, F, F]
    usable = [a <= 15 and t <= 0.05 for a, t in zip(angles, offsets, strict=True)]
    coarse = [a <= 30 for a in angles]  # [T, T, T, F, T]
    assert summary["score_auroc"] == pytest.approx(pair_auroc(score, usable)) == pytest.approx(0.5)
    assert (
        summary["score_auroc_coarse"]
        == pytest.approx(pair_auroc(score, coarse))
        == pytest.approx(0.75)
    )
