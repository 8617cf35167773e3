"""Shape accuracy for the paper's Table 4: the project's stand-in, **not** ELLIPSDF's definition.

**What was looked for.** The paper's Table 4 reports "accuracy of shape estimation" on ScanNet per
class (ELLIPSDF: cabinet 91.0, chair 90.6, display 96.9, table 77.3, class average 89.0; TransPoser:
92.4, 98.5, 93.8, 92.4, average 94.3; both averages are the means of the four columns) and says only
that it follows ELLIPSDF (Shan, Feng, Jau, Atanasov, ICCV 2021, arXiv 2108.00355) in using the
ground-truth object poses, shapes and masks from Scan2CAD; it also says that ELLIPSDF's exact
instances were not available from its authors. ELLIPSDF published no code that could be found, and
of its paper only the abstract and introduction were at hand (the ar5iv copy), not the section that
defines the shape metric. **So the definition (distance, threshold, what is counted) could not be
found, and nothing here should be read as reproducing ELLIPSDF's or the paper's 89.0 / 94.3.**

**The stand-in.** Per object, with the predicted and the ground-truth surface point clouds both in
scan coordinates, in metres (the estimate's shape placed by its estimated pose, the Scan2CAD CAD
model by its annotated one, so a pose error also counts against the shape):

- Chamfer distance ``CD = mean_p min_g ‖p − g‖ + mean_g min_p ‖g − p‖`` (Euclidean, not squared,
  summed over the two directions, not normalised: metres);
- F-score at ``τ`` = 0.05 m (``metrics.functional.chamfer``'s precision / recall of the points
  within ``τ`` of the other cloud, harmonic mean). Why 5 cm: it is the threshold at which ScanNet
  scene reconstructions are commonly scored (Atlas, ECCV 2020, and NeuralRecon, CVPR 2021, report
  precision, recall and F-score at 5 cm; recalled from those papers, not re-checked in a stored
  copy), it is of the order of the depth noise at indoor range, and a quarter of Scan2CAD's 0.2 m
  translation threshold;
- the object is **accurate** when ``F ≥ 0.5`` (``ShapeThresholds.f_score``), i.e. at least half of
  the points, in the sense of the harmonic mean, are within 5 cm of the other shape.

Shape accuracy is then reported as the alignment accuracy is (``metrics.functional.alignment``): per
benchmark class, class average over the classes with objects (``other`` included) and instance
average. The nearest-neighbour search is ``metrics.functional.chamfer``'s exact one.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from metrics.functional.alignment import (
    SCAN2CAD_CLASS_NAMES,
    ClassInput,
    accuracy_from_counts,
    class_indices,
)
from metrics.functional.chamfer import (
    DEFAULT_CHUNK_SIZE,
    PointsInput,
    Search,
    bidirectional_distances,
    chamfer_from_distances,
    f_score_from_distances,
)


@dataclass(frozen=True)
class ShapeThresholds:
    """The stand-in's thresholds: ``distance`` τ of the F-score in metres, the ``f_score`` an
    accurate object reaches (inclusive)."""

    distance: float = 0.05
    f_score: float = 0.5

    def __post_init__(self) -> None:
        if not self.distance > 0 or not 0 <= self.f_score <= 1:
            raise ValueError(
                f"expected distance > 0 and f_score in [0, 1], got {self.distance}, {self.f_score}"
            )


SHAPE_THRESHOLDS = ShapeThresholds()
"""τ = 0.05 m, F ≥ 0.5 (module docstring)."""


def shape_errors(
    preds: PointsInput,
    target: PointsInput,
    distance: float = SHAPE_THRESHOLDS.distance,
    *,
    preds_lengths: torch.Tensor | None = None,
    target_lengths: torch.Tensor | None = None,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    search: Search = "auto",
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-object Chamfer distance and F-score at ``distance`` of clouds in metres (module
    docstring).

    Args:
        preds, target: B clouds each in scan coordinates (metres): lists of (N_i, 3) tensors or
            padded (B, N, 3) tensors with ``preds_lengths`` / ``target_lengths`` (B,).
        distance: the F-score's τ in metres.
        chunk_size, search: as in :func:`metrics.functional.chamfer.bidirectional_distances`.

    Returns:
        ``(chamfer (B,) in metres, f_score (B,) in [0, 1])``.

    Example:
        >>> target = [torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])]
        >>> chamfer, f = shape_errors([target[0] + torch.tensor([0.0, 0.03, 0.0])], target)
        >>> round(float(chamfer[0]), 6), float(f[0])  # 3 cm each way; within 5 cm
        (0.06, 1.0)
    """
    pairs = bidirectional_distances(
        preds,
        target,
        preds_lengths=preds_lengths,
        target_lengths=target_lengths,
        normalize=False,
        chunk_size=chunk_size,
        search=search,
    )
    chamfer = torch.stack([chamfer_from_distances(pair, squared=False) for pair in pairs])
    f_score = torch.stack([f_score_from_distances(pair, distance) for pair in pairs])
    return chamfer, f_score


def shape_counts(
    f_score: torch.Tensor, classes: ClassInput, thresholds: ShapeThresholds = SHAPE_THRESHOLDS
) -> tuple[torch.Tensor, torch.Tensor]:
    """Accurate and total objects per class from (B,) F-scores: two (C,) long tensors, C = 9, in
    ``SCAN2CAD_CLASS_NAMES`` order. The F-scores must be at ``thresholds.distance``."""
    index = class_indices(classes, len(f_score)).to(f_score.device)
    size = len(SCAN2CAD_CLASS_NAMES)
    accurate = f_score >= thresholds.f_score
    return torch.bincount(index[accurate], minlength=size), torch.bincount(index, minlength=size)


def shape_accuracy(
    preds: PointsInput,
    target: PointsInput,
    classes: ClassInput,
    thresholds: ShapeThresholds = SHAPE_THRESHOLDS,
    *,
    preds_lengths: torch.Tensor | None = None,
    target_lengths: torch.Tensor | None = None,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    search: Search = "auto",
) -> dict[str, torch.Tensor]:
    """The stand-in shape accuracy of paired clouds (module docstring), as fractions.

    Args:
        preds, target, preds_lengths, target_lengths, chunk_size, search: as in
            :func:`shape_errors`.
        classes: B ShapeNet synset ids or (B,) indices into ``SCAN2CAD_CLASS_NAMES``.
        thresholds: τ and the F-score an accurate object reaches.

    Returns:
        ``{"class_average", "instance_average", "per_class" (C,)}`` as ``accuracy_from_counts``: NaN
        for classes without objects, which the class average leaves out.

    Example:
        >>> target = [torch.zeros(1, 3), torch.zeros(1, 3)]
        >>> preds = [torch.tensor([[0.0, 0.0, 0.04]]), torch.tensor([[0.0, 0.0, 0.06]])]
        >>> # the chair within 5 cm
        >>> result = shape_accuracy(preds, target, ["03001627", "04379243"])
        >>> float(result["class_average"]), float(result["instance_average"])
        (0.5, 0.5)
    """
    _, f_score = shape_errors(
        preds,
        target,
        thresholds.distance,
        preds_lengths=preds_lengths,
        target_lengths=target_lengths,
        chunk_size=chunk_size,
        search=search,
    )
    return accuracy_from_counts(*shape_counts(f_score, classes, thresholds))
