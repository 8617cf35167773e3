"""The five MLP heads that turn a pooled feature and the current estimate into an
:class:`Update`."""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F

from networks.estimate import PARAMETER_DIMS, Estimate, Update


class UpdateHeads(nn.Module):
    """Five 2-layer MLPs (hidden ``hidden``, leaky ReLU) predicting ``Δp, Δd_g, Δd_r, Δs, Δz``.

    Each head sees the pooled feature concatenated with the matching current parameter (as in the
    authors' public code, docs/paper_map.md: a 256+3 input for Δp): ``p``, ``d_g``, ``d_r``, ``s``
    (3 each) or ``z`` (Z). ``Δs`` goes through Softplus (positive, multiplicative).
    Initialisation: Xavier-uniform weights and zero biases, then every head's
    last layer zeroed, with the ``Δs`` head's last bias at ``log(e − 1)`` (Softplus⁻¹(1)): an
    untrained network returns the identity update (Δp = Δd = Δz = 0, Δs = 1), so training starts
    from "keep the initial estimate" instead of random steps (with Xavier last layers the untrained
    steps moved the translation by ~0.7 and grew the errors tenfold within one iteration on the tiny
    config). The zeroed layers still get gradients from the first step on (their inputs are
    non-zero).

    The gradient-informed latent step (``latent_step`` > 0; not in the paper, docs/latent_update.md)
    adds ``η · direction`` to ``Δz``, where ``direction`` is the caller's normalised descent
    direction of the observation objective
    (:func:`estimation.latent_gradient.latent_descent_direction`) and the step length ``η =
    latent_step · exp(g(features))`` comes from a linear gate ``g`` initialised to 0 (η =
    ``latent_step`` before training) and clamped to ``exp([-6, 3])`` times it: the network learns
    how far to trust the gradient, e.g. less while the pose is still wrong.

    Args:
        in_dim: the pooled feature's size. latent_dim: Z. hidden: 256. negative_slope: 0.01.
        latent_step: η's initial value (0: no gradient step, the paper's Δz alone; no gate is
            built).
    """

    GATE_LIMITS = (-6.0, 3.0)
    """The clamp of the step gate's log-scale."""

    def __init__(
        self,
        in_dim: int,
        latent_dim: int,
        hidden: int = 256,
        negative_slope: float = 0.01,
        latent_step: float = 0.0,
    ):
        super().__init__()
        if latent_step < 0:
            raise ValueError(f"latent_step must be >= 0 (0 = off), got {latent_step}")
        dims = {**PARAMETER_DIMS, "z": latent_dim}
        self.mlps = nn.ModuleDict(
            {
                name: nn.Sequential(
                    nn.Linear(in_dim + size, hidden),
                    nn.LeakyReLU(negative_slope),
                    nn.Linear(hidden, size),
                )
                for name, size in dims.items()
            }
        )
        self.latent_step = latent_step
        self.latent_step_gate = nn.Linear(in_dim, 1) if latent_step > 0 else None
        self.reset_parameters()

    def reset_parameters(self) -> None:
        for module in self.mlps.modules():
            if isinstance(module, nn.Linear):
                nn.init.xavier_uniform_(module.weight)
                nn.init.zeros_(module.bias)
        for head in self.mlps.values():
            nn.init.zeros_(head[-1].weight)
        nn.init.constant_(self.mlps["s"][-1].bias, math.log(math.e - 1.0))
        if self.latent_step_gate is not None:
            nn.init.zeros_(self.latent_step_gate.weight)
            nn.init.zeros_(self.latent_step_gate.bias)

    def forward(
        self,
        features: torch.Tensor,
        estimate: Estimate,
        latent_direction: torch.Tensor | None = None,
    ) -> Update:
        """features (B, *, in_dim), the estimate's (B, ·) parameters broadcast over ``*`` → (B, *,
        ·) updates.

        ``latent_direction``: (B, Z), required with ``latent_step`` > 0 (and ignored without it)."""
        outputs = {}
        for name, parameter in zip(("p", "d_g", "d_r", "s", "z"), estimate.as_tuple(), strict=True):
            parameter = parameter.reshape(
                parameter.shape[0], *[1] * (features.dim() - 2), parameter.shape[-1]
            )
            parameter = parameter.expand(*features.shape[:-1], parameter.shape[-1]).to(
                features.dtype
            )
            outputs[name] = self.mlps[name](torch.cat([features, parameter], dim=-1))
        outputs["s"] = F.softplus(outputs["s"])
        if self.latent_step_gate is not None:
            outputs["z"] = outputs["z"] + self.gradient_step(features, latent_direction)
        return Update(**outputs)

    def gradient_step(
        self, features: torch.Tensor, latent_direction: torch.Tensor | None
    ) -> torch.Tensor:
        """(B, *, Z) ``η · direction`` of the gradient-informed latent step (class docstring)."""
        if latent_direction is None:
            raise ValueError(
                "latent_step > 0 needs the latent_direction (estimation.latent_gradient)"
            )
        expected = (features.shape[0], self.mlps["z"][-1].out_features)
        if latent_direction.shape != expected:
            raise ValueError(
                f"latent_direction must be (B, Z) = {expected}, got {tuple(latent_direction.shape)}"
            )
        log_scale = self.latent_step_gate(features).clamp(*self.GATE_LIMITS)
        direction = latent_direction.reshape(features.shape[0], *[1] * (features.dim() - 2), -1)
        return self.latent_step * log_scale.exp() * direction.to(features.dtype)
