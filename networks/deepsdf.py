"""DeepSDF (Park et al., CVPR 2019): an auto-decoder MLP ``(z, x) → signed distance``, the shape
model of the DIST baseline (the paper's Table 2) trained on the same shapes as DeepDDF.

Architecture (the published ``deep_sdf_decoder`` with the chairs' ``specs.json``): ``num_layers``
(8) hidden fully connected layers of width ``hidden_dim`` (512), each followed by ReLU and dropout
(0.2, training only), then one linear output and a tanh. The network's input ``[z, x]`` (Z + 3
values) is concatenated once more to the input of each hidden layer in ``skip_layers`` (layer 4,
0-based, the fifth): the layer just before it returns ``hidden_dim − (Z + 3)`` features, so that the
concatenation is again ``hidden_dim`` wide. Weight normalisation wraps every hidden layer (not the
output layer).

Frame and units: ``x`` is in the canonical object frame (bbox-centred, unit bbox diagonal: objects
lie within radius 0.5 of the origin, cameras on the unit sphere; docs/conventions.md), the signed
distance in the same units, negative inside. The tanh bounds the output to (-1, 1), enough for the
unit ball. Training clamps the loss at ±δ (0.1), so beyond that distance the output is no bound on
the true distance (it overshoots it at most such points, docs/deepsdf.md): a sphere tracer caps its
steps at δ.

Evaluation: :meth:`DeepSDF.forward` (training) concatenates ``[z, x]`` for every point and
weight-normalises every hidden layer on every call. :meth:`DeepSDF.sdf_of`, the field a sphere
tracer evaluates many times for one fixed latent, is folded instead: it computes the hidden layers'
effective weights once, and the latent's part of the first layer and of each skip layer, ``W[:, z] z
+ b``, once, so that a call computes ``x W_x^T + c`` for the first layer, ``h W_h^T + x W_x^T + c``
  for a skip layer and plain layers as usual:
the same values (up to float rounding) and gradients, without the per-call weight normalisation and
the latent's ``Z`` columns. The field therefore holds the network and latent of its creation
(re-create it after an optimiser step).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F
from torch.nn.utils.parametrizations import weight_norm


@dataclass(frozen=True)
class DeepSDFConfig:
    """DeepSDF's sizes. Defaults are DeepSDF's published chair experiment (its ``specs.json``:
    ``CodeLength`` 256, ``dims`` 8 × 512, ``latent_in`` [4], ``dropout_prob`` 0.2 on every hidden
    layer, ``weight_norm`` true); :data:`TINY_DEEPSDF` is a CPU-sized variant.

    Attributes:
        latent_dim: Z (256).
        hidden_dim: width of the hidden layers (512).
        num_layers: hidden layers (8); the output layer comes after them.
        skip_layers: 0-based hidden layers whose input is ``[previous features, z, x]`` ((4,)).
        weight_norm: weight-normalise the hidden layers (True).
        dropout: dropout probability after every hidden layer's ReLU, in training mode only (0.2).
        final_tanh: a tanh on the output (True: DeepSDF's decoder always applies one).
    """

    latent_dim: int = 256
    hidden_dim: int = 512
    num_layers: int = 8
    skip_layers: tuple[int, ...] = (4,)
    weight_norm: bool = True
    dropout: float = 0.2
    final_tanh: bool = True

    def __post_init__(self):
        object.__setattr__(self, "skip_layers", tuple(int(layer) for layer in self.skip_layers))
        if self.num_layers < 1:
            raise ValueError(f"DeepSDFConfig.num_layers must be at least 1, got {self.num_layers}")
        if any(not 0 < layer < self.num_layers for layer in self.skip_layers):
            raise ValueError(
                "DeepSDFConfig.skip_layers must lie in 1 … num_layers - 1 = "
                f"{self.num_layers - 1}, got {self.skip_layers}"
            )
        if self.skip_layers and self.hidden_dim <= self.latent_dim + 3:
            raise ValueError(
                f"DeepSDFConfig.hidden_dim ({self.hidden_dim}) must exceed latent_dim + 3 "
                f"({self.latent_dim + 3}): the layer before a skip returns hidden_dim - "
                "(latent_dim + 3)"
            )
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"DeepSDFConfig.dropout must lie in [0, 1), got {self.dropout}")


# checkpoints store the config in their hyper-parameters; allow it under
# torch.load(weights_only=True)
torch.serialization.add_safe_globals([DeepSDFConfig])

PAPER_DEEPSDF = DeepSDFConfig()
"""DeepSDF's published chair network (8 × 512, Z = 256)."""

TINY_DEEPSDF = DeepSDFConfig(latent_dim=64, hidden_dim=128, dropout=0.0)
"""CPU-sized DeepSDF: Z = 64 (as ``TINY_DEEPDDF``), eight 128-wide layers, the skip at layer 4, no
dropout (at this width DeepSDF's 0.2 costs capacity, and ~40 % of a CPU training step)."""


class DeepSDF(nn.Module):
    """``(z, x) → signed distance`` (module docstring).

    Args:
        config: sizes (:class:`DeepSDFConfig`; DeepSDF's published network by default).
    """

    def __init__(self, config: DeepSDFConfig | None = None):
        super().__init__()
        c = self.config = config or DeepSDFConfig()
        input_dim = c.latent_dim + 3
        layers = []
        for index in range(c.num_layers):
            fan_in = input_dim if index == 0 else c.hidden_dim
            fan_out = c.hidden_dim - input_dim if index + 1 in c.skip_layers else c.hidden_dim
            layer = nn.Linear(fan_in, fan_out)
            layers.append(weight_norm(layer) if c.weight_norm else layer)
        self.hidden = nn.ModuleList(layers)
        self.output = nn.Linear(c.hidden_dim, 1)

    def forward(self, latent: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
        """Signed distances.

        Args:
            latent: (B, Z) codes. points: (B, N, 3) canonical object-frame points.

        Returns:
            (B, N) signed distances (negative inside), canonical units.
        """
        if latent.ndim != 2 or latent.shape[1] != self.config.latent_dim:
            raise ValueError(
                f"DeepSDF latent must be (B, {self.config.latent_dim}), got {tuple(latent.shape)}"
            )
        if points.ndim != 3 or points.shape[-1] != 3 or points.shape[0] != latent.shape[0]:
            raise ValueError(
                f"DeepSDF points must be (B, N, 3) with B = {latent.shape[0]}, got "
                f"{tuple(points.shape)}"
            )
        inputs = torch.cat([latent[:, None, :].expand(-1, points.shape[1], -1), points], dim=-1)
        x = inputs
        for index, layer in enumerate(self.hidden):
            if index in self.config.skip_layers:
                x = torch.cat([x, inputs], dim=-1)
            x = F.dropout(F.relu(layer(x)), self.config.dropout, self.training)
        x = self.output(x).squeeze(-1)
        return torch.tanh(x) if self.config.final_tanh else x

    def sdf_of(self, latent: torch.Tensor) -> Callable[[torch.Tensor], torch.Tensor]:
        """The field of one shape: a function ``points (N, 3) → (N,)`` signed distances for
        ``latent`` (Z,), equal to ``self(latent[None], points[None])[0]`` up to float rounding.

        The field is folded for the latent (module docstring): every hidden layer's effective weight
        (weight normalised or plain) and the latent's contribution, with the bias, to the first
        layer and to each skip layer are computed here, once, so a call only multiplies the points
        and the features. Those quantities are computed with autograd on, so gradients flow to
        ``latent`` and the network through them (a tracer may optimise the latent through it), while
        each call's own graph follows the autograd mode of the call. Because of the folding:

        - the field captures the network and the latent as they are now: re-create it after anything
          changes them in place (an optimiser step on the latent or the network,
          ``load_state_dict``);
        - all of a field's values share the graph of its folded quantities, and a backward pass
          frees it: one backward pass through the latent or the network per field (or
          ``retain_graph=True``). Gradients w.r.t. the points alone (``torch.autograd.grad(values,
          points)``, a tracer's normals) leave it intact;
        - a field made under ``torch.inference_mode()`` holds inference tensors: call it there or
          without autograd.

        Dropout follows the module's mode at each call, as in :meth:`forward`, so call ``eval()``
        first for a deterministic field.
        """
        if latent.shape != (self.config.latent_dim,):
            raise ValueError(
                f"DeepSDF.sdf_of takes one latent ({self.config.latent_dim},), got "
                f"{tuple(latent.shape)}"
            )
        config = self.config
        skips = set(config.skip_layers)
        point_weights, latent_terms, feature_weights = [], [], []
        with torch.enable_grad():
            for index, layer in enumerate(self.hidden):
                # weight-normalised once here (the parametrisation recomputes it on access)
                weight = layer.weight
                # [z, x] is the first layer's whole input and the last Z + 3 of a skip layer's
                latent_columns = (
                    slice(0, config.latent_dim) if index == 0 else slice(-3 - config.latent_dim, -3)
                )
                if index == 0 or index in skips:
                    latent_terms.append(weight[:, latent_columns] @ latent + layer.bias)
                    point_weights.append(weight[:, -3:].contiguous())
                    feature_weights.append(
                        None if index == 0 else weight[:, : -3 - config.latent_dim].contiguous()
                    )
                else:
                    latent_terms.append(layer.bias)
                    point_weights.append(None)
                    feature_weights.append(weight)
        layers = tuple(zip(point_weights, latent_terms, feature_weights, strict=True))
        output_weight, output_bias = self.output.weight, self.output.bias

        def sdf(points: torch.Tensor) -> torch.Tensor:
            if points.ndim != 2 or points.shape[-1] != 3:
                raise ValueError(
                    f"the DeepSDF field takes points (N, 3), got {tuple(points.shape)}"
                )
            x = points
            for point_weight, latent_term, feature_weight in layers:
                if point_weight is None:
                    x = F.linear(x, feature_weight, latent_term)
                elif feature_weight is None:
                    x = F.linear(points, point_weight, latent_term)
                else:
                    x = F.linear(x, feature_weight, latent_term) + F.linear(points, point_weight)
                x = F.dropout(F.relu(x), config.dropout, self.training)
            x = F.linear(x, output_weight, output_bias).squeeze(-1)
            return torch.tanh(x) if config.final_tanh else x

        return sdf
