"""Rotation error: the geodesic (Riemannian) distance between rotations, symmetry-aware.

The paper reports rotation error as the Riemannian distance (Moakher 2002) in radians: the angle of
the relative rotation ``Rᵀ R_gt``. For an object with a Scan2CAD symmetry about its up axis (+Y) the
error is the minimum over the ground truths that the symmetry makes equivalent, ``R_gt ·
rot_y(2πk/m)``; for ``__SYM_ROTATE_UP_INF`` that minimum is exactly the angle between the two up
axes ``R[:, 1]`` and ``R_gt[:, 1]`` (closed form, not sampled).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch

from geometry.rotations import (
    SYMMETRY_LABELS,
    SYMMETRY_ORDERS,
    geodesic_angle,
    quaternion_to_matrix,
    symmetry_rotations,
    two_axis_to_matrix,
)
from metrics.functional._common import Reduction, check_finite, reduce_values

RotationInput = torch.Tensor | tuple[torch.Tensor, torch.Tensor]
"""(B, 3, 3) matrices, (B, 4) unit quaternions ``(w, x, y, z)``, or the paper's pair ``(d_g,
d_r)``."""

SymmetryInput = str | Sequence[str] | None
"""One Scan2CAD symmetry label for the whole batch, one per sample, or ``None`` (no symmetry)."""

_TOLERANCE = 1e-3


def as_rotation_matrix(rotation: RotationInput, name: str = "rotation") -> torch.Tensor:
    """Bring a batch of rotations in any of the accepted forms to (B, 3, 3) matrices.

    Args:
        rotation: (B, 3, 3) rotation matrices; (B, 4) unit quaternions ``(w, x, y, z)``; or a pair
            ``(d_g, d_r)`` of (B, 3) up and red axes (need not be unit, rebuilt by Gram–Schmidt).
        name: what the error messages call the input.

    Raises:
        ValueError: for NaN/inf, a quaternion whose norm is not 1 (± 1e-3), a matrix that is not a
            rotation (``RᵀR ≠ I`` or ``det < 0``, tolerance 1e-3) or an unsupported shape.
    """
    if isinstance(rotation, (tuple, list)):
        if len(rotation) != 2:
            raise ValueError(
                f"{name}: a two-axis rotation is a pair (d_g, d_r), got {len(rotation)} items"
            )
        d_g, d_r = rotation
        if d_g.shape != d_r.shape or d_g.ndim != 2 or d_g.shape[-1] != 3:
            raise ValueError(
                f"{name}: d_g and d_r must both be (B, 3), got {tuple(d_g.shape)} and "
                f"{tuple(d_r.shape)}"
            )
        check_finite(d_g, f"{name} d_g")
        check_finite(d_r, f"{name} d_r")
        return two_axis_to_matrix(d_g, d_r)
    check_finite(rotation, name)
    if rotation.ndim == 2 and rotation.shape[-1] == 4:
        deviation = (torch.linalg.vector_norm(rotation, dim=-1) - 1.0).abs()
        if (deviation > _TOLERANCE).any():
            bad = int(deviation.argmax())
            raise ValueError(
                f"{name}: quaternion {bad} has norm {float(deviation[bad]) + 1.0:.6g}, expected a "
                "unit quaternion (w, x, y, z); normalise it first"
            )
        return quaternion_to_matrix(rotation)
    if rotation.ndim == 3 and rotation.shape[-2:] == (3, 3):
        identity = torch.eye(3, dtype=rotation.dtype, device=rotation.device)
        deviation = (rotation.transpose(-1, -2) @ rotation - identity).abs().amax((-1, -2))
        not_rotation = (deviation > _TOLERANCE) | (torch.linalg.det(rotation) < 0)
        if not_rotation.any():
            bad = [int(i) for i in not_rotation.nonzero().flatten()[:10]]
            raise ValueError(
                f"{name}: matrices at batch indices {bad} are not rotations (RᵀR ≠ I or det < 0)"
            )
        return rotation
    raise ValueError(
        f"{name}: expected (B, 3, 3), (B, 4) or a (d_g, d_r) pair, got shape "
        f"{tuple(rotation.shape)}"
    )


def symmetry_labels(symmetry: SymmetryInput, batch_size: int) -> list[str]:
    """One checked Scan2CAD symmetry label per sample (``None`` means ``__SYM_NONE`` for all).

    Raises:
        ValueError: for an unknown label or a sequence whose length is not ``batch_size``.
    """
    if symmetry is None:
        symmetry = "__SYM_NONE"
    labels = [symmetry] * batch_size if isinstance(symmetry, str) else list(symmetry)
    if len(labels) != batch_size:
        raise ValueError(f"symmetry has {len(labels)} labels for a batch of {batch_size}")
    unknown = sorted(set(labels) - set(SYMMETRY_LABELS))
    if unknown:
        raise ValueError(f"unknown symmetry labels {unknown}; expected one of {SYMMETRY_LABELS}")
    return labels


def per_symmetry(
    error: Callable[[torch.Tensor, torch.Tensor, str], torch.Tensor],
    preds: torch.Tensor,
    target: torch.Tensor,
    labels: list[str],
) -> torch.Tensor:
    """(B,) values of ``error(preds[idx], target[idx], label)`` computed once per distinct label."""
    values = target.new_empty(len(labels))
    for label in sorted(set(labels)):
        index = torch.tensor(
            [i for i, other in enumerate(labels) if other == label], device=target.device
        )
        values[index] = error(preds[index], target[index], label)
    return values


def _angle_between(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Angle in radians between (..., 3) unit vectors, accurate near 0 and π."""
    return torch.atan2(
        torch.linalg.vector_norm(torch.linalg.cross(a, b, dim=-1), dim=-1), (a * b).sum(-1)
    )


