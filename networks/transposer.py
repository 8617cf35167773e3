"""TransPoser: an encoder-decoder Transformer that outputs updates of an object's pose and shape estimate.

Paper: main text "TransPoser" and supplement B ("Details of Parameters and Loss Functions", "Details of
Network Architecture"); where the paper is silent, the facts of DESIGN.md ("facts from the authors' public
research code").

One optimisation step ``t`` sees ``K^t`` views. Per view, three images — the observed surface map + mask,
the predicted (DeepDDF) surface map + mask, and their difference + the XOR of the masks — go through ONE
shared ResNet-18 (:class:`ViewFeatures`); the three 8·width features are concatenated (1536 by default)
and projected by three independent linear layers to

- the encoder tokens ``e_k`` (this step's K^t views),
- the decoder tokens ``m_k`` (the next step's decoder queries ``m^{t-1}_k``),
- the current-view token ``m^t_{K^t}`` (a decoder query for the view added at this step).

What a step hands to the next is not ``m_k`` itself but its input, ``[features, viewing condition]`` of
every view (:attr:`TransPoserOutput.tokens`, ``token_dim`` = 1536 + 7 wide); the next step applies the
decoder projection and ``W_PE`` to it. The values are the same ``m^{t-1}_k`` (images and condition of step
t − 1), but the decoder projection then gets a gradient at every step even though the training loop
detaches the state between iterations — projected at step t − 1 and detached, it would only learn from
the first step of each trajectory.

A 7-D viewing condition per view (:func:`view_condition`) is embedded by ``W_PE`` (7 × d_model, no bias)
and added to every token; there is no encoding of the views' order. The encoder self-attends over this
step's views; the decoder self-attends over the previous step's tokens (plus the current-view token when a
view was just added) and cross-attends to the encoder output. No LayerNorm anywhere (the paper: it would
normalise away the error signal); T-Fixup initialisation instead (:meth:`TransPoser.reset_transformer_parameters`).
The decoder outputs (encoder outputs for "w/o Dec.") are averaged over the valid tokens and five 2-layer
MLP heads, each also fed the matching current parameter, predict ``Δp, Δd_g, Δd_r, Δs, Δz``;
:func:`apply_update` applies them (supplement B.1).

Frames: the estimate lives in the world frame (the first camera); ``Δp``, ``Δd_g``, ``Δd_r`` are predicted
in the current estimate's object frame (DESIGN.md) and rotated into the world by the current ``R``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import torch
from torch import nn
from torch.nn import functional as F

from geometry.rotations import two_axis_to_matrix
from networks.resnet import ResNet18

VIEW_CONDITION_DIM = 7
"""Camera position in the object frame (3), unit direction to the 2-D box centre (3), diagonal ratio (1)."""

PARAMETER_DIMS = {"p": 3, "d_g": 3, "d_r": 3, "s": 3}
"""The pose parameters and their sizes; the latent ``z`` has the config's ``latent_dim``."""


@dataclass(frozen=True)
class TransPoserConfig:
    """TransPoser's sizes and ablation switches. Defaults are the paper's (supplement B "Details of Network
    Architecture"); :data:`TINY_TRANSPOSER` is a CPU-sized variant for tests and quick runs.

    Attributes:
        latent_dim: Z, DeepDDF's latent size (256).
        d_model: token size (256). d_ff: feed-forward width (1024). heads: attention heads (8).
        dropout: P_drop (0.1) on the attention weights, the residual branches and inside the feed-forward.
        encoder_layers: N (3). decoder_layers: M (3).
        backbone_width: ResNet-18's first-stage width (64 → 512-d features per image, 1536 per view).
        head_hidden: the MLP heads' hidden width (256). negative_slope: their leaky ReLU slope.
        use_decoder: False is Table 3's "w/o Dec.": no decoder layers, no decoder or current-view token
            projections; the encoder outputs are pooled instead and no tokens are returned.
        use_nocs: False is Table A.3's "w/o NOCS": the backbone sees depth images instead of surface maps,
            2-channel images (depth + mask): observed depth + mask, predicted depth + mask, their
            difference (observed − predicted) + XOR mask. A 2-channel first convolution rather than the
            depth repeated into 3 channels: repetition adds no information, only weights.
        use_camera_pe: False is "w/o camera PE": no ``W_PE``; the viewing condition is not used.
        use_current_view_token: False is "w/o m^t_{K^t}": no current-view projection; the decoder queries
            are the previous step's tokens only. Without the decoder there is no such token either way.
    """

    latent_dim: int = 256
    d_model: int = 256
    d_ff: int = 1024
    heads: int = 8
    dropout: float = 0.1
    encoder_layers: int = 3
    decoder_layers: int = 3
    backbone_width: int = 64
    head_hidden: int = 256
    negative_slope: float = 0.01
    use_decoder: bool = True
    use_nocs: bool = True
    use_camera_pe: bool = True
    use_current_view_token: bool = True

    def __post_init__(self):
        if self.d_model % self.heads:
            raise ValueError(f"d_model {self.d_model} must be divisible by heads {self.heads}")
        if self.encoder_layers < 1 or (self.use_decoder and self.decoder_layers < 1):
            raise ValueError(f"need at least one encoder layer and, with use_decoder, one decoder layer; got "
                             f"{self.encoder_layers} and {self.decoder_layers}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must lie in [0, 1), got {self.dropout}")

    @property
    def image_channels(self) -> int:
        """C of each backbone input: 4 (surface map + mask) or, with ``use_nocs=False``, 2 (depth + mask)."""
        return 4 if self.use_nocs else 2

    @property
    def builds_current_view_token(self) -> bool:
        """Whether the current-view token (and its projection) exists: it needs the decoder."""
        return self.use_decoder and self.use_current_view_token


