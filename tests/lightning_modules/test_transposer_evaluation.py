"""TransPoserEvaluation's test summary: per-iteration means in the paper's units; dropped shape errors counted."""

import math

import pytest
import torch

from lightning_modules.transposer_evaluation import TransPoserEvaluation
from networks.estimate import Estimate


def test_shape_errors_without_a_surface_are_counted_not_hidden():
    evaluation = TransPoserEvaluation(iterations=2, views_every=2)
    batch = {"translation": torch.zeros(3, 3), "rotation": torch.eye(3).expand(3, 3, 3), "symmetry": torch.zeros(3)}
    estimates = [Estimate.from_pose(torch.eye(3).expand(3, 3, 3), torch.ones(3, 3), torch.full((3, 3), 0.1 * t),
                                    torch.zeros(3, 4)) for t in range(3)]
    shape_errors = [torch.tensor([1e-3, math.nan, 3e-3]), torch.tensor([math.nan, math.nan, 2e-3]),
                    torch.tensor([1e-3, 1e-3, 1e-3])]
    target = {"has_latent": torch.zeros(3, dtype=torch.bool), "latent": torch.zeros(3, 4)}
    evaluation.update_test(estimates, shape_errors, batch, target, floor=None)
    summary = evaluation.test_summary()
    assert summary["S_missing_per_iteration"] == [1, 2, 0]
    assert summary["per_iteration"]["S"] == pytest.approx([2.0, 2.0, 1.0])  # x1e-3, over the finite ones
    assert summary["per_iteration"]["T"] == pytest.approx([0.0, 1.0, 4.0])  # (0.1 t)^2 / 1e-2
    assert "S_true_latent" not in summary
    assert not evaluation.test_shape_missing.update_called  # reset for the next test epoch
