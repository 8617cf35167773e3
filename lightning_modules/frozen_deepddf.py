"""The frozen DeepDDF inside TransPoser: read from a trained DeepDDF checkpoint, checked against
what is expected."""

from __future__ import annotations

from pathlib import Path

import torch

from datamodules.contracts import latent_table_identity
from lightning_modules.deepddf_module import DeepDDFModule
from networks.deepddf import DeepDDF
from networks.deepddf_config import DeepDDFConfig


def load_frozen_deepddf(
    checkpoint: str | Path | None,
    expected_config: DeepDDFConfig | None = None,
    expected_latents: int | None = None,
) -> tuple[DeepDDF, torch.Tensor, dict]:
    """``(network, latents, identity)``: a :class:`DeepDDFModule` checkpoint's DeepDDF, its (N, Z)
    latent table and what the latents were trained on
    (:func:`datamodules.contracts.latent_table_identity`; for checkpoints written before it was
    recorded, the category of the checkpoint's datamodule and the latent count).

    Raises:
        FileNotFoundError: no ``checkpoint`` (None or missing): it is needed to start a fit.
        ValueError: the checkpoint's network config or latent count differs from the expected ones
            (a TransPoser checkpoint's), naming both.
    """
    if checkpoint is None or not Path(checkpoint).is_file():
        raise FileNotFoundError(
            f"deepddf_checkpoint {checkpoint}: no such file. A TransPoser fit starts from a "
            "trained DeepDDF checkpoint (python cli.py fit --config configs/deepddf_tiny.yaml); "
            "test/predict of a TransPoser checkpoint need only --ckpt_path"
        )
    module = DeepDDFModule.load_from_checkpoint(checkpoint, map_location="cpu")
    latents = module.latents.weight.detach().clone()
    if expected_config is not None and module.network.config != expected_config:
        raise ValueError(
            f"deepddf_checkpoint {checkpoint}: network {module.network.config} differs from the "
            f"expected {expected_config}"
        )
    if expected_latents is not None and len(latents) != expected_latents:
        raise ValueError(
            f"deepddf_checkpoint {checkpoint}: {len(latents)} latents, expected {expected_latents}"
        )
    # from the file, not module.hparams: inside LightningCLI's instantiation of a TransPoser, a
    # nested load_from_checkpoint's save_hyperparameters records the outer module's arguments
    # instead of its own
    saved = torch.load(checkpoint, map_location="cpu", weights_only=True, mmap=True)
    identity = saved.get("hyper_parameters", {}).get("data_identity")
    if identity is None:
        data = saved.get("datamodule_hyper_parameters", {})
        identity = {"category": data.get("category"), "instances": len(latents)}
    return module.network, latents, dict(identity)


def check_latent_data(recorded: dict | None, data: dict, checkpoint: str | Path | None) -> None:
    """Refuse data whose DeepDDF latent rows are other shapes than the DeepDDF's latents were
    trained on, naming both (``recorded``: the DeepDDF's identity, ``data``: the data's; keys absent
    from either side are not compared, so checkpoints that predate the keys' hash are checked on
    what they have)."""
    if recorded is None:
        return
    for field in ("category", "instances", "keys_sha256"):
        mine, theirs = recorded.get(field), data.get(field)
        if mine is not None and theirs is not None and mine != theirs:
            raise ValueError(
                f"the DeepDDF ({checkpoint}) was trained on {field} {mine!r}, the data's latent "
                f"rows are {field} {theirs!r} (DeepDDF {recorded}, data {data}): use the DeepDDF "
                "of this category and shape set, or the data settings (category, num_procedural, "
                "seed, shapenet_root) of the DeepDDF run"
            )


def frozen_deepddf(
    checkpoint: str | None, network: DeepDDFConfig | dict | None, num_latents: int | None
) -> tuple[DeepDDF, torch.Tensor, dict | None]:
    """``(deepddf, latents, identity)`` for a TransPoser module: read from the DeepDDF
    ``checkpoint`` when ``network`` and ``num_latents`` are unset (a fit starts), else a DeepDDF of
    that config with an (N, Z) table of zeros and no identity, whose weights the module's own
    checkpoint (or :func:`load_frozen_deepddf` at the start of a run) fills in."""
    if (network is None) != (num_latents is None):
        raise ValueError(
            "deepddf_network and num_latents come together (from a TransPoser checkpoint)"
        )
    if network is None:
        return load_frozen_deepddf(checkpoint)
    deepddf = DeepDDF(DeepDDFConfig(**network) if isinstance(network, dict) else network)
    return deepddf, torch.zeros(num_latents, deepddf.config.latent_dim), None


def check_latent_table(
    data, latents: torch.Tensor, identity: dict | None, checkpoint: str | None
) -> None:
    """Refuse trajectory ``data`` whose latent indices do not point into this (N, Z) latent table:
    another count of DeepDDF training instances, or other shapes (:func:`check_latent_data`)."""
    if data.num_latents != len(latents):
        raise ValueError(
            f"the DeepDDF ({checkpoint}) holds {len(latents)} latents, but the data has "
            f"{data.num_latents} DeepDDF training instances: data.num_procedural, data.seed and "
            "data.shapenet_root must be those of the DeepDDF run"
        )
    check_latent_data(identity, latent_table_identity(data.category, data.latent_keys), checkpoint)


OLD_LATENT_TABLE_NAME = "gt_latents"
"""The latent table's state-dict name in checkpoints written before 2026-12-24 (the shipped ones
among them)."""
LATENT_TABLE_NAMES = ("latent_table", OLD_LATENT_TABLE_NAME)


def renamed_latent_table(module, state_dict: dict, prefix: str, *args) -> None:
    """A ``load_state_dict`` pre-hook: a checkpoint's ``gt_latents`` (the table's old name) loads as
    ``latent_table``."""
    old = prefix + OLD_LATENT_TABLE_NAME
    if old in state_dict:
        state_dict[prefix + "latent_table"] = state_dict.pop(old)