# checkpoints store the config in their hyper-parameters; allow it under torch.load(weights_only=True)
torch.serialization.add_safe_globals([TransPoserConfig])

PAPER_TRANSPOSER = TransPoserConfig()
"""The paper's network (supplement B): 3 + 3 layers of 256-d, 8 heads, ResNet-18 of width 64."""

TINY_TRANSPOSER = TransPoserConfig(latent_dim=64, d_model=64, d_ff=128, heads=4, encoder_layers=2,
                                   decoder_layers=2, backbone_width=8, head_hidden=64)
"""CPU-sized TransPoser for TINY_DEEPDDF (Z = 64): 2 + 2 layers of 64-d, 4 heads, ResNet-18 of width 8."""


# ----------------------------------------------------------------------------------------------- estimates


@dataclass
class Estimate:
    """The current pose and shape estimate (supplement B.1), world frame = the first camera.

    ``x_world = R (s ⊙ x_obj) + p`` with ``R = two_axis_to_matrix(d_g, d_r)``.

    Attributes:
        p: (B, 3) translation. d_g: (B, 3) unit up axis R[:, 1]. d_r: (B, 3) unit red axis R[:, 0].
        s: (B, 3) positive anisotropic scale. z: (B, Z) DeepDDF latent.
    """

    p: torch.Tensor
    d_g: torch.Tensor
    d_r: torch.Tensor
    s: torch.Tensor
    z: torch.Tensor

    @classmethod
    def from_pose(cls, rotation: torch.Tensor, scale: torch.Tensor, translation: torch.Tensor,
                  latent: torch.Tensor) -> Estimate:
        """From (B, 3, 3) rotation, (B, 3) scale, (B, 3) translation and (B, Z) latent."""
        return cls(p=translation, d_g=rotation[..., :, 1], d_r=rotation[..., :, 0], s=scale, z=latent)

    def rotation(self) -> torch.Tensor:
        """(B, 3, 3) ``R`` rebuilt from the axes by Gram–Schmidt (``d_g`` kept exact)."""
        return two_axis_to_matrix(self.d_g, self.d_r)

    def detach(self) -> Estimate:
        """The same values cut from the autograd graph (the state between training iterations)."""
        return Estimate(*(t.detach() for t in self.as_tuple()))

    def as_tuple(self) -> tuple[torch.Tensor, ...]:
        """``(p, d_g, d_r, s, z)``."""
        return self.p, self.d_g, self.d_r, self.s, self.z


@dataclass
class Update:
    """The network's output: the five updates of supplement B.1, before :func:`apply_update`.

    Attributes:
        p: (B, 3) Δp in the current object frame, in units of the current scale.
        d_g, d_r: (B, 3) axis updates in the current object frame.
        s: (B, 3) positive multiplicative Δs (Softplus). z: (B, Z) additive Δz.
    """

    p: torch.Tensor
    d_g: torch.Tensor
    d_r: torch.Tensor
    s: torch.Tensor
    z: torch.Tensor

    def as_tuple(self) -> tuple[torch.Tensor, ...]:
        """``(p, d_g, d_r, s, z)``."""
        return self.p, self.d_g, self.d_r, self.s, self.z


