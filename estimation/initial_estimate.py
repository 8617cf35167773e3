"""Supplement B.4's initial estimates for the synthetic trajectories.

translation = the true one + U[−noise, noise] per axis (0.3), scale U[low, high] per axis ([0.7, 1.3]), a
uniformly random rotation and the mean training latent. Frames: world = the trajectory's first camera.
"""

from __future__ import annotations

import torch

from geometry.rotations import random_rotations
from networks.estimate import Estimate


def sample_seed(seed: int, instance: int, trajectory: int) -> int:
    """The generator seed of one trajectory's fixed initial estimate (validation, test, predict): a function of
    ``(seed, instance, trajectory)`` only, so it does not depend on batching or on the process."""
    return hash((seed, instance, trajectory)) % (2**63)


def initial_estimate(translation: torch.Tensor, mean_latent: torch.Tensor, translation_noise: float = 0.3,
                     scale_range: tuple[float, float] = (0.7, 1.3), seeds: list[int] | None = None) -> Estimate:
    """The initial estimates of B trajectories.

    Args:
        translation: (B, 3) true translations (world frame). mean_latent: (Z,) the initial shape.
        translation_noise: half-width of the uniform per-axis translation noise. scale_range: ``(low, high)``
            of the uniform per-axis scale.
        seeds: B generator seeds (:func:`sample_seed`) for fixed estimates, or None to draw from torch's
            global generator (training).

    Returns:
        An :class:`Estimate` on ``translation``'s device and dtype; ``z`` is ``mean_latent`` expanded to (B, Z).
    """
    size = len(translation)
    if seeds is not None and len(seeds) != size:
        raise ValueError(f"seeds: need one per trajectory ({size}), got {len(seeds)}")
    low, high = scale_range
    noise, scale, rotation = [], [], []
    for i in range(size):
        generator = None if seeds is None else torch.Generator().manual_seed(seeds[i])
        noise.append((torch.rand(3, generator=generator) * 2 - 1) * translation_noise)
        scale.append(torch.rand(3, generator=generator) * (high - low) + low)
        rotation.append(random_rotations(1, generator=generator)[0])
    device, dtype = translation.device, translation.dtype
    return Estimate.from_pose(torch.stack(rotation).to(device, dtype), torch.stack(scale).to(device, dtype),
                              translation + torch.stack(noise).to(device, dtype), mean_latent.expand(size, -1))
