"""The frozen DeepDDF inside TransPoser: read from a trained DeepDDF checkpoint, checked against what is expected."""

from __future__ import annotations

from pathlib import Path

import torch

from lightning_modules.deepddf_module import DeepDDFModule
from networks.deepddf import DeepDDF
from networks.deepddf_config import DeepDDFConfig


def load_frozen_deepddf(checkpoint: str | Path | None, expected_config: DeepDDFConfig | None = None,
                        expected_latents: int | None = None) -> tuple[DeepDDF, torch.Tensor, dict]:
    """``(network, latents, identity)``: a :class:`DeepDDFModule` checkpoint's DeepDDF, its (N, Z) latent table
    and what the latents were trained on (:func:`datamodules.contracts.latent_table_identity`; for checkpoints
    written before it was recorded, the category of the checkpoint's datamodule and the latent count).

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
    # from the file, not module.hparams: inside LightningCLI's instantiation of a TransPoser, a nested
    # load_from_checkpoint's save_hyperparameters records the outer module's arguments instead of its own
    saved = torch.load(checkpoint, map_location="cpu", weights_only=True, mmap=True)
    identity = saved.get("hyper_parameters", {}).get("data_identity")
    if identity is None:
        data = saved.get("datamodule_hyper_parameters", {})
        identity = {"category": data.get("category"), "instances": len(latents)}
    return module.network, latents, dict(identity)


def check_latent_data(recorded: dict | None, data: dict, checkpoint: str | Path | None) -> None:
    """Refuse data whose DeepDDF latent rows are other shapes than the DeepDDF's latents were trained on,
    naming both (``recorded``: the DeepDDF's identity, ``data``: the data's; keys absent from either side
    are not compared, so checkpoints that predate the keys' hash are checked on what they have)."""
    if recorded is None:
        return
    for field in ("category", "instances", "keys_sha256"):
        mine, theirs = recorded.get(field), data.get(field)
        if mine is not None and theirs is not None and mine != theirs:
            raise ValueError(f"the DeepDDF ({checkpoint}) was trained on {field} {mine!r}, the data's latent rows "
                             f"are {field} {theirs!r} (DeepDDF {recorded}, data {data}): use the DeepDDF of this "
                             f"category and shape set, or the data settings (category, num_procedural, seed, "
                             f"shapenet_root) of the DeepDDF run")
