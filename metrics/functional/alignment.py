"""Scan2CAD alignment accuracy: thresholds on translation, rotation and scale error, per class.

An alignment counts ("fits") when its translation error ``‖t − t_gt‖ ≤ 0.20`` m, its symmetry-aware
rotation error ``≤ 20°`` and its scale error ``100 · |mean(s / s_gt) − 1| ≤ 20`` %. Accuracy is
reported per benchmark class (the top-8 ShapeNet synsets of Scan2CAD, everything else ``"other"``),
as the class average (mean of the per-class accuracies, ``"other"`` included, classes without ground
truth left out) and as the instance average (fitting / all).

The functions here pair each prediction with its own ground truth (the paper's ScanNet setting,
where the object is given). The benchmark's matching of unpaired predictions is
``metrics.scan2cad_benchmark``; its quaternion rotation error, quirks included, is
:func:`scan2cad_rotation_error`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import torch

from geometry.rotations import SYMMETRY_ORDERS
from metrics.functional._common import check_finite
from metrics.functional.rotation import (
    RotationInput,
    SymmetryInput,
    per_symmetry,
    rotation_error,
    symmetry_labels,
)
from metrics.functional.scale import scale_error
from metrics.functional.translation import translation_error

SCAN2CAD_CLASSES = {
    "02808440": "bathtub",
    "02871439": "bookshelf",
    "02933112": "cabinet",
    "03001627": "chair",
    "03211117": "display",
    "04256520": "sofa",
    "04379243": "table",
    "02747177": "trashbin",
}
"""The benchmark's classes: ShapeNet synset id (8 digits, leading zero kept) → name."""

OTHER_CLASS = "other"
SCAN2CAD_CLASS_NAMES = (*sorted(SCAN2CAD_CLASSES.values()), OTHER_CLASS)
"""Index order of per-class results: the eight names alphabetically, then ``"other"``."""

ClassInput = Sequence[str] | torch.Tensor
"""ShapeNet synset ids (one string per sample) or (B,) indices into ``SCAN2CAD_CLASS_NAMES``."""


@dataclass(frozen=True)
class AlignmentThresholds:
    """Scan2CAD's thresholds: translation in metres, rotation in degrees, scale error in percent."""

    translation: float = 0.2
    rotation: float = 20.0
    scale: float = 20.0

    def fits(
        self,
        translation_error: torch.Tensor,
        rotation_error: torch.Tensor,
        scale_error: torch.Tensor,
    ) -> torch.Tensor:
        """(B,) booleans: every error within its threshold (inclusive)."""
        return (
            (translation_error <= self.translation)
            & (rotation_error <= self.rotation)
            & (scale_error <= self.scale)
        )


SCAN2CAD_THRESHOLDS = AlignmentThresholds()
"""The benchmark's thresholds: 0.2 m, 20°, 20 %."""


def scan2cad_class(catid: str) -> str:
    """Benchmark class name of a ShapeNet synset id (``"other"`` outside the top 8)."""
    return SCAN2CAD_CLASSES.get(catid, OTHER_CLASS)


def class_indices(classes: ClassInput, batch_size: int) -> torch.Tensor:
    """(B,) long indices into ``SCAN2CAD_CLASS_NAMES`` from synset ids or indices (checked)."""
    if isinstance(classes, torch.Tensor):
        index = classes.long()
        if (index < 0).any() or (index >= len(SCAN2CAD_CLASS_NAMES)).any():
            raise ValueError(f"class indices must be in [0, {len(SCAN2CAD_CLASS_NAMES)})")
    else:
        index = torch.tensor(
            [SCAN2CAD_CLASS_NAMES.index(scan2cad_class(c)) for c in classes], dtype=torch.long
        )
    if index.shape != (batch_size,):
        raise ValueError(
            f"expected {batch_size} classes, one per sample, got shape {tuple(index.shape)}"
        )
    return index


