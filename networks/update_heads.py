"""The five MLP heads that turn a pooled feature and the current estimate into an :class:`Update`."""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F

from networks.estimate import PARAMETER_DIMS, Estimate, Update


class UpdateHeads(nn.Module):
    """Five 2-layer MLPs (hidden ``hidden``, leaky ReLU) predicting ``Δp, Δd_g, Δd_r, Δs, Δz``.

    Each head sees the pooled feature concatenated with the matching current parameter (as in the authors'
    public code, docs/paper_map.md: a 256+3 input for Δp): ``p``, ``d_g``, ``d_r``, ``s`` (3 each) or ``z``
    (Z). ``Δs`` goes through Softplus (positive, multiplicative).
    Initialisation: Xavier-uniform weights and zero biases, then every head's
    last layer zeroed, with the ``Δs`` head's last bias at ``log(e − 1)`` (Softplus⁻¹(1)): an untrained
    network returns the identity update (Δp = Δd = Δz = 0, Δs = 1), so training starts from "keep the
    initial estimate" instead of random steps (with Xavier last layers the untrained steps moved the
    translation by ~0.7 and grew the errors tenfold within one iteration on the tiny config). The zeroed
    layers still get gradients from the first step on (their inputs are non-zero).

    Args:
        in_dim: the pooled feature's size. latent_dim: Z. hidden: 256. negative_slope: 0.01.
    """

    def __init__(self, in_dim: int, latent_dim: int, hidden: int = 256, negative_slope: float = 0.01):
        super().__init__()
        dims = {**PARAMETER_DIMS, "z": latent_dim}
        self.mlps = nn.ModuleDict({
            name: nn.Sequential(nn.Linear(in_dim + size, hidden), nn.LeakyReLU(negative_slope),
                                nn.Linear(hidden, size))
            for name, size in dims.items()
        })
        self.reset_parameters()

    def reset_parameters(self) -> None:
        for module in self.mlps.modules():
            if isinstance(module, nn.Linear):
                nn.init.xavier_uniform_(module.weight)
                nn.init.zeros_(module.bias)
        for head in self.mlps.values():
            nn.init.zeros_(head[-1].weight)
        nn.init.constant_(self.mlps["s"][-1].bias, math.log(math.e - 1.0))

    def forward(self, features: torch.Tensor, estimate: Estimate) -> Update:
        """features (B, *, in_dim), the estimate's (B, ·) parameters broadcast over ``*`` → (B, *, ·) updates."""
        outputs = {}
        for name, parameter in zip(("p", "d_g", "d_r", "s", "z"), estimate.as_tuple(), strict=True):
            parameter = parameter.reshape(parameter.shape[0], *[1] * (features.dim() - 2), parameter.shape[-1])
            parameter = parameter.expand(*features.shape[:-1], parameter.shape[-1]).to(features.dtype)
            outputs[name] = self.mlps[name](torch.cat([features, parameter], dim=-1))
        outputs["s"] = F.softplus(outputs["s"])
        return Update(**outputs)
