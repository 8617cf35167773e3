"""The learned optimisers a TransPoser module trains: TransPoser itself or the Ma-et-al. baseline
(Table 3's "Baseline based on Ma et al."), built from one :class:`TransPoserConfig` and the
DeepDDF's latent size."""

from __future__ import annotations

from dataclasses import replace

from torch import nn

from networks.baseline_ma import BaselineMA, BaselineMAConfig
from networks.transposer import TransPoser
from networks.transposer_config import TransPoserConfig, ablation_switches

MODES = ("transposer", "baseline_ma")
TRANSPOSER_ONLY_SWITCHES = ablation_switches(transposer_only=True)
"""Ablation switches of parts the Ma-et-al. baseline does not have: switching one off there is
refused."""


def build_network(
    mode: str, network: TransPoserConfig, latent_dim: int
) -> tuple[nn.Module, object]:
    """``(net, config)``: TransPoser or the baseline at ``network``'s sizes, with DeepDDF's
    ``latent_dim``.

    ``network.latent_dim`` is None (take DeepDDF's) or must equal it; in ``baseline_ma`` mode the
    backbone, head and ``use_nocs`` fields apply and switching off a TransPoser-only part is an
    error."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if network.latent_dim is not None and network.latent_dim != latent_dim:
        raise ValueError(
            f"network.latent_dim is {network.latent_dim} but the DeepDDF's latents have "
            f"{latent_dim} entries; leave network.latent_dim unset (null) to take the DeepDDF's"
        )
    if mode == "transposer":
        config = replace(network, latent_dim=latent_dim)
        return TransPoser(config), config
    switched_off = [name for name in TRANSPOSER_ONLY_SWITCHES if not getattr(network, name)]
    if switched_off:
        raise ValueError(
            "mode baseline_ma has no decoder, camera PE or current-view token: "
            f"network.{switched_off[0]}=false applies to TransPoser only"
        )
    config = BaselineMAConfig(
        latent_dim=latent_dim,
        backbone_width=network.backbone_width,
        head_hidden=network.head_hidden,
        negative_slope=network.negative_slope,
        use_nocs=network.use_nocs,
        latent_gradient_step=network.latent_gradient_step,
    )
    return BaselineMA(config), config
