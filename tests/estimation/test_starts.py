"""The start strategies (estimation/starts.py): each draws what its initial-estimate function draws
from a batch, seeded per (seed, instance, trajectory) when fixed; the observed start refuses
rotation modes that need the true pose."""

import numpy as np
import pytest
import torch

from estimation.initial_estimate import initial_estimate, observed_initial_estimate, sample_seed
from estimation.starts import ObservedStart, SyntheticStart
from tests.estimation.test_observed_initial_estimate import batch as observed_frames

LATENT = torch.tensor([0.5, -1.0, 2.0, 0.25], dtype=torch.float64)


def trajectories(size=3):
    generator = torch.Generator().manual_seed(4)
    rotation = torch.linalg.qr(torch.randn(size, 3, 3, generator=generator, dtype=torch.float64))[0]
    rotation = rotation * torch.linalg.det(rotation)[:, None, None]  # proper rotations
    return {
        "translation": torch.randn(size, 3, generator=generator, dtype=torch.float64),
        "rotation": rotation,
        "instance": torch.tensor([3, 8, 3]),
        "trajectory": torch.tensor([0, 0, 5]),
    }


def assert_same(first, second):
    for mine, theirs in zip(first.as_tuple(), second.as_tuple(), strict=True):
        torch.testing.assert_close(mine, theirs, rtol=0, atol=0)


@pytest.mark.parametrize("mode, max_deg", [(None, None), ("axis_angle", 30.0), ("yaw", None)])
def test_the_synthetic_start_draws_b4s_estimates_seeded_by_instance_and_trajectory(mode, max_deg):
    start, batch = SyntheticStart(0.2, (0.8, 1.1), "haar", 90.0, seed=7), trajectories()
    seeds = [sample_seed(7, i, t) for i, t in ((3, 0), (8, 0), (3, 5))]
    expected = initial_estimate(
        batch["translation"],
        LATENT,
        0.2,
        (0.8, 1.1),
        seeds,
        rotation=batch["rotation"],
        rotation_mode=mode or "haar",
        rotation_max_deg=90.0 if max_deg is None else max_deg,
        starts=2,
    )
    assert_same(start(batch, LATENT, True, 2, mode, max_deg), expected)
    assert start.description() == {"init_rotation": "haar", "init_rotation_max_deg": 90.0}


def test_the_synthetic_start_draws_from_the_global_generator_when_not_fixed():
    start, batch = SyntheticStart(), trajectories()
    torch.manual_seed(3)
    first = start(batch, LATENT, False)
    torch.manual_seed(3)
    assert_same(first, initial_estimate(batch["translation"], LATENT, rotation=batch["rotation"]))


def test_the_observed_start_is_the_first_frames_upright_estimate_with_the_categorys_diagonal():
    depth, mask, intrinsics, cam_to_world = observed_frames([0, 1])
    up = torch.tensor([[0.0, 0.0, 1.0], [0.3, -0.4, 2.0]], dtype=torch.float64)
    later = torch.zeros_like(depth)  # a second frame per object, which the start must not read
    batch = {
        "depth": torch.stack([depth, later], 1),
        "mask": torch.stack([mask, mask], 1),
        "intrinsics": torch.stack([intrinsics] * 2, 1),
        "cam_to_world": torch.stack([cam_to_world] * 2, 1),
        "up": up,
        "instance": torch.tensor([4, 9]),
    }
    start = ObservedStart(2.0, seed=5)
    expected = observed_initial_estimate(
        depth,
        mask,
        intrinsics,
        cam_to_world,
        up,
        torch.full((2,), 2.0, dtype=torch.float64),
        LATENT,
        [sample_seed(5, 4, 0), sample_seed(5, 9, 0)],
        3,
    )
    assert_same(start(batch, LATENT, True, 3), expected)
    assert_same(start(batch, LATENT, True, 3, "yaw"), expected)
    np.testing.assert_allclose(start(batch, LATENT, True).s.numpy(), 2.0)
    with pytest.raises(ValueError, match="upright with a random yaw; rotation_mode 'axis_angle'"):
        start(batch, LATENT, True, 1, "axis_angle", 0.0)
    assert start.description() == {"init_rotation": "yaw", "observed": True, "diagonal_metres": 2.0}
