"""torchmetrics ``Metric``s of the paper's evaluation (functional forms in
``metrics.functional``)."""

from metrics.alignment import AlignmentAccuracy
from metrics.chamfer import ChamferDistance
from metrics.rotation import RotationError
from metrics.scale import ScaleError
from metrics.translation import TranslationError

__all__ = [
    "AlignmentAccuracy",
    "ChamferDistance",
    "RotationError",
    "ScaleError",
    "TranslationError",
]