def apply_update(estimate: Estimate, update: Update) -> Estimate:
    """The update rules of supplement B.1 with the object-frame updates of DESIGN.md.

    With ``R`` the current rotation (:meth:`Estimate.rotation`)::

        p   ← p + R (s ⊙ Δp)
        d_g ← normalize(d_g + R Δd_g)
        d_r ← normalize(d_r + R Δd_r)
        s   ← s ⊙ Δs
        z   ← z + Δz

    ``d_r`` is normalised, not re-orthogonalised (as in the paper); :meth:`Estimate.rotation` does that.
    A zero sum normalises to 0, which ``two_axis_to_matrix`` maps to a documented fallback axis.

    Args:
        estimate: the current estimate (B, ·). update: the network's (B, ·) output.

    Returns:
        The new estimate (differentiable in both arguments).
    """
    rotation = estimate.rotation()

    def to_world(v: torch.Tensor) -> torch.Tensor:
        return (rotation @ v[..., None])[..., 0]

    return Estimate(
        p=estimate.p + to_world(estimate.s * update.p),
        d_g=F.normalize(estimate.d_g + to_world(update.d_g), dim=-1),
        d_r=F.normalize(estimate.d_r + to_world(update.d_r), dim=-1),
        s=estimate.s * update.s,
        z=estimate.z + update.z,
    )


# ------------------------------------------------------------------------------------- viewing condition


