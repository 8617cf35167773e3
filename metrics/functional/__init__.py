"""Functional forms of the metrics: plain functions of tensors (see ``metrics`` for the Metric
classes)."""

from metrics.functional.alignment import (
    SCAN2CAD_CLASS_NAMES,
    SCAN2CAD_CLASSES,
    SCAN2CAD_THRESHOLDS,
    AlignmentThresholds,
    accuracy_from_counts,
    alignment_accuracy,
    alignment_counts,
    alignment_errors,
    scan2cad_class,
    scan2cad_rotation_error,
)
from metrics.functional.chamfer import (
    bidirectional_distances,
    chamfer_distance,
    f_score,
    nearest_neighbor_distance,
)
from metrics.functional.rotation import as_rotation_matrix, rotation_error
from metrics.functional.scale import scale_error
from metrics.functional.translation import translation_error

__all__ = [
    "SCAN2CAD_CLASSES",
    "SCAN2CAD_CLASS_NAMES",
    "SCAN2CAD_THRESHOLDS",
    "AlignmentThresholds",
    "accuracy_from_counts",
    "alignment_accuracy",
    "alignment_counts",
    "alignment_errors",
    "as_rotation_matrix",
    "bidirectional_distances",
    "chamfer_distance",
    "f_score",
    "nearest_neighbor_distance",
    "rotation_error",
    "scale_error",
    "scan2cad_class",
    "scan2cad_rotation_error",
    "translation_error",
]