def _pose_part(
    pose: Mapping[str, torch.Tensor | RotationInput], key: str, name: str
) -> torch.Tensor:
    """``pose[key]``, or a ``ValueError`` naming the missing key."""
    if key not in pose:
        raise ValueError(
            f"{name} pose has no {key!r}; expected keys 'translation', 'rotation', 'scale'"
        )
    return pose[key]


def alignment_errors(
    preds: Mapping[str, torch.Tensor | RotationInput],
    target: Mapping[str, torch.Tensor | RotationInput],
    symmetry: SymmetryInput = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-sample Scan2CAD errors of paired 9-DoF poses.

    Args:
        preds, target: mappings with ``"translation"`` (B, 3), ``"rotation"`` (any
            :data:`~metrics.functional.rotation.RotationInput`) and ``"scale"`` (B, 3).
        symmetry: Scan2CAD label(s) of the objects.

    Returns:
        ``(translation error (B,) in the input's units, rotation error (B,) in degrees, scale error
        (B,) in percent)``; the rotation error is exact for ``__SYM_ROTATE_UP_INF`` (see
        ``rotation_error``).
    """
    return (
        translation_error(
            _pose_part(preds, "translation", "preds"),
            _pose_part(target, "translation", "target"),
            kind="euclidean",
            reduction="none",
        ),
        rotation_error(
            _pose_part(preds, "rotation", "preds"),
            _pose_part(target, "rotation", "target"),
            symmetry,
            degrees=True,
            reduction="none",
        ),
        scale_error(
            _pose_part(preds, "scale", "preds"),
            _pose_part(target, "scale", "target"),
            reduction="none",
        ),
    )


def alignment_counts(
    preds: Mapping[str, torch.Tensor | RotationInput],
    target: Mapping[str, torch.Tensor | RotationInput],
    classes: ClassInput,
    symmetry: SymmetryInput = None,
    thresholds: AlignmentThresholds = SCAN2CAD_THRESHOLDS,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Fitting and total alignments per class: two (C,) long tensors, C =
    len(SCAN2CAD_CLASS_NAMES)."""
    fits = thresholds.fits(*alignment_errors(preds, target, symmetry))
    index = class_indices(classes, len(fits)).to(fits.device)
    size = len(SCAN2CAD_CLASS_NAMES)
    return torch.bincount(index[fits], minlength=size), torch.bincount(index, minlength=size)


def accuracy_from_counts(good: torch.Tensor, total: torch.Tensor) -> dict[str, torch.Tensor]:
    """Per-class, class-average and instance-average accuracy (fractions) from (C,) counts.

    Returns:
        ``{"class_average": scalar, "instance_average": scalar, "per_class": (C,)}``; classes
        without ground truth are NaN in ``per_class`` and left out of the class average.
    """
    good, total = good.double(), total.double()
    has_data = total > 0
    per_class = torch.where(has_data, good / total.clamp_min(1), torch.nan)
    return {
        "class_average": per_class[has_data].mean(),  # NaN without any ground truth
        "instance_average": good.sum() / total.sum(),
        "per_class": per_class,
    }


def alignment_accuracy(
    preds: Mapping[str, torch.Tensor | RotationInput],
    target: Mapping[str, torch.Tensor | RotationInput],
    classes: ClassInput,
    symmetry: SymmetryInput = None,
    thresholds: AlignmentThresholds = SCAN2CAD_THRESHOLDS,
) -> dict[str, torch.Tensor]:
    """Scan2CAD alignment accuracy of paired predictions (module docstring), as fractions.

    Args:
        preds, target: poses as in :func:`alignment_errors`; translations in metres.
        classes: ShapeNet synset ids or class indices (B,).
        symmetry: Scan2CAD label(s) of the objects.
        thresholds: the fit thresholds (Scan2CAD's by default).

    Returns:
        ``{"class_average", "instance_average", "per_class" (C,) in SCAN2CAD_CLASS_NAMES order}``.

    Example:
        >>> preds = {"translation": torch.tensor([[0.1, 0.0, 0.0], [0.3, 0.0, 0.0]]),
        ...          "rotation": torch.eye(3).expand(2, 3, 3), "scale": torch.ones(2, 3)}
        >>> target = {"translation": torch.zeros(2, 3), "rotation": torch.eye(3).expand(2, 3, 3),
        ...           "scale": torch.ones(2, 3)}
        >>> # the chair fits, the table does not
        >>> result = alignment_accuracy(preds, target, ["03001627", "04379243"])
        >>> float(result["class_average"]), float(result["instance_average"])
        (0.5, 0.5)
    """
    return accuracy_from_counts(*alignment_counts(preds, target, classes, symmetry, thresholds))


def _turned_about_up(quaternion: torch.Tensor, angles: torch.Tensor) -> torch.Tensor:
    """``q · rot_y(θ)`` as quaternions: (B, 4) ``(w, x, y, z)`` and (M,) angles → (B, M, 4)."""
    c, s = torch.cos(angles / 2), torch.sin(angles / 2)  # rot_y(θ) = (c, 0, s, 0)
    w, x, y, z = (quaternion[:, None, i] for i in range(4))
    return torch.stack([w * c - y * s, x * c - z * s, w * s + y * c, x * s + z * c], dim=-1)


def _quaternion_angle(
    preds: torch.Tensor, target: torch.Tensor, label: str, inf_steps: int
) -> torch.Tensor:
    """Scan2CAD's ``min_k 2·acos|⟨q, q_gt·rot_y(2πk/m)⟩|`` in radians; an acos domain error counts
    0."""
    order = SYMMETRY_ORDERS[label] or inf_steps
    angles = torch.arange(order, dtype=target.dtype, device=target.device) * (2 * math.pi / order)
    dot = (preds[:, None] * _turned_about_up(target, angles)).sum(-1).abs()
    angle = torch.where(dot > 1.0, torch.zeros_like(dot), 2.0 * torch.acos(dot.clamp(max=1.0)))
    return angle.amin(-1)


def scan2cad_rotation_error(
    preds: torch.Tensor, target: torch.Tensor, symmetry: SymmetryInput = None, inf_steps: int = 36
) -> torch.Tensor:
    """The Scan2CAD benchmark's rotation error in degrees, reproducing its reference script's
    quirks.

    ``min_k 2·acos|⟨q, q_gt · rot_y(2πk/m)⟩|`` with m = 1, 2, 4 for the symmetry and ``inf_steps``
    (36) samples for ``__SYM_ROTATE_UP_INF``. The predicted quaternion is used as given, **not
    normalised**, and a dot product above 1 (outside acos's domain) counts as zero error, as in the
    reference. For the exact geodesic error use :func:`~metrics.functional.rotation.rotation_error`.

    Args:
        preds: (B, 4) predicted quaternions ``(w, x, y, z)`` as written in the prediction file.
        target: (B, 4) ground-truth unit quaternions ``(w, x, y, z)`` (of the decomposed ground
            truth).
        symmetry: Scan2CAD label(s) of the predicted CAD models.
        inf_steps: number of samples of the continuous symmetry.

    Example:
        >>> target = torch.tensor([[1.0, 0.0, 0.0, 0.0]]).expand(2, 4)
        >>> preds = torch.tensor([[0.5, 0.0, 0.0, 0.0], [2.0, 0.0, 0.0, 0.0]])  # both the identity
        >>> # a norm of 0.5 gives 120°; 2 counts as 0
        >>> scan2cad_rotation_error(preds, target).round()
        tensor([120.,   0.])
    """
    if preds.ndim != 2 or preds.shape[-1] != 4 or target.shape != preds.shape:
        raise ValueError(
            f"expected two (B, 4) quaternion tensors, got {tuple(preds.shape)} and "
            f"{tuple(target.shape)}"
        )
    check_finite(preds, "preds quaternion")
    check_finite(target, "target quaternion")
    labels = symmetry_labels(symmetry, len(preds))
    angles = per_symmetry(
        lambda p, t, label: _quaternion_angle(p, t, label, inf_steps),
        preds.to(target.dtype),
        target,
        labels,
    )
    return angles * (180.0 / math.pi)
