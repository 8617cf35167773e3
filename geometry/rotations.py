"""Rotations: the paper's two-axis parameters, quaternions, geodesic angles, sampling, symmetries.

Conventions (docs/conventions.md):

- A rotation matrix ``R`` (``(..., 3, 3)``) maps object-frame directions to the world/camera frame;
  its columns are the object's axes: ``R[..., :, 0]`` is ``d_r`` ("red", object +X), ``R[..., :,
  1]`` is ``d_g`` ("green", object +Y, up) and ``R[..., :, 2]`` is object +Z (back; the front is
  -Z).
- Quaternions are ``(w, x, y, z)``, scalar first, as in kornia and Scan2CAD.
- Symmetry labels are Scan2CAD's: rotations about the object's +Y axis.
"""

from __future__ import annotations

import functools
import math

import torch
from kornia.geometry.conversions import (
    axis_angle_to_rotation_matrix,
    quaternion_to_rotation_matrix,
    rotation_matrix_to_quaternion,
)

SYMMETRY_LABELS = ("__SYM_NONE", "__SYM_ROTATE_UP_2", "__SYM_ROTATE_UP_4", "__SYM_ROTATE_UP_INF")
SYMMETRY_ORDERS = {
    "__SYM_NONE": 1,
    "__SYM_ROTATE_UP_2": 2,
    "__SYM_ROTATE_UP_4": 4,
    "__SYM_ROTATE_UP_INF": 0,
}
"""Number of discrete symmetry rotations per label; 0 marks the continuous symmetry (any angle)."""

_EPS = 1e-12