def mask_box(mask: torch.Tensor) -> torch.Tensor:
    """The tight 2-D box of a mask in the convention :func:`view_condition` expects.

    Pixel centres are at integer coordinates (docs/conventions.md), so a mask covering columns
    ``u0 … u1`` spans ``[u0 − 0.5, u1 + 0.5]``; the full image is ``[-0.5, W − 0.5] × [-0.5, H − 0.5]``.

    Args:
        mask: (..., H, W) bool.

    Returns:
        (..., 4) ``(u_min, v_min, u_max, v_max)`` in pixels.

    Raises:
        ValueError: if any mask is empty (its box is undefined).
    """
    columns, rows = mask.any(dim=-2), mask.any(dim=-1)  # (..., W), (..., H)
    if not columns.any(dim=-1).all():
        raise ValueError("mask_box: an empty mask has no bounding box")

    def first_last(occupied: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        size = occupied.shape[-1]
        first = occupied.to(torch.uint8).argmax(dim=-1)
        last = size - 1 - occupied.flip(-1).to(torch.uint8).argmax(dim=-1)
        return first, last

    u0, u1 = first_last(columns)
    v0, v1 = first_last(rows)
    box = torch.stack([u0, v0, u1, v1], dim=-1).to(torch.get_default_dtype())
    return box + box.new_tensor([-0.5, -0.5, 0.5, 0.5])


def view_condition(intrinsics: torch.Tensor, cam_to_obj: torch.Tensor, image_size: tuple[int, int],
                   box: torch.Tensor, direction_frame: str = "camera") -> torch.Tensor:
    """The 7-D viewing condition of a view (main text "TransPoser"; DESIGN.md, "TransPoser inputs").

    ``[c (3), r (3), ρ (1)]`` with

    - ``c``: the camera centre in the (estimated) object frame, ``T_obj_cam``'s translation. Build
      ``cam_to_obj = invert_affine(sim3_matrix(R, s, p)) @ T_world_cam`` from the current estimate, so the
      frame is the one the surface maps use (divided by the estimated scale).
    - ``r``: the unit ray from the camera centre through the centre of the 2-D box — in the camera frame
      by default (it then records where in the image the crop was, which the crop itself has lost; the
      object-frame alternative, ``direction_frame="object"``, is nearly ``−c/|c|`` when the box is centred
      on the object and so adds little).
    - ``ρ``: ``|image diagonal| / |box diagonal|`` = ``hypot(W, H) / hypot(u_max − u_min, v_max − v_min)``,
      the zoom of the crop to 128² (1 for a box covering the whole image).

    Args:
        intrinsics: (..., 3, 3) ``K`` of the full image. cam_to_obj: (..., 4, 4) ``T_obj_cam`` (affine).
        image_size: ``(H, W)`` of the full image, in pixels.
        box: (..., 4) ``(u_min, v_min, u_max, v_max)`` in pixels, pixel centres at integers (see
            :func:`mask_box`).
        direction_frame: ``"camera"`` or ``"object"``.

    Returns:
        (..., 7).

    Raises:
        ValueError: for a non-finite box or one without positive width and height, or a bad frame name.
    """
    if direction_frame not in ("camera", "object"):
        raise ValueError(f"direction_frame must be 'camera' or 'object', got {direction_frame!r}")
    width, height = box[..., 2] - box[..., 0], box[..., 3] - box[..., 1]
    if not torch.isfinite(box).all() or not ((width > 0) & (height > 0)).all():
        raise ValueError("view_condition: box must be finite with u_max > u_min and v_max > v_min")
    centre = torch.stack([(box[..., 0] + box[..., 2]) / 2, (box[..., 1] + box[..., 3]) / 2,
                          torch.ones_like(width)], dim=-1)
    batch = torch.broadcast_shapes(intrinsics.shape[:-2], centre.shape[:-1])
    ray = torch.linalg.solve(intrinsics.expand(*batch, 3, 3), centre.expand(*batch, 3)[..., None])[..., 0]
    if direction_frame == "object":
        ray = (cam_to_obj[..., :3, :3] @ ray[..., None])[..., 0]
    ray = F.normalize(ray, dim=-1)
    ratio = math.hypot(image_size[0], image_size[1]) / torch.hypot(width, height)
    position = cam_to_obj[..., :3, 3]
    batch = torch.broadcast_shapes(position.shape[:-1], ray.shape[:-1], ratio.shape)
    return torch.cat([position.expand(*batch, 3), ray.expand(*batch, 3), ratio.expand(batch)[..., None]], dim=-1)


# ---------------------------------------------------------------------------------------------- building blocks


def check_view_inputs(observed: torch.Tensor, predicted: torch.Tensor, difference: torch.Tensor,
                      view_mask: torch.Tensor, channels: int) -> None:
    """Validate the per-view images and the view mask; raise ``ValueError`` naming the field.

    Shapes: images (B, K, C, H, W) alike, ``view_mask`` (B, K) bool with at least one valid view per sample;
    valid views' images must be finite (padded ones are never read).
    """
    if view_mask.dim() != 2 or view_mask.dtype != torch.bool:
        raise ValueError(f"view_mask must be a (B, K) bool tensor, got {view_mask.dtype} {tuple(view_mask.shape)}")
    for name, images in (("observed", observed), ("predicted", predicted), ("difference", difference)):
        if images.dim() != 5 or images.shape[:2] != view_mask.shape or images.shape[2] != channels:
            raise ValueError(f"{name} must be (B, K, {channels}, H, W) with (B, K) = {tuple(view_mask.shape)}, "
                             f"got {tuple(images.shape)}")
        if images.shape != observed.shape:
            raise ValueError(f"{name} has shape {tuple(images.shape)}, observed {tuple(observed.shape)}")
    if not view_mask.any(dim=1).all():
        raise ValueError("view_mask: every sample needs at least one valid view")
    for name, images in (("observed", observed), ("predicted", predicted), ("difference", difference)):
        if not torch.isfinite(images[view_mask]).all():
            raise ValueError(f"{name} images contain NaN or inf in valid views")


class ViewFeatures(nn.Module):
    """The tokenizer's CNN part: one shared ResNet-18 on the three images of every valid view.

    Only the valid views are gathered and sent through the backbone (in one batch of 3·N_valid images),
    so padded views cost nothing and never enter BatchNorm's batch statistics. One batch for all three
    kinds of image also keeps BatchNorm's running statistics the mixture the layer sees in training
    (three separate calls would leave them weighted towards the last kind).

    Args:
        in_channels: C per image (4, or 2 without NOCS). width: ResNet-18 width (64).

    Attributes:
        feature_dim: 3 · 8 · width (1536): ``[f(observed), f(predicted), f(difference)]``.
    """

    def __init__(self, in_channels: int = 4, width: int = 64):
        super().__init__()
        self.backbone = ResNet18(in_channels, width)
        self.feature_dim = 3 * self.backbone.feature_dim

    def forward(self, observed: torch.Tensor, predicted: torch.Tensor, difference: torch.Tensor,
                view_mask: torch.Tensor) -> torch.Tensor:
        """Images (B, K, C, H, W) ×3, ``view_mask`` (B, K) bool → (B, K, 3·8·width), 0 at padded views."""
        images = torch.stack([observed[view_mask], predicted[view_mask], difference[view_mask]])  # (3, N, C, H, W)
        count = images.shape[1]
        features = self.backbone(images.flatten(0, 1)).view(3, count, -1).transpose(0, 1).reshape(count, -1)
        empty = features.new_zeros(*view_mask.shape, self.feature_dim)
        return empty.index_put((view_mask,), features)


class UpdateHeads(nn.Module):
    """Five 2-layer MLPs (hidden ``hidden``, leaky ReLU) predicting ``Δp, Δd_g, Δd_r, Δs, Δz``.

    Each head sees the pooled feature concatenated with the matching current parameter (DESIGN.md: "a
    256+3 input for Δp"): ``p``, ``d_g``, ``d_r``, ``s`` (3 each) or ``z`` (Z). ``Δs`` goes through Softplus
    (positive, multiplicative). Initialisation: Xavier-uniform weights and zero biases, then every head's
    last layer zeroed, with the ``Δs`` head's last bias at ``log(e − 1)`` (Softplus⁻¹(1)): an untrained
    network returns the identity update (Δp = Δd = Δz = 0, Δs = 1), so training starts from "keep the
    initial estimate" instead of random steps (with Xavier last layers the untrained steps moved the
    translation by ~0.7 and grew the errors tenfold within one iteration on the tiny config). The zeroed
    layers still get gradients from the first step on (their inputs are non-zero).

    Args:
        in_dim: the pooled feature's size. latent_dim: Z. hidden: 256. negative_slope: 0.01.
    """

    def __init__(self, in_dim: int, latent_dim: int, hidden: int = 256, negative_slope: float = 0.01):
        super().__init__()
        dims = {**PARAMETER_DIMS, "z": latent_dim}
        self.heads = nn.ModuleDict({
            name: nn.Sequential(nn.Linear(in_dim + size, hidden), nn.LeakyReLU(negative_slope),
                                nn.Linear(hidden, size))
            for name, size in dims.items()
        })
        self.reset_parameters()

    def reset_parameters(self) -> None:
        for module in self.heads.modules():
            if isinstance(module, nn.Linear):
                nn.init.xavier_uniform_(module.weight)
                nn.init.zeros_(module.bias)
        for head in self.heads.values():
            nn.init.zeros_(head[-1].weight)
        nn.init.constant_(self.heads["s"][-1].bias, math.log(math.e - 1.0))

    def forward(self, features: torch.Tensor, estimate: Estimate) -> Update:
        """features (B, *, in_dim), the estimate's (B, ·) parameters broadcast over ``*`` → (B, *, ·) updates."""
        outputs = {}
        for name, parameter in zip(("p", "d_g", "d_r", "s", "z"), estimate.as_tuple(), strict=True):
            parameter = parameter.reshape(parameter.shape[0], *[1] * (features.dim() - 2), parameter.shape[-1])
            parameter = parameter.expand(*features.shape[:-1], parameter.shape[-1]).to(features.dtype)
            outputs[name] = self.heads[name](torch.cat([features, parameter], dim=-1))
        outputs["s"] = F.softplus(outputs["s"])
        return Update(**outputs)


class EncoderLayer(nn.Module):
    """Self-attention + feed-forward with residuals and no normalisation (post-"norm" without the norm).

    ``x ← x + drop(SelfAttn(x)); x ← x + drop(W2 drop(ReLU(W1 x)))``. Shapes: (B, K, d) → (B, K, d).
    """

    def __init__(self, d_model: int, heads: int, d_ff: int, dropout: float):
        super().__init__()
        self.self_attn = nn.MultiheadAttention(d_model, heads, dropout=dropout, batch_first=True)
        self.linear1, self.linear2 = nn.Linear(d_model, d_ff), nn.Linear(d_ff, d_model)
        self.dropout_attn, self.dropout_ff, self.dropout_out = (nn.Dropout(dropout) for _ in range(3))

    def feed_forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.dropout_out(self.linear2(self.dropout_ff(F.relu(self.linear1(x)))))

    def forward(self, x: torch.Tensor, padding: torch.Tensor, need_weights: bool = False):
        """x (B, K, d), ``padding`` (B, K) bool, True = ignore → (x (B, K, d), weights (B, K, K) or None)."""
        attended, weights = self.self_attn(x, x, x, key_padding_mask=padding, need_weights=need_weights)
        x = x + self.dropout_attn(attended)
        return x + self.feed_forward(x), weights


class DecoderLayer(nn.Module):
    """Self-attention over the queries, cross-attention to the encoder output, feed-forward; no norms.

    Shapes: queries (B, Q, d), memory (B, K, d) → (B, Q, d).
    """

    def __init__(self, d_model: int, heads: int, d_ff: int, dropout: float):
        super().__init__()
        self.self_attn = nn.MultiheadAttention(d_model, heads, dropout=dropout, batch_first=True)
        self.cross_attn = nn.MultiheadAttention(d_model, heads, dropout=dropout, batch_first=True)
        self.linear1, self.linear2 = nn.Linear(d_model, d_ff), nn.Linear(d_ff, d_model)
        self.dropout_self, self.dropout_cross, self.dropout_ff, self.dropout_out = (
            nn.Dropout(dropout) for _ in range(4))

    def forward(self, x: torch.Tensor, memory: torch.Tensor, query_padding: torch.Tensor,
                memory_padding: torch.Tensor, need_weights: bool = False):
        """Returns (x (B, Q, d), cross-attention weights (B, Q, K) averaged over heads, or None)."""
        attended, _ = self.self_attn(x, x, x, key_padding_mask=query_padding, need_weights=False)
        x = x + self.dropout_self(attended)
        attended, weights = self.cross_attn(x, memory, memory, key_padding_mask=memory_padding,
                                            need_weights=need_weights)
        x = x + self.dropout_cross(attended)
        x = x + self.dropout_out(self.linear2(self.dropout_ff(F.relu(self.linear1(x)))))
        return x, weights


def masked_mean(tokens: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of (B, K, d) tokens over the valid ones of ``mask`` (B, K) → (B, d); padded values never read."""
    summed = torch.where(mask[..., None], tokens, torch.zeros_like(tokens)).sum(dim=1)
    return summed / mask.sum(dim=1, keepdim=True).clamp_min(1).to(tokens.dtype)


def view_attention(attention: torch.Tensor) -> torch.Tensor:
    """Per-view attention (B, K) from the (B, Q, K) map of :class:`TransPoserOutput`: the mean over the
    valid queries (padded query rows are 0, valid rows sum to 1), for the attended-views figure."""
    return attention.sum(dim=1) / attention.sum(dim=(1, 2)).clamp_min(1e-12)[:, None]


class TransPoserOutput(NamedTuple):
    """What one step returns (unpacks as ``update, tokens, attention``).

    Attributes:
        update: the (B, ·) :class:`Update`.
        tokens: (B, K, token_dim) this step's decoder-token inputs ``[features (3·8·width), viewing
            condition (7, only with use_camera_pe)]`` per view, 0 at padded views (their mask is this
            step's ``view_mask``); the next step projects them to ``m^{t-1}_k``. Pass them, detached
            between training iterations, as the next step's ``previous_tokens``. None without a decoder
            (and for the baseline).
        attention: (B, Q, K) the last decoder layer's cross-attention (or, without a decoder, the last
            encoder layer's self-attention, Q = K) averaged over heads; padded queries' rows and padded
            views' columns are 0. In training mode it is the map after attention dropout. None for the
            baseline.
    """

    update: Update
    tokens: torch.Tensor | None
    attention: torch.Tensor | None


# --------------------------------------------------------------------------------------------------- TransPoser


class TransPoser(nn.Module):
    """The TransPoser network (one optimisation step per forward call).

    Parameters (names used by tests and by ablation checks): ``features.backbone`` (ResNet-18),
    ``encoder_token_proj``, ``decoder_token_proj`` / ``current_view_proj`` (with the decoder / the
    current-view token), ``camera_pe`` (``W_PE`` as a bias-free ``Linear(7, d_model)``; its weight is
    ``W_PEᵀ``), ``encoder_layers``, ``decoder_layers``, ``heads``. Switched-off parts are not built.

    Attributes:
        token_dim: the width of :attr:`TransPoserOutput.tokens`: 3·8·width (+ 7 with ``use_camera_pe``).

    Args:
        config: :class:`TransPoserConfig` (the paper's network by default).
    """

    def __init__(self, config: TransPoserConfig | None = None):
        super().__init__()
        c = self.config = config or TransPoserConfig()
        self.features = ViewFeatures(c.image_channels, c.backbone_width)
        feature_dim = self.features.feature_dim
        self.encoder_token_proj = nn.Linear(feature_dim, c.d_model)
        self.camera_pe = nn.Linear(VIEW_CONDITION_DIM, c.d_model, bias=False) if c.use_camera_pe else None
        self.encoder_layers = nn.ModuleList(
            EncoderLayer(c.d_model, c.heads, c.d_ff, c.dropout) for _ in range(c.encoder_layers))
        if c.use_decoder:
            self.decoder_token_proj = nn.Linear(feature_dim, c.d_model)
            self.decoder_layers = nn.ModuleList(
                DecoderLayer(c.d_model, c.heads, c.d_ff, c.dropout) for _ in range(c.decoder_layers))
        else:
            self.decoder_token_proj, self.decoder_layers = None, None
        self.current_view_proj = nn.Linear(feature_dim, c.d_model) if c.builds_current_view_token else None
        self.token_dim = feature_dim + (VIEW_CONDITION_DIM if c.use_camera_pe else 0)
        self.heads = UpdateHeads(c.d_model, c.latent_dim, c.head_hidden, c.negative_slope)
        self.reset_transformer_parameters()

    # ---------------------------------------------------------------------------------- T-Fixup

    def tfixup_scales(self) -> tuple[float, float]:
        """``(0.67 · N^(−1/4), (9 M)^(−1/4))``: T-Fixup's encoder and decoder factors (Huang et al. 2020)."""
        c = self.config
        return 0.67 * c.encoder_layers ** -0.25, (9.0 * c.decoder_layers) ** -0.25

    @torch.no_grad()
    def reset_transformer_parameters(self) -> None:
        """T-Fixup (Huang et al. 2020, Algorithm 1; DESIGN.md) for N encoder and M decoder layers.

        - Xavier-uniform for every weight of the attention layers (each of the packed q, k, v blocks of
          ``in_proj_weight`` on its own, as separate d×d projections), the feed-forward layers; zero biases.
        - Input embeddings N(0, std d^(−1/2)): the three token projections and ``W_PE``.
        - Encoder layers: the value projection, the output projection and both feed-forward weights × 0.67·N^(−1/4).
        - Decoder layers: self- and cross-attention value and output projections and both feed-forward
          weights × (9M)^(−1/4); the decoder's input embeddings (decoder token and current-view
          projections) × (9M)^(−1/4) as well.
        - Query/key projections are left as Xavier. The backbone keeps its Kaiming init, the heads their own
          (:class:`UpdateHeads`).

        The T-Fixup paper also scales the *encoder's* input embedding by (9M)^(−1/4) because its encoder
        and decoder share the token embedding; here they are separate layers and, as in the authors'
        code (DESIGN.md), the encoder's is not scaled.
        """
        c = self.config
        encoder_scale, decoder_scale = self.tfixup_scales()
        std = c.d_model ** -0.5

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
            layer.in_proj_weight[2 * c.d_model:].mul_(scale)
            nn.init.xavier_uniform_(layer.out_proj.weight)
            layer.out_proj.weight.mul_(scale)
            nn.init.zeros_(layer.in_proj_bias)
            nn.init.zeros_(layer.out_proj.bias)

        def linear(layer: nn.Linear, scale: float) -> None:
            nn.init.xavier_uniform_(layer.weight)
            layer.weight.mul_(scale)
            nn.init.zeros_(layer.bias)

        embedding(self.encoder_token_proj)
        embedding(self.camera_pe)
        embedding(self.decoder_token_proj, decoder_scale)
        embedding(self.current_view_proj, decoder_scale)
        for layer in self.encoder_layers:
            attention(layer.self_attn, encoder_scale)
            linear(layer.linear1, encoder_scale)
            linear(layer.linear2, encoder_scale)
        for layer in self.decoder_layers or ():
            attention(layer.self_attn, decoder_scale)
            attention(layer.cross_attn, decoder_scale)
            linear(layer.linear1, decoder_scale)
            linear(layer.linear2, decoder_scale)

    # ---------------------------------------------------------------------------------- forward

    def _embed(self, projection: nn.Linear, features: torch.Tensor, condition: torch.Tensor | None) -> torch.Tensor:
        tokens = projection(features)
        return tokens if condition is None else tokens + self.camera_pe(condition)

    def forward(self, observed: torch.Tensor, predicted: torch.Tensor, difference: torch.Tensor,
                view_condition: torch.Tensor | None, view_mask: torch.Tensor, estimate: Estimate,
                previous_tokens: torch.Tensor | None = None,
                previous_mask: torch.Tensor | None = None) -> TransPoserOutput:
        """One optimisation step.

        Views are in acquisition order; the newest is the last valid one of each sample. The decoder
        queries are ``previous_tokens`` (the previous step's :attr:`TransPoserOutput.tokens`) plus, if
        the sample has more valid views than ``previous_mask`` (a view was just added) and the
        current-view token is built, one token ``m^t_{K^t}`` of the newest view: Q = K' + 1 (the extra
        slot padded where no view was added), else Q = K'. Only the newest view gets a current-view
        token, also when several were added at once. Without ``previous_tokens`` (the first step) there
        is no past and every view is new: the queries are the current-view tokens of all views (Q = K),
        or, without the current-view token, this step's own decoder tokens: the decoder projection
        stays the one for tokens whose error the previous update has already acted on (docs/design_notes.md).

        Args:
            observed: (B, K, C, H, W) observed surface map + mask (C = 4), or depth + mask (C = 2, w/o NOCS).
            predicted: (B, K, C, H, W) the same for the DeepDDF prediction at the current estimate.
            difference: (B, K, C, H, W) observed − predicted + XOR mask.
            view_condition: (B, K, 7) :func:`view_condition` of each view at the current estimate; may be
                None when ``use_camera_pe`` is False (it is ignored then).
            view_mask: (B, K) bool, True for valid views; every sample needs one.
            estimate: the current (B, ·) :class:`Estimate` (the heads see it).
            previous_tokens: (B, K', token_dim), the previous step's :attr:`TransPoserOutput.tokens`, or
                None. previous_mask: (B, K') bool or None (all valid). Ignored without a decoder. Padded
                entries are never read.

        Returns:
            :class:`TransPoserOutput` ``(update, tokens (B, K, token_dim) | None, attention (B, Q, K))``.
        """
        c = self.config
        check_view_inputs(observed, predicted, difference, view_mask, c.image_channels)
        if estimate.z.shape[-1] != c.latent_dim:
            raise ValueError(f"estimate.z has {estimate.z.shape[-1]} entries, latent_dim is {c.latent_dim}")
        condition = None
        if self.camera_pe is not None:
            if view_condition is None or view_condition.shape != (*view_mask.shape, VIEW_CONDITION_DIM):
                shape = None if view_condition is None else tuple(view_condition.shape)
                raise ValueError(f"view_condition must be (B, K, 7) = {(*view_mask.shape, 7)}, got {shape}")
            if not torch.isfinite(view_condition[view_mask]).all():
                raise ValueError("view_condition contains NaN or inf in valid views")
            condition = torch.where(view_mask[..., None], view_condition, torch.zeros_like(view_condition))

        features = self.features(observed, predicted, difference, view_mask)  # (B, K, F)
        memory = self._embed(self.encoder_token_proj, features, condition)
        memory_padding = ~view_mask
        weights = None
        for index, layer in enumerate(self.encoder_layers):
            last = index == len(self.encoder_layers) - 1
            memory, weights = layer(memory, memory_padding, need_weights=last and self.decoder_layers is None)

        if self.decoder_layers is None:
            pooled, tokens, query_mask = masked_mean(memory, view_mask), None, view_mask
        else:
            tokens = features if condition is None else torch.cat([features, condition], dim=-1)
            queries, query_mask = self._decoder_queries(tokens, view_mask, previous_tokens, previous_mask)
            x, query_padding = queries, ~query_mask
            for index, layer in enumerate(self.decoder_layers):
                last = index == len(self.decoder_layers) - 1
                x, weights = layer(x, memory, query_padding, memory_padding, need_weights=last)
            pooled = masked_mean(x, query_mask)
        attention = torch.where(query_mask[..., None], weights, torch.zeros_like(weights))
        return TransPoserOutput(self.heads(pooled, estimate), tokens, attention)

    def _decoder_tokens(self, tokens: torch.Tensor, mask: torch.Tensor,
                        projection: nn.Linear | None = None) -> torch.Tensor:
        """(B, K, token_dim) ``[features, condition]`` → (B, K, d) decoder queries through ``projection``
        (the decoder-token projection by default: ``m_k``), 0 where not ``mask``."""
        tokens = torch.where(mask[..., None], tokens, torch.zeros_like(tokens))  # padded entries never read
        feature_dim = self.features.feature_dim
        condition = tokens[..., feature_dim:] if self.camera_pe is not None else None
        embedded = self._embed(projection or self.decoder_token_proj, tokens[..., :feature_dim], condition)
        return torch.where(mask[..., None], embedded, torch.zeros_like(embedded))

    def _decoder_queries(self, tokens, view_mask, previous_tokens, previous_mask):
        """(B, Q, d) decoder queries and their (B, Q) mask; see :meth:`forward`. ``tokens``: this step's."""
        if previous_tokens is None:  # every view is new: its current-view token, if built
            return self._decoder_tokens(tokens, view_mask, self.current_view_proj), view_mask
        batch = view_mask.shape[0]
        if previous_tokens.dim() != 3 or previous_tokens.shape[0] != batch or \
                previous_tokens.shape[2] != self.token_dim:
            raise ValueError(f"previous_tokens must be (B={batch}, K', token_dim={self.token_dim}) (the previous "
                             f"step's output tokens), got {tuple(previous_tokens.shape)}")
        if previous_mask is None:
            previous_mask = torch.ones(previous_tokens.shape[:2], dtype=torch.bool, device=view_mask.device)
        if previous_mask.shape != previous_tokens.shape[:2] or previous_mask.dtype != torch.bool:
            raise ValueError(f"previous_mask must be (B, K') = {tuple(previous_tokens.shape[:2])} bool, "
                             f"got {previous_mask.dtype} {tuple(previous_mask.shape)}")
        if not torch.isfinite(previous_tokens[previous_mask]).all():
            raise ValueError("previous_tokens contain NaN or inf in valid entries")
        queries, query_mask = self._decoder_tokens(previous_tokens, previous_mask), previous_mask
        if self.current_view_proj is not None:
            added = view_mask.sum(dim=1) > previous_mask.sum(dim=1)  # (B,)
            positions = torch.arange(view_mask.shape[1], device=view_mask.device)
            newest = torch.where(view_mask, positions, -1).argmax(dim=1)  # the last valid view
            rows = torch.arange(batch, device=view_mask.device)
            current = self._decoder_tokens(tokens[rows, newest][:, None], added[:, None], self.current_view_proj)
            queries = torch.cat([queries, current.to(queries.dtype)], dim=1)
            query_mask = torch.cat([query_mask, added[:, None]], dim=1)
        if not query_mask.any(dim=1).all():
            raise ValueError("decoder queries: a sample has no valid previous token and no newly added view")
        return queries, query_mask
