"""Similarity transforms with anisotropic scale, as 4×4 affine matrices.

An object pose is ``(R, s, p)``: ``x_world = R (s ⊙ x_obj) + p`` (docs/conventions.md). ``T_a_b``
maps points from frame b to frame a: ``x_a = T_a_b @ x_b``. Such a matrix is ``[[R·diag(s), p], [0,
1]]``. A product of two of them is a general affine map (anisotropic scales do not commute with
rotations), so composition and inversion work on general affine matrices; :func:`decompose_sim3`
recovers ``(R, s, p)`` when the linear part is of the form ``R·diag(s)``.
"""

from __future__ import annotations

import torch


def sim3_matrix(
    rotation: torch.Tensor, scale: torch.Tensor, translation: torch.Tensor
) -> torch.Tensor:
    """Affine matrix of ``x ↦ R (s ⊙ x) + p``.

    Args:
        rotation: (..., 3, 3). scale: (..., 3), positive. translation: (..., 3). Broadcastable.

    Returns:
        (..., 4, 4).
    """
    linear = rotation * scale[..., None, :]
    batch = torch.broadcast_shapes(linear.shape[:-2], translation.shape[:-1])
    top = torch.cat([linear.expand(*batch, 3, 3), translation.expand(*batch, 3)[..., None]], dim=-1)
    bottom = torch.zeros(*batch, 1, 4, dtype=top.dtype, device=top.device)
    bottom[..., 0, 3] = 1.0
    return torch.cat([top, bottom], dim=-2)


def decompose_sim3(matrix: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(R, s, p)`` of an affine ``(..., 4, 4)`` whose linear part is ``R·diag(s)``.

    The scale is the column norms (as Scan2CAD's evaluation does), ``R`` the normalised columns. For
    a linear part that is not of this form ``R`` is not orthonormal: check with ``R @ R.mT ≈ I`` if
    needed.
    """
    linear = matrix[..., :3, :3]
    scale = torch.linalg.vector_norm(linear, dim=-2)
    return linear / scale[..., None, :], scale, matrix[..., :3, 3]


def invert_affine(matrix: torch.Tensor) -> torch.Tensor:
    """Inverse of affine ``(..., 4, 4)`` matrices: ``[[A⁻¹, -A⁻¹ t], [0, 1]]``."""
    linear_inv = torch.linalg.inv(matrix[..., :3, :3])
    translation = -(linear_inv @ matrix[..., :3, 3:])
    top = torch.cat([linear_inv, translation], dim=-1)
    return torch.cat([top, matrix[..., 3:, :]], dim=-2)


def invert_rigid(matrix: torch.Tensor) -> torch.Tensor:
    """Inverse of rigid ``(..., 4, 4)`` matrices ``[[R, t], [0, 1]]`` (R a rotation): ``[[Rᵀ, −Rᵀ
    t], [0, 1]]``, exact where :func:`invert_affine` solves a linear system."""
    rotation_t = matrix[..., :3, :3].transpose(-1, -2)
    top = torch.cat([rotation_t, -(rotation_t @ matrix[..., :3, 3:])], dim=-1)
    return torch.cat([top, matrix[..., 3:, :]], dim=-2)


def compose(*matrices: torch.Tensor) -> torch.Tensor:
    """``T_a_d = compose(T_a_b, T_b_c, T_c_d)``: the product of broadcastable ``(..., 4, 4)``
    matrices."""
    result = matrices[0]
    for matrix in matrices[1:]:
        result = result @ matrix
    return result


def transform_points(matrix: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Apply ``(..., 4, 4)`` to points ``(..., N, 3)``; returns ``(..., N, 3)``."""
    return points @ matrix[..., :3, :3].mT + matrix[..., None, :3, 3]


def transform_directions(
    matrix: torch.Tensor, directions: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Map unit ray directions ``(..., N, 3)`` from frame b to frame a with ``T_a_b`` ``(..., 4,
    4)``.

    The ray ``o_b + t d_b`` becomes ``o_a + t A d_b`` (``A`` the linear part). Under anisotropic
    scale ``A d_b`` is not unit length, so this returns the renormalised direction and the per-ray
    factor ``|A d_b|``: a distance ``t`` along the ray in frame b is ``t · factor`` in frame a.

    Returns:
        ``(directions_a, factor)``: (..., N, 3) unit vectors and (..., N) positive factors.
    """
    mapped = directions @ matrix[..., :3, :3].mT
    factor = torch.linalg.vector_norm(mapped, dim=-1)
    return mapped / factor[..., None], factor
