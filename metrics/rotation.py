"""``RotationError``: symmetry-aware geodesic rotation error as a torchmetrics ``Metric``."""

from __future__ import annotations

from typing import Any

import torch

from metrics._per_sample import PerSampleMetric
from metrics.functional._common import Reduction
from metrics.functional.rotation import RotationInput, SymmetryInput, rotation_error


class RotationError(PerSampleMetric):
    """Riemannian (geodesic) distance between rotations, minimised over the objects' symmetries.

    The paper's rotation metric (radians, reported ×10⁻¹). See
    :func:`metrics.functional.rotation.rotation_error` for the definition; ``__SYM_ROTATE_UP_INF``
    is handled exactly (the angle between the up axes).

    Args:
        degrees: degrees instead of radians.
        reduction: ``"mean"`` (default), ``"median"`` or ``"none"`` (all per-sample errors, (N,)).

    Update:
        ``preds``, ``target``: (B, 3, 3) rotations, (B, 4) unit quaternions ``(w, x, y, z)`` or
        ``(d_g, d_r)`` pairs of (B, 3); ``symmetry``: one Scan2CAD label or B labels (default none).

    Example:
        >>> import math
        >>> from geometry.rotations import rotation_about_y
        >>> metric = RotationError(degrees=True)
        >>> metric.update(rotation_about_y(torch.tensor([math.pi / 2])), torch.eye(3)[None])
        >>> metric.update(rotation_about_y(torch.tensor([math.pi / 2])), torch.eye(3)[None],
        ...               symmetry=["__SYM_ROTATE_UP_4"])
        >>> metric.compute().round(decimals=3)  # (90° + 0°) / 2
        tensor(45.)
    """

    error_sum: torch.Tensor
    error_values: list[torch.Tensor]

    def __init__(self, degrees: bool = False, reduction: Reduction = "mean", **kwargs: Any):
        super().__init__({"error": ()}, reduction, **kwargs)
        self.degrees = degrees

    def update(
        self, preds: RotationInput, target: RotationInput, symmetry: SymmetryInput = None
    ) -> None:
        """Add a batch of rotations (shapes in the class docstring)."""
        self._accumulate(
            error=rotation_error(preds, target, symmetry, self.degrees, reduction="none")
        )

    def compute(self) -> torch.Tensor:
        """The reduced error: a scalar, or (N,) for ``reduction="none"``."""
        return self._reduced("error")
