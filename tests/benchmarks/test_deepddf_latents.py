"""The latent read-out of benchmarks/deepddf_latents.py: informative features score near 1, noise
near 0."""

import numpy as np
import pytest
import torch

from benchmarks.deepddf_latents import cross_validated_r2, displacement, parameter_table


def test_read_out_separates_informative_latents_from_noise():
    rng = np.random.default_rng(1)
    target = rng.uniform(0.4, 0.6, 120)
    mixing = rng.standard_normal((3, 16))
    carrying = np.stack([target, rng.standard_normal(120), rng.standard_normal(120)], 1) @ mixing
    assert cross_validated_r2(carrying, target, components=3) > 0.99
    assert cross_validated_r2(rng.standard_normal((120, 16)), target) < 0.1


def test_parameter_table_keeps_shared_numbers_and_indicators():
    params = [
        {"width": 0.5, "legs": "pedestal", "arms": "none", "spokes": 5},
        {"width": 0.6, "legs": "straight", "arms": "armrests"},
        {"width": 0.7, "legs": "splayed", "arms": "none"},
    ]
    table = parameter_table(params)
    assert sorted(table) == [
        "arms=armrests",
        "legs=pedestal",
        "legs=splayed",
        "legs=straight",
        "width",
    ]
    np.testing.assert_array_equal(table["legs=splayed"], [0, 0, 1])


def test_displacement_against_the_initial_codes():
    initial = torch.tensor([[3.0, 4.0], [0.0, 1.0]])
    moved = initial + torch.tensor([[0.0, 1.0], [1.0, 0.0]])
    result = displacement(moved, initial)
    assert result["mean_displacement"] == pytest.approx(1.0) and result[
        "mean_initial_norm"
    ] == pytest.approx(3.0)
    assert displacement(moved, None) == {"recorded": False}
