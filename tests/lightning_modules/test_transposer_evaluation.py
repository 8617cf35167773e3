"""TransPoserEvaluation's test summary: per-iteration means in the paper's units; dropped shape
errors counted."""

import math

import pytest
import torch

from lightning_modules.transposer_evaluation import LatentSteps, TransPoserEvaluation
from networks.estimate import Estimate


def test_shape_errors_without_a_surface_are_counted_not_hidden():
    evaluation = TransPoserEvaluation(iterations=2, views_every=2)
    batch = {
        "translation": torch.zeros(3, 3),
        "rotation": torch.eye(3).expand(3, 3, 3),
        "symmetry": torch.zeros(3),
    }
    estimates = [
        Estimate.from_pose(
            torch.eye(3).expand(3, 3, 3),
            torch.ones(3, 3),
            torch.full((3, 3), 0.1 * t),
            torch.zeros(3, 4),
        )
        for t in range(3)
    ]
    shape_errors = [
        torch.tensor([1e-3, math.nan, 3e-3]),
        torch.tensor([math.nan, math.nan, 2e-3]),
        torch.tensor([1e-3, 1e-3, 1e-3]),
    ]
    target = {"has_latent": torch.zeros(3, dtype=torch.bool), "latent": torch.zeros(3, 4)}
    evaluation.update_test(estimates, shape_errors, batch, target, floor=None)
    summary = evaluation.test_summary()
    assert summary["S_missing_per_iteration"] == [1, 2, 0]
    # x1e-3, over the finite ones
    assert summary["per_iteration"]["S"] == pytest.approx([2.0, 2.0, 1.0])
    assert summary["per_iteration"]["T"] == pytest.approx([0.0, 1.0, 4.0])  # (0.1 t)^2 / 1e-2
    assert "S_true_latent" not in summary
    assert not evaluation.test_shape_missing.update_called  # reset for the next test epoch


def test_latent_steps_measure_length_and_direction_towards_the_truth():
    pose = dict(
        rotation=torch.eye(3).expand(2, 3, 3), scale=torch.ones(2, 3), translation=torch.zeros(2, 3)
    )
    truth = torch.tensor([[1.0, 0.0], [0.0, 2.0]])
    path = [
        torch.zeros(2, 2),
        torch.tensor([[0.5, 0.0], [0.0, -1.0]]),
        torch.tensor([[0.5, 0.0], [0.0, -1.0]]),
    ]
    estimates = [
        Estimate.from_pose(pose["rotation"], pose["scale"], pose["translation"], z) for z in path
    ]
    steps = LatentSteps(iterations=2)
    steps.update(estimates, truth, torch.tensor([True, True]))
    summary = steps.summary()
    # step 1: lengths 0.5 and 1, cosines +1 (towards) and -1 (away); step 2 does not move
    assert summary["latent_step_norm_per_iteration"] == pytest.approx([0.75, 0.0])
    assert summary["latent_step_cosine_per_iteration"][0] == pytest.approx(0.0)
    assert math.isnan(summary["latent_step_cosine_per_iteration"][1])  # no step: no direction
    steps.update(estimates, truth, torch.tensor([True, False]))
    assert steps.summary()["latent_step_cosine_per_iteration"][0] == pytest.approx(1.0)
