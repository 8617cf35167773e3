"""The frozen DeepDDF inside TransPoser: read from a trained DeepDDF checkpoint, checked against what is expected."""

from __future__ import annotations

from pathlib import Path

import torch

from lightning_modules.deepddf_module import DeepDDFModule
from networks.deepddf import DeepDDF
from networks.deepddf_config import DeepDDFConfig


def load_frozen_deepddf(checkpoint: str | Path | None, expected_config: DeepDDFConfig | None = None,
                        expected_latents: int | None = None) -> tuple[DeepDDF, torch.Tensor]:
    """``(network, latents)``: a :class:`DeepDDFModule` checkpoint's DeepDDF and its (N, Z) latent table.

    Raises:
        FileNotFoundError: no ``checkpoint`` (None or missing): it is needed to start a fit.
        ValueError: the checkpoint's network config or latent count differs from the expected ones (a TransPoser
            checkpoint's), naming both.
    """
    if checkpoint is None or not Path(checkpoint).is_file():
        raise FileNotFoundError(f"deepddf_checkpoint {checkpoint}: no such file. A TransPoser fit starts from a "
                                f"trained DeepDDF checkpoint (python cli.py fit --config configs/deepddf_tiny.yaml); "
                                f"test/predict of a TransPoser checkpoint need only --ckpt_path")
    module = DeepDDFModule.load_from_checkpoint(checkpoint, map_location="cpu")
    latents = module.latents.weight.detach().clone()
    if expected_config is not None and module.network.config != expected_config:
        raise ValueError(f"deepddf_checkpoint {checkpoint}: network {module.network.config} differs from the "
                         f"expected {expected_config}")
    if expected_latents is not None and len(latents) != expected_latents:
        raise ValueError(f"deepddf_checkpoint {checkpoint}: {len(latents)} latents, expected {expected_latents}")
    return module.network, latents
