"""DeepDDF: a category-level network returning the inverse distance to the surface along a ray.

Paper: main text "Deep Directional Distance Function" and supplement A.1. The latent code ``z`` of
an instance is decoded into a low-resolution voxel grid of features (the *object instance decoder*
f_d); the *camera ray sampler* f_mlp samples that grid at evenly spaced points along a ray that
starts on the canonical unit sphere and regresses the inverse distance from that entry point to the
surface.

Frames: everything here is in the canonical object frame (bbox-centred, unit bbox diagonal, +Y up).
The voxel grid spans ``[-0.5, 0.5]³``; tensor layout ``(B, C, D, H, W)`` with D ↔ z, H ↔ y, W ↔ x,
as ``grid_sample`` expects. :mod:`networks.deepddf_rendering` turns camera images into rays and
back.
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F

from networks.deepddf_config import DeepDDFConfig
from networks.deepddf_cpu_kernels import trilinear_rows, upsample_single_voxel

GRID_HALF_EXTENT = 0.5
"""The voxel grid covers the cube [-0.5, 0.5]³ in which every canonical shape fits."""


class ObjectInstanceDecoder(nn.Module):
    """f_d: latent (B, Z) → voxel features (B, C, G, G, G).

    One FC layer to ``fc_dim`` features at 1³, then ``num_upsamplings`` ConvTranspose3d (kernel 4,
    stride 2, padding 1) that double the resolution and halve the channels, with leaky ReLU between
    them (supplement A.1: 256 → 512 → 16³ × 32 with four layers).
    """

    def __init__(
        self,
        latent_dim: int = 256,
        fc_dim: int = 512,
        num_upsamplings: int = 4,
        negative_slope: float = 0.01,
    ):
        super().__init__()
        if fc_dim % (2**num_upsamplings):
            raise ValueError(
                f"fc_dim {fc_dim} must be divisible by 2**num_upsamplings = {2**num_upsamplings}"
            )
        self.fc = nn.Linear(latent_dim, fc_dim)
        channels = [fc_dim // 2**i for i in range(num_upsamplings + 1)]
        self.upsamplings = nn.ModuleList(
            nn.ConvTranspose3d(c_in, c_out, kernel_size=4, stride=2, padding=1)
            for c_in, c_out in zip(channels[:-1], channels[1:], strict=True)
        )
        self.negative_slope = negative_slope
        self.grid_size = 2**num_upsamplings
        self.channels = channels[-1]

    def forward(self, latent: torch.Tensor) -> torch.Tensor:
        x = F.leaky_relu(self.fc(latent), self.negative_slope)
        for index, layer in enumerate(self.upsamplings):
            x = upsample_single_voxel(layer, x) if index == 0 else layer(x)
            if index < len(self.upsamplings) - 1:
                x = F.leaky_relu(x, self.negative_slope)
        return x


class RayMLP(nn.Module):
    """f_mlp's feed-forward part: ``num_layers`` FC layers with one skip connection.

    The first layer maps the input to ``first_dim`` features, to which the ray's entry point and
    direction are appended (``first_dim + 6``: 250 + 6 = 256 by default); that vector feeds layer 2
    and is concatenated again to the input of layer ``skip_layer`` (the 7th). Hidden width
    ``hidden_dim``, leaky ReLU, Softplus on the scalar output (a non-negative inverse distance).
    """

    def __init__(
        self,
        input_dim: int,
        first_dim: int = 250,
        hidden_dim: int = 512,
        num_layers: int = 12,
        skip_layer: int = 7,
        negative_slope: float = 0.01,
    ):
        super().__init__()
        if not 2 < skip_layer <= num_layers:
            raise ValueError(
                f"skip_layer must lie in (2, num_layers], got {skip_layer} with {num_layers} layers"
            )
        ray_dim = first_dim + 6
        layers = [nn.Linear(input_dim, first_dim)]
        for index in range(2, num_layers + 1):
            fan_in = ray_dim if index == 2 else hidden_dim
            fan_in += ray_dim if index == skip_layer else 0
            layers.append(nn.Linear(fan_in, 1 if index == num_layers else hidden_dim))
        self.layers = nn.ModuleList(layers)
        self.skip_layer, self.negative_slope = skip_layer, negative_slope

    def forward(
        self, features: torch.Tensor, entry: torch.Tensor, direction: torch.Tensor
    ) -> torch.Tensor:
        """features (..., input_dim), entry and direction (..., 3) → inverse distance (...)."""
        # Activations in place: saves one allocation and one pass over (rays × width) per layer;
        # autograd allows it (addmm keeps its inputs, not its output; leaky ReLU's backward reads
        # its output), except for a slope ≤ 0, where it needs the input.
        inplace = self.negative_slope > 0 or not torch.is_grad_enabled()
        first = F.leaky_relu(self.layers[0](features), self.negative_slope, inplace=inplace)
        ray = torch.cat([first, entry, direction], dim=-1)
        x = ray
        for index, layer in enumerate(self.layers[1:], start=2):
            if index == self.skip_layer:
                x = torch.cat([x, ray], dim=-1)
            x = layer(x)
            if index < len(self.layers):
                x = F.leaky_relu(x, self.negative_slope, inplace=inplace)
        return F.softplus(x.squeeze(-1))


class DeepDDF(nn.Module):
    """The full DeepDDF: ``(z, entry point, direction) → inverse distance from the entry point``.

    Rays start on the canonical unit sphere; the ``samples_per_ray`` points lie evenly at distances
    ``[1 − √3/2, 1 + √3/2]`` from the entry point, which brackets the unit cube for any entry point.

    Args:
        config: sizes and switches (:class:`DeepDDFConfig`; the paper's network by default).
    """

    def __init__(self, config: DeepDDFConfig | None = None):
        super().__init__()
        c = self.config = config or DeepDDFConfig()
        if c.use_voxel_grid:
            self.decoder = ObjectInstanceDecoder(
                c.latent_dim, c.decoder_fc_dim, c.num_upsamplings, c.negative_slope
            )
            input_dim = c.samples_per_ray * self.decoder.channels
        else:
            self.decoder = None
            input_dim = c.latent_dim + 6
        self.mlp = RayMLP(
            input_dim, c.first_dim, c.hidden_dim, c.num_layers, c.skip_layer, c.negative_slope
        )
        near, far = 1.0 - math.sqrt(3.0) / 2.0, 1.0 + math.sqrt(3.0) / 2.0
        self.register_buffer(
            "sample_distances", torch.linspace(near, far, c.samples_per_ray), persistent=False
        )

    def voxel_grid(self, latent: torch.Tensor) -> torch.Tensor:
        """(B, Z) → (B, C, G, G, G) features over [-0.5, 0.5]³."""
        if self.decoder is None:
            raise RuntimeError(
                "this DeepDDF was built with use_voxel_grid=False: it has no voxel grid"
            )
        return self.decoder(latent)

    def ray_features(
        self,
        grid: torch.Tensor,
        entry: torch.Tensor,
        direction: torch.Tensor,
        image: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Trilinear features at the ray samples, concatenated: (B, N, S·C), sample-major.

        ``align_corners=True`` and border padding as in the authors' code; samples outside the
        grid's cube get zero features.

        Args:
            grid: (B, C, G, G, G). entry, direction: (B, N, 3) in the canonical frame.

        Two implementations with the same values and gradients
        (tests/benchmarks/test_deepddf_speed.py): the table lookup :meth:`_ray_features_table`
        (:mod:`networks.deepddf_cpu_kernels`) for CPU inference, where ``grid_sample``'s 3-D kernel
        runs on one core per image; ``grid_sample`` when gradients are needed (its backward is the
        faster one: docs/benchmarks.md) and on accelerators.

        Packed rays (``image`` (B', N): ray (b', n) samples the grid of image ``image[b', n]``) take
        the table lookup, so CPU inference only.
        """
        if grid.device.type != "cpu" or torch.is_grad_enabled():
            if image is not None:
                raise RuntimeError(
                    "DeepDDF: packed rays are sampled on the CPU without gradients only"
                )
            return self._ray_features_grid_sample(grid, entry, direction)
        return self._ray_features_table(grid, entry, direction, image)

    def _ray_features_table(
        self,
        grid: torch.Tensor,
        entry: torch.Tensor,
        direction: torch.Tensor,
        image: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """:meth:`ray_features` by :func:`trilinear_rows` (one ``embedding_bag`` of 8 corners per
        sample); with ``image`` (B', N) the rays are packed: ray (b', n) samples the grid
        ``image[b', n]``."""
        grid_size = grid.new_tensor(grid.shape[:1:-1], dtype=entry.dtype)  # (W, H, D) ↔ (x, y, z)
        # sample s of a ray at entry + t_s · direction, in voxel units: (x / GRID_HALF_EXTENT +
        # 1)·(size − 1)/2
        scale = (grid_size - 1.0) / (2.0 * GRID_HALF_EXTENT)
        # (3, B, N, 1)
        origin = (entry * scale + (grid_size - 1.0) / 2.0).permute(2, 0, 1)[..., None]
        step = (direction * scale).permute(2, 0, 1)[..., None]
        voxel = torch.addcmul(origin, step, self.sample_distances)  # (3, B, N, S), planar
        # the grid's cube
        inside = ((voxel >= 0.0) & (voxel <= (grid_size - 1.0).view(3, 1, 1, 1))).all(0)
        return trilinear_rows(grid, voxel, inside, image).flatten(2)

    def _ray_features_grid_sample(
        self, grid: torch.Tensor, entry: torch.Tensor, direction: torch.Tensor
    ) -> torch.Tensor:
        """:meth:`ray_features` with ``F.grid_sample`` (the reference; used off the CPU)."""
        # (B, N, S, 3)
        points = entry[:, :, None, :] + self.sample_distances[:, None] * direction[:, :, None, :]
        normalized = points / GRID_HALF_EXTENT
        # (B, C, N, S, 1)
        sampled = F.grid_sample(
            grid,
            normalized[:, :, :, None, :],
            mode="bilinear",
            padding_mode="border",
            align_corners=True,
        )
        sampled = sampled[..., 0].permute(0, 2, 3, 1)  # (B, N, S, C)
        inside = (normalized.abs() <= 1.0).all(dim=-1, keepdim=True)
        return (sampled * inside).flatten(2)

    def forward(
        self,
        latent: torch.Tensor,
        entry: torch.Tensor,
        direction: torch.Tensor,
        grid: torch.Tensor | None = None,
        image: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Inverse distance from the sphere entry point along each ray.

        Args:
            latent: (B, Z). entry: (B, N, 3) points on the unit sphere. direction: (B, N, 3) unit
                vectors.
            grid: optionally f_d's output for ``latent``, to reuse it across calls.
            image: packed rays of a voxel-grid DeepDDF (CPU inference only, :meth:`ray_features`):
                ``entry`` and ``direction`` are (M, 3) rays of all B images in one list, ``image``
                (M,) the index of each ray's latent and grid — no padding of every image to the
                largest one's ray count. The values equal those of the (B, N) call on each image's
                rays up to float rounding.

        Returns:
            (B, N) non-negative inverse distances, or (M,) for packed rays.
        """
        if image is not None:
            if self.decoder is None:
                raise ValueError(
                    "DeepDDF: packed rays need the voxel grid (without it, call with one ray per "
                    "latent)"
                )
            features = self.ray_features(
                self.voxel_grid(latent) if grid is None else grid,
                entry[None],
                direction[None],
                image[None],
            )[0]
        elif self.decoder is None:
            features = torch.cat(
                [latent[:, None, :].expand(-1, entry.shape[1], -1), entry, direction], dim=-1
            )
        else:
            features = self.ray_features(
                self.voxel_grid(latent) if grid is None else grid, entry, direction
            )
        return self.mlp(features, entry, direction)
