"""The update rules of supplement B.1 (``networks.estimate.apply_update``) by hand and against the
pose's geometry."""

import math

import torch

from geometry.rotations import random_rotations
from geometry.transforms import sim3_matrix, transform_points
from networks.estimate import Estimate, Update, apply_update


def test_apply_update_by_hand():
    # R: 90 degrees about z. d_r = R[:, 0] = (0, 1, 0), d_g = R[:, 1] = (-1, 0, 0), R[:, 2] = (0, 0,
    # 1)
    estimate = Estimate(
        p=torch.tensor([[1.0, 2.0, 3.0]]),
        d_g=torch.tensor([[-1.0, 0.0, 0.0]]),
        d_r=torch.tensor([[0.0, 1.0, 0.0]]),
        s=torch.tensor([[2.0, 3.0, 4.0]]),
        z=torch.tensor([[0.5, 0.5]]),
    )
    update = Update(
        p=torch.tensor([[1.0, 1.0, 1.0]]),
        d_g=torch.tensor([[1.0, 0.0, 0.0]]),
        d_r=torch.tensor([[0.0, 0.0, 2.0]]),
        s=torch.tensor([[0.5, 1.0, 2.0]]),
        z=torch.tensor([[1.0, -1.0]]),
    )
    new = apply_update(estimate, update)
    # p + R (s * dp) = (1, 2, 3) + R (2, 3, 4) = (1, 2, 3) + (-3, 2, 4)
    torch.testing.assert_close(new.p, torch.tensor([[-2.0, 4.0, 7.0]]))
    # d_g + R (1, 0, 0) = (-1, 0, 0) + (0, 1, 0), normalised
    torch.testing.assert_close(new.d_g, torch.tensor([[-1.0, 1.0, 0.0]]) / math.sqrt(2.0))
    # d_r + R (0, 0, 2) = (0, 1, 0) + (0, 0, 2), normalised
    torch.testing.assert_close(new.d_r, torch.tensor([[0.0, 1.0, 2.0]]) / math.sqrt(5.0))
    torch.testing.assert_close(new.s, torch.tensor([[1.0, 3.0, 8.0]]))
    torch.testing.assert_close(new.z, torch.tensor([[1.5, -0.5]]))


def test_translation_update_moves_to_the_object_frame_point():
    """Delta p is an object-frame point: the new translation is where the old pose puts it in the
    world."""
    g = torch.Generator().manual_seed(0)
    estimate = Estimate.from_pose(
        random_rotations(4, generator=g),
        0.7 + 0.6 * torch.rand(4, 3, generator=g),
        torch.rand(4, 3, generator=g) - 0.5,
        torch.randn(4, 8, generator=g),
    )
    update = Update(
        p=torch.randn(4, 3),
        d_g=torch.zeros(4, 3),
        d_r=torch.zeros(4, 3),
        s=torch.ones(4, 3),
        z=torch.zeros(4, 8),
    )
    new = apply_update(estimate, update)
    pose = sim3_matrix(estimate.rotation(), estimate.s, estimate.p)
    torch.testing.assert_close(new.p, transform_points(pose, update.p[:, None])[:, 0])
    # zero axis updates keep the rotation; unit scale and zero latent updates change nothing
    torch.testing.assert_close(new.rotation(), estimate.rotation())
    torch.testing.assert_close(new.s, estimate.s)
    torch.testing.assert_close(new.z, estimate.z)
