"""TransPoser: an encoder-decoder Transformer that outputs updates of an object's pose and shape
estimate.

Paper: main text "TransPoser" and supplement B ("Details of Parameters and Loss Functions", "Details
of Network Architecture"); where the paper is silent, what the authors' public research code does
(docs/paper_map.md lists those places).

One optimisation step ``t`` sees ``K^t`` views. Per view, three images — the observed surface map +
mask, the predicted (DeepDDF) surface map + mask, and their difference + the XOR of the masks — go
through ONE shared ResNet-18 (:class:`ViewFeatures`); the three 8·width features are concatenated
(1536 by default) and projected by three independent linear layers to

- the encoder tokens ``e_k`` (this step's K^t views),
- the decoder tokens ``m_k`` (the next step's decoder queries ``m^{t-1}_k``),
- the current-view token ``m^t_{K^t}`` (a decoder query for the view added at this step).

What a step hands to the next is not ``m_k`` itself but its input, ``[features, viewing condition]``
of every view (:attr:`TransPoserOutput.query_inputs`, ``query_input_dim`` = 1536 + 7 wide); the next
step applies the decoder projection and ``W_PE`` to it. The values are the same ``m^{t-1}_k``
(images and condition of step t − 1), but the decoder projection then gets a gradient at every step
even though the training loop detaches the state between iterations — projected at step t − 1 and
detached, it would only learn from the first step of each trajectory.

A 7-D viewing condition per view (:func:`geometry.view_condition.view_condition`) is embedded by
``W_PE`` (7 × d_model, no bias) and added to every token; there is no encoding of the views' order.
The encoder self-attends over this step's views; the decoder self-attends over the previous step's
tokens (plus the current-view token when a view was just added) and cross-attends to the encoder
output. No LayerNorm anywhere (the paper: it would normalise away the error signal); T-Fixup
initialisation instead (:func:`networks.transposer_layers.tfixup_initialize`). The decoder outputs
(encoder outputs for "w/o Dec.") are averaged over the valid tokens and five 2-layer MLP heads, each
also fed the matching current parameter, predict ``Δp, Δd_g, Δd_r, Δs, Δz``;
:func:`networks.estimate.apply_update` applies them (supplement B.1).

Frames: the estimate lives in the world frame (the first camera); ``Δp``, ``Δd_g``, ``Δd_r`` are
predicted in the current estimate's object frame (docs/paper_map.md) and rotated into the world by
the current ``R``.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

from geometry.view_condition import VIEW_CONDITION_DIM
from networks.estimate import Estimate, Update
from networks.transposer_config import PAPER_TRANSPOSER, TransPoserConfig
from networks.transposer_inputs import check_view_inputs
from networks.transposer_layers import DecoderLayer, EncoderLayer, masked_mean, tfixup_initialize
from networks.update_heads import UpdateHeads
from networks.value_checks import value_checks_enabled
from networks.view_features import ViewFeatures


def view_attention(attention: torch.Tensor) -> torch.Tensor:
    """Per-view attention (B, K) from the (B, Q, K) map of :class:`TransPoserOutput`: the mean over
    the valid queries (padded query rows are 0, valid rows sum to 1), for the attended-views
    figure."""
    return attention.sum(dim=1) / attention.sum(dim=(1, 2)).clamp_min(1e-12)[:, None]


class TransPoserOutput(NamedTuple):
    """What one step returns (unpacks as ``update, query_inputs, attention``).

    Attributes:
        update: the (B, ·) :class:`Update`.
        query_inputs: (B, K, query_input_dim) this step's decoder-token inputs ``[features
            (3·8·width), viewing condition (7, only with use_camera_pe)]`` per view, 0 at padded
            views (their mask is this step's ``view_mask``); the next step projects them to
            ``m^{t-1}_k``. Pass them, detached between training iterations, as the next step's
            ``previous_query_inputs``. None without a decoder (and for the baseline).
        attention: (B, Q, K) the last decoder layer's cross-attention (or, without a decoder, the
            last encoder layer's self-attention, Q = K) averaged over heads; padded queries' rows
            and padded views' columns are 0. In training mode it is the map after attention dropout.
            None for the baseline.
    """

    update: Update
    query_inputs: torch.Tensor | None
    attention: torch.Tensor | None


# --------------------------------------------------------------------------------------------------
# TransPoser


class TransPoser(nn.Module):
    """The TransPoser network (one optimisation step per forward call).

    Parameters (names used by tests and by ablation checks): ``features.backbone`` (ResNet-18),
    ``encoder_token_proj``, ``decoder_token_proj`` / ``current_view_proj`` (with the decoder / the
    current-view token), ``camera_pe`` (``W_PE`` as a bias-free ``Linear(7, d_model)``; its weight
    is ``W_PEᵀ``), ``encoder_layers``, ``decoder_layers``, ``update_heads``. Switched-off parts are
    not built.

    Attributes:
        query_input_dim: the width of :attr:`TransPoserOutput.query_inputs`: 3·8·width (+ 7 with
            ``use_camera_pe``).

    Args:
        config: :class:`TransPoserConfig` with ``latent_dim`` set (the paper's network by default).
    """

    def __init__(self, config: TransPoserConfig | None = None):
        super().__init__()
        c = self.config = config or PAPER_TRANSPOSER
        if c.latent_dim is None:
            raise ValueError(
                "TransPoserConfig.latent_dim is None: set it to the DeepDDF's latent size"
            )
        self.features = ViewFeatures(c.image_channels, c.backbone_width)
        feature_dim = self.features.feature_dim
        self.encoder_token_proj = nn.Linear(feature_dim, c.d_model)
        self.camera_pe = (
            nn.Linear(VIEW_CONDITION_DIM, c.d_model, bias=False) if c.use_camera_pe else None
        )
        self.encoder_layers = nn.ModuleList(
            EncoderLayer(c.d_model, c.attention_heads, c.d_ff, c.dropout)
            for _ in range(c.encoder_layers)
        )
        if c.use_decoder:
            self.decoder_token_proj = nn.Linear(feature_dim, c.d_model)
            self.decoder_layers = nn.ModuleList(
                DecoderLayer(c.d_model, c.attention_heads, c.d_ff, c.dropout)
                for _ in range(c.decoder_layers)
            )
        else:
            self.decoder_token_proj, self.decoder_layers = None, None
        self.current_view_proj = (
            nn.Linear(feature_dim, c.d_model) if c.builds_current_view_token else None
        )
        self.query_input_dim = feature_dim + (VIEW_CONDITION_DIM if c.use_camera_pe else 0)
        self.update_heads = UpdateHeads(
            c.d_model, c.latent_dim, c.head_hidden, c.negative_slope, c.latent_gradient_step
        )
        self.reset_transformer_parameters()

    def reset_transformer_parameters(self) -> None:
        """T-Fixup (:func:`networks.transposer_layers.tfixup_initialize`): the encoder token
        projection and ``W_PE`` are encoder inputs, the decoder token and current-view projections
        decoder inputs."""
        tfixup_initialize(
            self.config.d_model,
            self.encoder_layers,
            self.decoder_layers or (),
            encoder_embeddings=(self.encoder_token_proj, self.camera_pe),
            decoder_embeddings=(self.decoder_token_proj, self.current_view_proj),
        )

    # ---------------------------------------------------------------------------------- forward

    def _embed(
        self, projection: nn.Linear, features: torch.Tensor, condition: torch.Tensor | None
    ) -> torch.Tensor:
        tokens = projection(features)
        return tokens if condition is None else tokens + self.camera_pe(condition)

    def forward(
        self,
        observed: torch.Tensor,
        predicted: torch.Tensor,
        difference: torch.Tensor,
        view_condition: torch.Tensor | None,
        view_mask: torch.Tensor,
        estimate: Estimate,
        previous_query_inputs: torch.Tensor | None = None,
        previous_mask: torch.Tensor | None = None,
        latent_direction: torch.Tensor | None = None,
    ) -> TransPoserOutput:
        """One optimisation step.

        Views are in acquisition order; the newest is the last valid one of each sample. The decoder
        queries are ``previous_query_inputs`` (the previous step's
        :attr:`TransPoserOutput.query_inputs`) plus, if the sample has more valid views than
        ``previous_mask`` (a view was just added) and the current-view token is built, one token
        ``m^t_{K^t}`` of the newest view: Q = K' + 1 (the extra slot padded where no view was
        added), else Q = K'. Only the newest view gets a current-view token, also when several were
        added at once. Without ``previous_query_inputs`` (the first step) there is no past and every
        view is new: the queries are the current-view tokens of all views (Q = K), or, without the
        current-view token, this step's own decoder tokens: the decoder projection stays the one for
        tokens whose error the previous update has already acted on (docs/design_notes.md).

        Args:
            observed: (B, K, C, H, W) observed surface map + mask (C = 4), or depth + mask (C = 2,
                w/o NOCS).
            predicted: (B, K, C, H, W) the same for the DeepDDF prediction at the current estimate.
            difference: (B, K, C, H, W) observed − predicted + XOR mask.
            view_condition: (B, K, 7) :func:`geometry.view_condition.view_condition` of each view at
                the current estimate; may be None when ``use_camera_pe`` is False (it is ignored
                then).
            view_mask: (B, K) bool, True for valid views; every sample needs one.
            estimate: the current (B, ·) :class:`Estimate` (the heads see it).
            previous_query_inputs: (B, K', query_input_dim), the previous step's
                :attr:`TransPoserOutput.query_inputs`, or None. previous_mask: (B, K') bool or None
                (all valid). Ignored without a decoder. Padded entries are never read.
            latent_direction: (B, Z) the normalised descent direction of the observation objective
                (:func:`estimation.latent_gradient.latent_descent_direction`); needed with
                ``latent_gradient_step`` > 0, ignored otherwise.

        Returns:
            :class:`TransPoserOutput` ``(update, query_inputs (B, K, query_input_dim) | None,
            attention (B, Q, K))``.
        """
        c = self.config
        check_view_inputs(observed, predicted, difference, view_mask, c.image_channels)
        if estimate.z.shape[-1] != c.latent_dim:
            raise ValueError(
                f"estimate.z has {estimate.z.shape[-1]} entries, latent_dim is {c.latent_dim}"
            )
        condition = None
        if self.camera_pe is not None:
            if view_condition is None or view_condition.shape != (
                *view_mask.shape,
                VIEW_CONDITION_DIM,
            ):
                shape = None if view_condition is None else tuple(view_condition.shape)
                raise ValueError(
                    f"view_condition must be (B, K, 7) = {(*view_mask.shape, 7)}, got {shape}"
                )
            if value_checks_enabled() and not torch.isfinite(view_condition[view_mask]).all():
                raise ValueError("view_condition contains NaN or inf in valid views")
            condition = torch.where(
                view_mask[..., None], view_condition, torch.zeros_like(view_condition)
            )

        features = self.features(observed, predicted, difference, view_mask)  # (B, K, F)
        memory = self._embed(self.encoder_token_proj, features, condition)
        memory_padding = ~view_mask
        weights = None
        for index, layer in enumerate(self.encoder_layers):
            last = index == len(self.encoder_layers) - 1
            memory, weights = layer(
                memory, memory_padding, need_weights=last and self.decoder_layers is None
            )

        if self.decoder_layers is None:
            pooled, query_inputs, query_mask = masked_mean(memory, view_mask), None, view_mask
        else:
            query_inputs = (
                features if condition is None else torch.cat([features, condition], dim=-1)
            )
            queries, query_mask = self._decoder_queries(
                query_inputs, view_mask, previous_query_inputs, previous_mask
            )
            x, query_padding = queries, ~query_mask
            for index, layer in enumerate(self.decoder_layers):
                last = index == len(self.decoder_layers) - 1
                x, weights = layer(x, memory, query_padding, memory_padding, need_weights=last)
            pooled = masked_mean(x, query_mask)
        attention = torch.where(query_mask[..., None], weights, torch.zeros_like(weights))
        return TransPoserOutput(
            self.update_heads(pooled, estimate, latent_direction), query_inputs, attention
        )

    def _decoder_tokens(
        self, query_inputs: torch.Tensor, mask: torch.Tensor, projection: nn.Linear | None = None
    ) -> torch.Tensor:
        """(B, K, query_input_dim) ``[features, condition]`` → (B, K, d) decoder queries through
        ``projection`` (the decoder-token projection by default: ``m_k``), 0 where not ``mask``."""
        # padded: never read
        query_inputs = torch.where(mask[..., None], query_inputs, torch.zeros_like(query_inputs))
        feature_dim = self.features.feature_dim
        condition = query_inputs[..., feature_dim:] if self.camera_pe is not None else None
        embedded = self._embed(
            projection or self.decoder_token_proj, query_inputs[..., :feature_dim], condition
        )
        return torch.where(mask[..., None], embedded, torch.zeros_like(embedded))

    def _decoder_queries(self, query_inputs, view_mask, previous_query_inputs, previous_mask):
        """(B, Q, d) decoder queries and their (B, Q) mask; see :meth:`forward`. ``query_inputs``:
        this step's."""
        if previous_query_inputs is None:  # every view is new: its current-view token, if built
            return self._decoder_tokens(query_inputs, view_mask, self.current_view_proj), view_mask
        batch = view_mask.shape[0]
        if (
            previous_query_inputs.dim() != 3
            or previous_query_inputs.shape[0] != batch
            or previous_query_inputs.shape[2] != self.query_input_dim
        ):
            raise ValueError(
                f"previous_query_inputs must be (B={batch}, K', {self.query_input_dim}) (the "
                f"previous step's query_inputs), got {tuple(previous_query_inputs.shape)}"
            )
        if previous_mask is None:
            previous_mask = torch.ones(
                previous_query_inputs.shape[:2], dtype=torch.bool, device=view_mask.device
            )
        if (
            previous_mask.shape != previous_query_inputs.shape[:2]
            or previous_mask.dtype != torch.bool
        ):
            raise ValueError(
                f"previous_mask must be (B, K') = {tuple(previous_query_inputs.shape[:2])} bool, "
                f"got {previous_mask.dtype} {tuple(previous_mask.shape)}"
            )
        if (
            value_checks_enabled()
            and not torch.isfinite(previous_query_inputs[previous_mask]).all()
        ):
            raise ValueError("previous_query_inputs contain NaN or inf in valid entries")
        queries, query_mask = (
            self._decoder_tokens(previous_query_inputs, previous_mask),
            previous_mask,
        )
        if self.current_view_proj is not None:
            added = view_mask.sum(dim=1) > previous_mask.sum(dim=1)  # (B,)
            positions = torch.arange(view_mask.shape[1], device=view_mask.device)
            newest = torch.where(view_mask, positions, -1).argmax(dim=1)  # the last valid view
            rows = torch.arange(batch, device=view_mask.device)
            current = self._decoder_tokens(
                query_inputs[rows, newest][:, None], added[:, None], self.current_view_proj
            )
            queries = torch.cat([queries, current.to(queries.dtype)], dim=1)
            query_mask = torch.cat([query_mask, added[:, None]], dim=1)
        if value_checks_enabled() and not query_mask.any(dim=1).all():
            raise ValueError(
                "decoder queries: a sample has no valid previous token and no newly added view"
            )
        return queries, query_mask
