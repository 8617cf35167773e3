"""Fine-tuning: a TransPoser fit whose network starts from another TransPoser checkpoint's
weights."""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from lightning_modules.frozen_deepddf import check_latent_data

NETWORK_PREFIX = "net."
"""The learned optimiser's parameters in a TransPoserModule's state_dict (the frozen DeepDDF's are
``deepddf.``)."""


def read_network_start(checkpoint: str | Path) -> dict:
    """The TransPoser ``checkpoint`` a fit starts from: its ``hyper_parameters`` and ``state_dict``
    (read directly: inside LightningCLI, ``load_from_checkpoint`` would take this run's config).

    Raises:
        FileNotFoundError: no such file, naming the ``init_weights`` field.
        ValueError: the file holds no TransPoser (no recorded network or frozen DeepDDF).
    """
    if not Path(checkpoint).is_file():
        raise FileNotFoundError(
            f"model.init_args.init_weights {checkpoint}: no such file (a TransPoser checkpoint "
            "whose network weights start this fit)"
        )
    saved = torch.load(checkpoint, map_location="cpu", weights_only=True)
    hparams = saved.get("hyper_parameters", {})
    missing = [
        name for name in ("network", "deepddf_network", "num_latents") if name not in hparams
    ]
    if missing:
        raise ValueError(
            f"model.init_args.init_weights {checkpoint}: not a TransPoser checkpoint (its "
            f"hyper-parameters lack {', '.join(missing)})"
        )
    return saved


def load_network_start(
    net: nn.Module, checkpoint: str | Path, mode: str, deepddf_data: dict | None
) -> int:
    """Copy the network weights of the TransPoser ``checkpoint`` into ``net`` and return the
    optimiser steps that checkpoint had taken. Only the network is read: this fit's optimiser, epoch
    counter and curriculum start afresh (``fit --ckpt_path`` is the way to *resume* a run instead).

    Raises:
        FileNotFoundError, ValueError: as :func:`read_network_start`.
        ValueError: the checkpoint is of another mode, was trained on another DeepDDF's latents (by
            the recorded identity) or its network has other sizes (missing, unexpected or mis-shaped
            tensors).
    """
    saved = read_network_start(checkpoint)
    hparams = saved["hyper_parameters"]
    if hparams.get("mode", "transposer") != mode:
        raise ValueError(
            f"model.init_args.init_weights {checkpoint}: a {hparams.get('mode')!r} checkpoint, "
            f"this fit trains mode {mode!r}"
        )
    check_latent_data(hparams.get("deepddf_data"), deepddf_data or {}, checkpoint)
    weights = {
        key[len(NETWORK_PREFIX) :]: value
        for key, value in saved["state_dict"].items()
        if key.startswith(NETWORK_PREFIX)
    }
    mine = net.state_dict()
    mismatched = sorted(
        key for key in weights.keys() & mine.keys() if weights[key].shape != mine[key].shape
    )
    missing, unexpected = sorted(mine.keys() - weights.keys()), sorted(weights.keys() - mine.keys())
    if mismatched or missing or unexpected:
        raise ValueError(
            f"model.init_args.init_weights {checkpoint}: its network differs from this fit's "
            f"model.init_args.network (other shape: {mismatched[:3]}, missing: {missing[:3]}, "
            f"unexpected: {unexpected[:3]})"
        )
    net.load_state_dict(weights)
    return int(saved.get("global_step", 0))