def _normalize(v: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Unit vectors and a mask of the vectors too short to normalise. ``v``: (..., 3)."""
    norm = torch.linalg.vector_norm(v, dim=-1, keepdim=True)
    degenerate = norm.squeeze(-1) < 1e-8
    return v / norm.clamp_min(_EPS), degenerate


def two_axis_to_matrix(d_g: torch.Tensor, d_r: torch.Tensor) -> torch.Tensor:
    """Rotation matrix from the paper's green (up, object +Y) and red (object +X) axes.

    Gram–Schmidt keeping ``d_g`` exact: ``y = d_g / |d_g|``, ``x = normalise(d_r - (d_r·y) y)``,
    ``z = x × y``. Neither input has to be unit length.

    Degenerate input has a documented, finite result (never NaN): a zero ``d_g`` is taken as +Y; a
    zero ``d_r`` or one parallel to ``d_g`` is replaced by whichever of the world X or Z axes is
    further from parallel to ``d_g``.

    Args:
        d_g: (..., 3) up axis.
        d_r: (..., 3) red axis, broadcastable with ``d_g``.

    Returns:
        (..., 3, 3) rotation with columns ``(x, y, z)``.
    """
    d_g, d_r = torch.broadcast_tensors(d_g, d_r)
    y, zero_up = _normalize(d_g)
    unit_y = torch.zeros_like(y)
    unit_y[..., 1] = 1.0
    y = torch.where(zero_up[..., None], unit_y, y)

    x, parallel = _normalize(d_r - (d_r * y).sum(-1, keepdim=True) * y)
    unit_x = torch.zeros_like(y)
    unit_x[..., 0] = 1.0
    unit_z = torch.zeros_like(y)
    unit_z[..., 2] = 1.0
    fallback = torch.where((y[..., :1].abs() < 0.9), unit_x, unit_z)
    fallback, _ = _normalize(fallback - (fallback * y).sum(-1, keepdim=True) * y)
    x = torch.where(parallel[..., None], fallback, x)
    z = torch.linalg.cross(x, y, dim=-1)
    return torch.stack([x, y, z], dim=-1)


def matrix_to_two_axis(rotation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(d_g, d_r)`` = (second column, first column) of a ``(..., 3, 3)`` rotation; each (...,
    3)."""
    return rotation[..., :, 1], rotation[..., :, 0]


def quaternion_to_matrix(quaternion: torch.Tensor) -> torch.Tensor:
    """(..., 4) quaternions ``(w, x, y, z)`` → (..., 3, 3) rotations (kornia; input normalised
    first).

    Raises:
        ValueError: for a zero-length or non-finite quaternion.
    """
    if not torch.isfinite(quaternion).all():
        raise ValueError("quaternion contains NaN or inf")
    norm = torch.linalg.vector_norm(quaternion, dim=-1, keepdim=True)
    if (norm < 1e-8).any():
        raise ValueError("quaternion of zero length cannot be converted to a rotation")
    flat = (quaternion / norm).reshape(-1, 4)
    return quaternion_to_rotation_matrix(flat).reshape(*quaternion.shape[:-1], 3, 3)


def matrix_to_quaternion(rotation: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotations → (..., 4) unit quaternions ``(w, x, y, z)`` with ``w >= 0``
    (kornia)."""
    flat = rotation_matrix_to_quaternion(rotation.reshape(-1, 3, 3).contiguous())
    flat = torch.where(flat[:, :1] < 0, -flat, flat)
    return flat.reshape(*rotation.shape[:-2], 4)


def geodesic_angle(rotation_a: torch.Tensor, rotation_b: torch.Tensor) -> torch.Tensor:
    """Riemannian (geodesic) distance in radians between rotations, in [0, π].

    Uses ``atan2(|skew(R)|, (tr R - 1)/2)`` of the relative rotation ``R = Aᵀ B``, which is accurate
    near 0 and π, where ``acos`` of the trace loses precision. Differentiable except at angle 0.

    Args:
        rotation_a, rotation_b: (..., 3, 3), broadcastable.

    Returns:
        (...) angles.
    """
    relative = rotation_a.transpose(-1, -2) @ rotation_b
    cos = (relative.diagonal(dim1=-2, dim2=-1).sum(-1) - 1.0) / 2.0
    skew = torch.stack(
        [
            relative[..., 2, 1] - relative[..., 1, 2],
            relative[..., 0, 2] - relative[..., 2, 0],
            relative[..., 1, 0] - relative[..., 0, 1],
        ],
        dim=-1,
    )
    sin = torch.linalg.vector_norm(skew, dim=-1) / 2.0
    return torch.atan2(sin, cos)


def rotation_about_y(angle: torch.Tensor) -> torch.Tensor:
    """(...) angles in radians → (..., 3, 3) right-handed rotations about +Y."""
    c, s = torch.cos(angle), torch.sin(angle)
    zero, one = torch.zeros_like(angle), torch.ones_like(angle)
    rows = [
        torch.stack([c, zero, s], -1),
        torch.stack([zero, one, zero], -1),
        torch.stack([-s, zero, c], -1),
    ]
    return torch.stack(rows, dim=-2)


def random_rotations(
    n: int, generator: torch.Generator | None = None, dtype: torch.dtype = torch.float32
) -> torch.Tensor:
    """``n`` rotations uniform (Haar) on SO(3): normalised Gaussian quaternions. Returns (n, 3,
    3)."""
    quaternion = torch.randn(n, 4, generator=generator, dtype=torch.float64)
    return quaternion_to_matrix(quaternion).to(dtype)


def random_rotations_about_gravity(
    n: int, generator: torch.Generator | None = None, dtype: torch.dtype = torch.float32
) -> torch.Tensor:
    """``n`` rotations about +Y (up) with angles uniform in [0, 2π). Returns (n, 3, 3)."""
    angle = torch.rand(n, generator=generator, dtype=torch.float64) * (2.0 * math.pi)
    return rotation_about_y(angle).to(dtype)


def random_rotations_within(
    n: int,
    max_angle: float,
    generator: torch.Generator | None = None,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """``n`` rotations about uniformly random axes by angles uniform in [0, ``max_angle``]
    (radians); the geodesic angle of each to the identity is its drawn angle. Returns (n, 3, 3)."""
    if not 0.0 <= max_angle <= math.pi:
        raise ValueError(f"max_angle must lie in [0, pi] radians, got {max_angle}")
    axis = torch.randn(n, 3, generator=generator, dtype=torch.float64)
    axis = axis / torch.linalg.vector_norm(axis, dim=-1, keepdim=True)
    angle = torch.rand(n, 1, generator=generator, dtype=torch.float64) * max_angle
    return axis_angle_to_rotation_matrix(axis * angle).to(dtype)


SUPER_FIBONACCI_PSI = 1.533751168755204288118041
"""ψ, the real root of ψ⁴ = ψ + 4: the second of the two irrational steps of the super-Fibonacci
spiral."""
SPREAD_CANDIDATES = 4096
"""The size of the dense super-Fibonacci set that :func:`spread_rotations` picks from."""


def super_fibonacci_rotations(n: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """``n`` rotations from the super-Fibonacci spiral of unit quaternions (Alexa, "Super-Fibonacci
    Spirals", CVPR 2022): point i (s = i + ½) is ``q = (r sin α, r cos α, R sin β, R cos β)`` with
    ``r = √(s/n)``, ``R = √(1 − s/n)``, ``α = 2π s/√2``, ``β = 2π s/ψ``
    (:data:`SUPER_FIBONACCI_PSI`): a low-discrepancy set on the quaternion sphere, dense and even
    for large n. Returns (n, 3, 3)."""
    s = torch.arange(n, dtype=torch.float64) + 0.5
    small, large = torch.sqrt(s / n), torch.sqrt(1.0 - s / n)
    alpha, beta = 2.0 * math.pi * s / math.sqrt(2.0), 2.0 * math.pi * s / SUPER_FIBONACCI_PSI
    quaternion = torch.stack(
        [
            small * torch.sin(alpha),
            small * torch.cos(alpha),
            large * torch.sin(beta),
            large * torch.cos(beta),
        ],
        dim=-1,
    )
    return quaternion_to_matrix(quaternion).to(dtype)


@functools.lru_cache(maxsize=16)
def _spread(n: int) -> torch.Tensor:
    candidates = super_fibonacci_rotations(SPREAD_CANDIDATES, torch.float64)
    chosen, nearest = [0], geodesic_angle(candidates[0], candidates)
    for _ in range(n - 1):
        farthest = int(nearest.argmax())
        chosen.append(farthest)
        nearest = torch.minimum(nearest, geodesic_angle(candidates[farthest], candidates))
    return candidates[chosen]


def spread_rotations(n: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """``n`` deterministic rotations that cover SO(3) evenly, the starts of multi-start (which turns
    the set by one random rotation per trajectory): farthest-point sampling in geodesic angle from
    :data:`SPREAD_CANDIDATES` super-Fibonacci rotations (:func:`super_fibonacci_rotations`), the
    first one first. The spiral alone covers SO(3) poorly for small n (q and −q are one rotation);
    the greedy pick comes within ~12 % of the octahedral group's covering radius at n = 24
    (tests/geometry/test_rotations.py). Returns (n, 3, 3)."""
    if n < 1:
        raise ValueError(f"n must be at least 1, got {n}")
    return _spread(n).to(dtype)


def spread_yaws(n: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """``n`` rotations about +Y (up) by 2πi/n, i = 0 … n − 1: the upright starts of multi-start.
    Returns (n, 3, 3)."""
    if n < 1:
        raise ValueError(f"n must be at least 1, got {n}")
    return rotation_about_y(torch.arange(n, dtype=torch.float64) * (2.0 * math.pi / n)).to(dtype)


def symmetry_rotations(
    label: str, inf_steps: int = 36, dtype: torch.dtype = torch.float32
) -> torch.Tensor:
    """The rotations about +Y that map an object with Scan2CAD symmetry ``label`` onto itself.

    ``__SYM_NONE`` → the identity only; ``__SYM_ROTATE_UP_m`` → the ``m`` rotations by ``2πk/m``;
    ``__SYM_ROTATE_UP_INF`` → ``inf_steps`` evenly spaced angles (36, as the Scan2CAD benchmark
    does). Code that needs the continuous symmetry exactly (losses, metrics) handles INF in closed
    form instead.

    Returns:
        (M, 3, 3) with the identity first.

    Raises:
        ValueError: for an unknown label.
    """
    if label not in SYMMETRY_ORDERS:
        raise ValueError(f"unknown symmetry label {label!r}; expected one of {SYMMETRY_LABELS}")
    order = SYMMETRY_ORDERS[label] or inf_steps
    angles = torch.arange(order, dtype=torch.float64) * (2.0 * math.pi / order)
    return rotation_about_y(angles).to(dtype)
