"""The auto-decoders' latent table (DeepDDF's and DeepSDF's): one code per training shape in an
``nn.Embedding``, the initial codes kept, and the table tied to the shapes it was trained on.

A module using :class:`LatentTable` sets ``self.network`` (with ``config.latent_dim``),
``self.latents = None`` and ``self.initial_latents = None`` before calling :meth:`make_latents`, and
has the hyper-parameters ``num_instances``, ``data_identity``, ``latent_max_norm`` (optional in old
checkpoints) and ``latent_init_std`` (optional: 1).
"""

from __future__ import annotations

import math

from torch import nn

from datamodules.contracts import ShapeViewsData, check_contract, latent_table_identity
from lightning_modules.nonfinite_guard import check_finite_state


class LatentTable:
    """Mixin for a ``LightningModule`` auto-decoder (module docstring)."""

    def make_latents(self, count: int) -> None:
        """``count`` codes N(0, (init_std / √Z)²) (DeepSDF's initialisation), bounded at lookup by
        ``latent_max_norm`` when set; the initial codes are kept as ``initial_latents``."""
        latent_dim = self.network.config.latent_dim
        self.latents = nn.Embedding(count, latent_dim, max_norm=self.hparams.get("latent_max_norm"))
        nn.init.normal_(
            self.latents.weight,
            0.0,
            self.hparams.get("latent_init_std", 1.0) / math.sqrt(latent_dim),
        )
        self.initial_latents = self.latents.weight.detach().clone()
        self.hparams.num_instances = count

    def setup_latent_table(self, stage: str, checked_stages: tuple[str, ...] = ("fit",)) -> None:
        """Build the table for the data's training shapes and, at fit, record what they are
        (``hparams.data_identity``, :func:`datamodules.contracts.latent_table_identity`); fitting or
        validating a checkpoint's latents on other shapes is refused. The data contract is checked
        at ``checked_stages`` and whenever the table is built."""
        datamodule = self.trainer.datamodule
        if self.latents is None or stage in checked_stages:
            check_contract(datamodule, ShapeViewsData, type(self).__name__)
        if self.latents is None:
            self.make_latents(datamodule.num_train_instances)
        if stage in ("fit", "validate"):  # both read the latents of the data's training shapes
            identity = latent_table_identity(datamodule.category, datamodule.train_keys)
            recorded = self.hparams.data_identity
            if recorded is not None and recorded != identity:
                fix = (
                    "fit it on the data it was trained on, or start a new run"
                    if stage == "fit"
                    else "validate it on the data it was trained on"
                )
                raise ValueError(
                    f"this {type(self).__name__}'s latents belong to {recorded}, the data's "
                    f"training shapes are {identity}: {fix}"
                )
            if stage == "fit":
                self.hparams.data_identity = identity

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        if self.latents is None:
            self.make_latents(checkpoint["state_dict"]["latents.weight"].shape[0])
        # None: a checkpoint from before they were kept
        self.initial_latents = checkpoint.get("initial_latents")

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        check_finite_state(checkpoint)
        if self.initial_latents is not None:
            checkpoint["initial_latents"] = self.initial_latents