def _symmetric_angle(preds: torch.Tensor, target: torch.Tensor, label: str) -> torch.Tensor:
    """Geodesic angle (B,) between (B, 3, 3) rotations, minimised over the symmetry ``label``."""
    if SYMMETRY_ORDERS[label] == 0:
        return _angle_between(preds[..., :, 1], target[..., :, 1])
    symmetries = symmetry_rotations(label, dtype=target.dtype).to(target.device)
    return geodesic_angle(preds[:, None], target[:, None] @ symmetries).amin(-1)


def rotation_error(
    preds: RotationInput,
    target: RotationInput,
    symmetry: SymmetryInput = None,
    degrees: bool = False,
    reduction: Reduction = "mean",
) -> torch.Tensor:
    """Symmetry-aware geodesic distance between predicted and ground-truth rotations.

    Per sample: ``min_k angle(R_predᵀ · R_gt · rot_y(2πk/m))`` for the sample's symmetry (m = 1, 2,
    4), and the angle between ``R_pred[:, 1]`` and ``R_gt[:, 1]`` for ``__SYM_ROTATE_UP_INF``. The
    symmetry is about the object's own +Y axis (right-multiplied).

    Args:
        preds, target: (B, 3, 3) rotations, (B, 4) unit quaternions ``(w, x, y, z)``, or ``(d_g,
            d_r)`` pairs of (B, 3) axes (see :func:`as_rotation_matrix`).
        symmetry: Scan2CAD label(s) of the ground-truth objects; ``None`` for no symmetry.
        degrees: return degrees instead of radians.
        reduction: ``"mean"`` / ``"median"`` over the batch → scalar, or ``"none"`` → (B,).

    Returns:
        Angles in [0, π] (radians) or [0, 180] (degrees).

    Example:
        >>> import math
        >>> from geometry.rotations import rotation_about_y
        >>> target = torch.eye(3).expand(2, 3, 3)
        >>> preds = rotation_about_y(torch.tensor([math.pi / 2, math.pi]))
        >>> rotation_error(preds, target, degrees=True, reduction="none").round(decimals=3)
        tensor([ 90., 180.])
        >>> labels = ["__SYM_ROTATE_UP_2", "__SYM_ROTATE_UP_2"]
        >>> rotation_error(preds, target, labels, degrees=True, reduction="none").round(decimals=3)
        tensor([90.,  0.])
    """
    preds_matrix = as_rotation_matrix(preds, "preds")
    target_matrix = as_rotation_matrix(target, "target")
    if preds_matrix.shape != target_matrix.shape:
        raise ValueError(
            f"preds and target hold {len(preds_matrix)} and {len(target_matrix)} rotations; they "
            "must match"
        )
    dtype = torch.promote_types(preds_matrix.dtype, target_matrix.dtype)
    preds_matrix, target_matrix = preds_matrix.to(dtype), target_matrix.to(dtype)
    labels = symmetry_labels(symmetry, len(preds_matrix))
    errors = per_symmetry(_symmetric_angle, preds_matrix, target_matrix, labels)
    if degrees:
        errors = torch.rad2deg(errors)
    return reduce_values(errors, reduction)
