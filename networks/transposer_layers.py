"""Transformer layers without normalisation (the paper: LayerNorm would normalise away the error
signal), their T-Fixup initialisation, and the masked mean that pools their outputs."""

from __future__ import annotations

from collections.abc import Iterable

import torch
from torch import nn
from torch.nn import functional as F


class EncoderLayer(nn.Module):
    """Self-attention + feed-forward with residuals and no normalisation (post-"norm" without the
    norm).

    ``x ← x + drop(SelfAttn(x)); x ← x + drop(W2 drop(ReLU(W1 x)))``. Shapes: (B, K, d) → (B, K, d).
    """

    def __init__(self, d_model: int, heads: int, d_ff: int, dropout: float):
        super().__init__()
        self.self_attn = nn.MultiheadAttention(d_model, heads, dropout=dropout, batch_first=True)
        self.linear1, self.linear2 = nn.Linear(d_model, d_ff), nn.Linear(d_ff, d_model)
        self.dropout_attn, self.dropout_ff, self.dropout_out = (
            nn.Dropout(dropout) for _ in range(3)
        )

    def feed_forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.dropout_out(self.linear2(self.dropout_ff(F.relu(self.linear1(x)))))

    def forward(self, x: torch.Tensor, padding: torch.Tensor, need_weights: bool = False):
        """x (B, K, d), ``padding`` (B, K) bool, True = ignore → (x (B, K, d), weights (B, K, K) or
        None)."""
        attended, weights = self.self_attn(
            x, x, x, key_padding_mask=padding, need_weights=need_weights
        )
        x = x + self.dropout_attn(attended)
        return x + self.feed_forward(x), weights


class DecoderLayer(nn.Module):
    """Self-attention over the queries, cross-attention to the encoder output, feed-forward; no
    norms.

    Shapes: queries (B, Q, d), memory (B, K, d) → (B, Q, d).
    """

    def __init__(self, d_model: int, heads: int, d_ff: int, dropout: float):
        super().__init__()
        self.self_attn = nn.MultiheadAttention(d_model, heads, dropout=dropout, batch_first=True)
        self.cross_attn = nn.MultiheadAttention(d_model, heads, dropout=dropout, batch_first=True)
        self.linear1, self.linear2 = nn.Linear(d_model, d_ff), nn.Linear(d_ff, d_model)
        self.dropout_self, self.dropout_cross, self.dropout_ff, self.dropout_out = (
            nn.Dropout(dropout) for _ in range(4)
        )

    def forward(
        self,
        x: torch.Tensor,
        memory: torch.Tensor,
        query_padding: torch.Tensor,
        memory_padding: torch.Tensor,
        need_weights: bool = False,
    ):
        """Returns (x (B, Q, d), cross-attention weights (B, Q, K) averaged over heads, or None)."""
        attended, _ = self.self_attn(x, x, x, key_padding_mask=query_padding, need_weights=False)
        x = x + self.dropout_self(attended)
        attended, weights = self.cross_attn(
            x, memory, memory, key_padding_mask=memory_padding, need_weights=need_weights
        )
        x = x + self.dropout_cross(attended)
        x = x + self.dropout_out(self.linear2(self.dropout_ff(F.relu(self.linear1(x)))))
        return x, weights


def masked_mean(tokens: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of (B, K, d) tokens over the valid ones of ``mask`` (B, K) → (B, d); padded values never
    read."""
    summed = torch.where(mask[..., None], tokens, torch.zeros_like(tokens)).sum(dim=1)
    return summed / mask.sum(dim=1, keepdim=True).clamp_min(1).to(tokens.dtype)


def tfixup_scales(encoder_layers: int, decoder_layers: int) -> tuple[float, float]:
    """``(0.67 · N^(−1/4), (9 M)^(−1/4))``: T-Fixup's encoder and decoder factors for N encoder and
    M decoder layers (Huang et al. 2020)."""
    return 0.67 * encoder_layers**-0.25, (9.0 * decoder_layers) ** -0.25


@torch.no_grad()
def tfixup_initialize(
    d_model: int,
    encoder_layers: Iterable[EncoderLayer],
    decoder_layers: Iterable[DecoderLayer],
    encoder_embeddings: Iterable[nn.Linear | None] = (),
    decoder_embeddings: Iterable[nn.Linear | None] = (),
) -> None:
    """T-Fixup (Huang et al. 2020, Algorithm 1) for N encoder and M decoder layers without
    LayerNorm, in place.

    - Xavier-uniform for every weight of the attention layers (each of the packed q, k, v blocks of
      ``in_proj_weight`` on its own, as separate d×d projections) and the feed-forward layers; zero
      biases.
    - Input embeddings (``None`` entries skipped) N(0, std d^(−1/2)).
    - Encoder layers: the value projection, the output projection and both feed-forward weights ×
      0.67·N^(−1/4).
    - Decoder layers: self- and cross-attention value and output projections and both feed-forward
      weights × (9M)^(−1/4); the decoder's input embeddings × (9M)^(−1/4) as well.
    - Query/key projections are left as Xavier.

    The T-Fixup paper also scales the *encoder's* input embedding by (9M)^(−1/4) because its encoder
    and decoder share the token embedding; TransPoser's are separate layers and, as in the authors'
    public code (docs/paper_map.md), the encoder's is not scaled.
    """
    encoder_layers, decoder_layers = list(encoder_layers), list(decoder_layers)
    encoder_scale, decoder_scale = tfixup_scales(len(encoder_layers), max(len(decoder_layers), 1))
    std = d_model**-0.5

    def embedding(layer: nn.Linear | None, scale: float = 1.0) -> None:
        if layer is None:
            return
        nn.init.normal_(layer.weight, mean=0.0, std=std)
        layer.weight.mul_(scale)
        if layer.bias is not None:
            nn.init.zeros_(layer.bias)

    def attention(layer: nn.MultiheadAttention, scale: float) -> None:
        for block in layer.in_proj_weight.chunk(3, dim=0):  # q, k, v rows
            nn.init.xavier_uniform_(block)
        layer.in_proj_weight[2 * d_model :].mul_(scale)
        nn.init.xavier_uniform_(layer.out_proj.weight)
        layer.out_proj.weight.mul_(scale)
        nn.init.zeros_(layer.in_proj_bias)
        nn.init.zeros_(layer.out_proj.bias)

    def linear(layer: nn.Linear, scale: float) -> None:
        nn.init.xavier_uniform_(layer.weight)
        layer.weight.mul_(scale)
        nn.init.zeros_(layer.bias)

    for layer in encoder_embeddings:
        embedding(layer)
    for layer in decoder_embeddings:
        embedding(layer, decoder_scale)
    for layer in encoder_layers:
        attention(layer.self_attn, encoder_scale)
        linear(layer.linear1, encoder_scale)
        linear(layer.linear2, encoder_scale)
    for layer in decoder_layers:
        attention(layer.self_attn, decoder_scale)
        attention(layer.cross_attn, decoder_scale)
        linear(layer.linear1, decoder_scale)
        linear(layer.linear2, decoder_scale)
