"""The update heads' gradient-informed latent step: off by default, η · direction at initialisation,
a learned and bounded step length, checked inputs."""

import math

import pytest
import torch

from networks.baseline_ma import BaselineMA, BaselineMAConfig
from networks.estimate import Estimate
from networks.update_heads import UpdateHeads


def estimate(batch=3, latent_dim=5):
    return Estimate(
        p=torch.randn(batch, 3),
        d_g=torch.randn(batch, 3),
        d_r=torch.randn(batch, 3),
        s=torch.rand(batch, 3) + 0.5,
        z=torch.randn(batch, latent_dim),
    )


def test_without_a_step_there_is_no_gate_and_the_direction_is_ignored():
    heads = UpdateHeads(6, 5, hidden=8)
    assert heads.latent_step_gate is None and not any(
        "gate" in name for name, _ in heads.named_parameters()
    )
    features, current = torch.randn(3, 6), estimate()
    torch.testing.assert_close(
        heads(features, current, torch.randn(3, 5)).z, heads(features, current).z
    )


def test_the_initial_step_is_eta_times_the_direction_and_its_length_is_learned():
    torch.manual_seed(0)
    heads = UpdateHeads(6, 5, hidden=8, latent_step=0.2)
    features, current, direction = torch.randn(3, 6), estimate(), torch.randn(3, 5)
    update = heads(features, current, direction)
    torch.testing.assert_close(update.z, 0.2 * direction)  # the Δz head's last layer starts at 0
    (update.z * direction).sum().backward()
    assert (
        heads.latent_step_gate.weight.grad.abs().sum() > 0
        and heads.latent_step_gate.bias.grad.abs() > 0
    )
    with torch.no_grad():
        heads.latent_step_gate.bias.fill_(100.0)  # the step length is bounded
    torch.testing.assert_close(
        heads(features, current, direction).z, 0.2 * math.exp(3.0) * direction
    )


def test_a_step_needs_a_direction_of_the_latent_size():
    heads = UpdateHeads(6, 5, hidden=8, latent_step=0.1)
    with pytest.raises(ValueError, match="needs the latent_direction"):
        heads(torch.randn(3, 6), estimate())
    with pytest.raises(ValueError, match=r"\(B, Z\) = \(3, 5\), got \(3, 4\)"):
        heads(torch.randn(3, 6), estimate(), torch.randn(3, 4))
    with pytest.raises(ValueError, match="latent_step must be >= 0"):
        UpdateHeads(6, 5, latent_step=-1.0)


def test_the_baseline_averages_its_per_view_steps():
    torch.manual_seed(0)
    network = BaselineMA(
        BaselineMAConfig(latent_dim=5, backbone_width=8, head_hidden=8, latent_gradient_step=0.3)
    )
    images = [torch.randn(2, 3, 4, 16, 16) for _ in range(3)]
    mask = torch.tensor([[True, True, False], [True, False, False]])
    direction = torch.randn(2, 5)
    update = network.eval()(*images, None, mask, estimate(2), latent_direction=direction).update
    torch.testing.assert_close(update.z, 0.3 * direction)
