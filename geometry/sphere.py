"""Rays against the canonical sphere (centred at the object origin; radius 1 = the unit bbox
diagonal).

DeepDDF is queried from the point where a ray enters this sphere; the camera's distance is that
entry distance plus DeepDDF's distance from the entry point.
"""

from __future__ import annotations

import torch


def ray_sphere_intersection(
    origins: torch.Tensor, directions: torch.Tensor, radius: float = 1.0
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Entry and exit distances of rays ``o + t d`` with the sphere ``|x| = radius``.

    Args:
        origins: (..., 3). directions: (..., 3) unit vectors, broadcastable with ``origins``.

    Returns:
        ``(t_near, t_far, hit)``, each (...). ``hit`` is true where the ray crosses the sphere
        (tangent rays count as misses) in front of its origin (``t_far > 0``). For an origin inside
        the sphere ``t_near`` is negative (the entry point lies behind it). Where ``hit`` is false
        both distances are 0. Gradients are finite everywhere.
    """
    b = (origins * directions).sum(-1)
    c = (origins * origins).sum(-1) - radius * radius
    discriminant = b * b - c
    crosses = discriminant > 0
    root = torch.sqrt(torch.where(crosses, discriminant, torch.ones_like(discriminant)))
    t_near, t_far = -b - root, -b + root
    hit = crosses & (t_far > 0)
    zero = torch.zeros_like(t_near)
    return torch.where(hit, t_near, zero), torch.where(hit, t_far, zero), hit


def sample_sphere_points(
    n: int,
    radius: float = 1.0,
    generator: torch.Generator | None = None,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """``n`` points uniform on the sphere ``|x| = radius`` (normalised Gaussians). Returns (n,
    3)."""
    points = torch.randn(n, 3, generator=generator, dtype=torch.float64)
    points = points / torch.linalg.vector_norm(points, dim=-1, keepdim=True).clamp_min(1e-12)
    return (radius * points).to(dtype)
