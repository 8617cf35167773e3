"""Per-iteration error distributions of TransPoser's estimates: medians and success rates beside the
means.

A mean hides what a user meets: an estimator that leaves half its trajectories at the truth and
sends the other half 180° away has the mean error of one that is 90° off everywhere. Per iteration t
= 0 … T this keeps every trajectory's error (torchmetrics states concatenated across processes) and
reports

* ``median_per_iteration``: the median of T (the per-trajectory translation MSE, ×10⁻²), R (the
  symmetry-aware rotation error, ×10⁻¹ rad) and, at test, S (the Chamfer distance, ×10⁻³): the units
  of ``per_iteration``;
* ``success_per_iteration``: the fraction of trajectories with R within 5°, 15°, 30° and with the
  translation's Euclidean error within 2 cm and 5 cm (:data:`SUCCESS_THRESHOLDS`);
* given each final estimate's score (:mod:`estimation.estimate_score`), ``score_auroc`` and
  ``score_calibration`` (:func:`metrics.functional.score_calibration.score_calibration`) for the
  success :data:`SCORED_SUCCESS` of the final estimate, and ``score_auroc_coarse``: the AUROC for
  :data:`COARSE_SUCCESS` (is the estimate turned grossly wrong?).
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torchmetrics import CatMetric

from metrics.functional.score_calibration import score_calibration
from metrics.per_iteration import PerIteration
from metrics.rotation import RotationError
from metrics.translation import TranslationError
from networks.estimate import Estimate

SUCCESS_THRESHOLDS = {
    "R_within_5deg": ("R", math.radians(5.0)),
    "R_within_15deg": ("R", math.radians(15.0)),
    "R_within_30deg": ("R", math.radians(30.0)),
    "t_within_2cm": ("t", 0.02),
    "t_within_5cm": ("t", 0.05),
}
"""Success rate name → (quantity, threshold): R the rotation error in radians, t the Euclidean
translation error in metres (the world frame's units)."""

SCORED_SUCCESS = ("R_within_15deg", "t_within_5cm")
"""The success a score is calibrated for: the final estimate within both (a pose a robot can
use)."""

COARSE_SUCCESS = "R_within_30deg"
"""The coarse success: the rotation within 30°, whatever the translation (a coarse failure, a chair
turned the wrong way, is what a robot must not act on)."""

METRIC_SCALES = {"T": 1e-2, "R": 1e-1, "S": 1e-3}
"""The paper's reporting units: values are divided by these (T ×10⁻², R ×10⁻¹, S ×10⁻³); the means
of :mod:`lightning_modules.transposer_evaluation` and the medians here alike."""


def rotation_degrees(reported: float) -> float:
    """A rotation error in the reporting unit (×10⁻¹ rad, :data:`METRIC_SCALES`) in degrees."""
    return math.degrees(reported * METRIC_SCALES["R"])


def _values(metric: PerIteration) -> list[torch.Tensor]:
    return [
        m.compute().flatten().cpu() if m.update_called else torch.empty(0) for m in metric.metrics
    ]


def _median(values: torch.Tensor) -> float:
    """The median of the finite values (NaN when there is none); for an even count the mean of the
    two middle values (``numpy.median``'s convention)."""
    values = values[torch.isfinite(values)].double()
    return float(values.quantile(0.5)) if len(values) else math.nan


def _fraction(values: torch.Tensor, threshold: float) -> float:
    return float((values <= threshold).double().mean()) if len(values) else math.nan


class ErrorDistributions(nn.Module):
    """Every trajectory's T, R, t (and S) per iteration, for medians and success rates.

    Args:
        steps: T + 1 (the initial estimate and each iteration's).
        with_shape: also keep S (test).
    """

    def __init__(self, steps: int, with_shape: bool = False):
        super().__init__()
        self.errors = nn.ModuleDict(
            {
                "T": PerIteration(lambda: TranslationError(kind="mse", reduction="none"), steps),
                "t": PerIteration(
                    lambda: TranslationError(kind="euclidean", reduction="none"), steps
                ),
                "R": PerIteration(lambda: RotationError(reduction="none"), steps),
            }
        )
        if with_shape:
            self.errors["S"] = PerIteration(CatMetric, steps)
        self.score = CatMetric()  # the final estimates' scores, in the order of the errors' values

    def update(
        self,
        estimates: list[Estimate],
        batch: dict[str, torch.Tensor],
        symmetry: list[str],
        shape_errors: list[torch.Tensor] | None = None,
        score: torch.Tensor | None = None,
    ) -> None:
        """One batch: the T + 1 estimates, the batch's true ``translation`` and ``rotation``, the B
        symmetry labels, with ``with_shape`` the T + 1 (B,) shape errors (NaN: no surface; left out
        of S) and the final estimates' (B,) ``score`` (if given for one batch, give it for every
        batch)."""
        if score is not None:
            self.score.update(score.detach().double())
        for t, estimate in enumerate(estimates):
            self.errors["T"].update(t, estimate.p, batch["translation"])
            self.errors["t"].update(t, estimate.p, batch["translation"])
            self.errors["R"].update(t, estimate.rotation(), batch["rotation"], symmetry)
            if shape_errors is not None and "S" in self.errors:
                finite = shape_errors[t][torch.isfinite(shape_errors[t])]
                if len(finite):
                    self.errors["S"].update(t, finite)

    def summary(self) -> dict:
        """``{"median_per_iteration": {T, R[, S]}, "success_per_iteration": {name: per-iteration
        fractions}}`` and, when scores were given, ``score_auroc``, ``score_calibration`` and
        ``score_auroc_coarse``; then reset."""
        values = {name: _values(metric) for name, metric in self.errors.items()}
        medians = {
            name: [_median(v) / METRIC_SCALES[name] for v in values[name]]
            for name in ("T", "R", "S")
            if name in values
        }
        success = {
            name: [_fraction(v, threshold) for v in values[quantity]]
            for name, (quantity, threshold) in SUCCESS_THRESHOLDS.items()
        }
        result = {"median_per_iteration": medians, "success_per_iteration": success}
        if self.score.update_called:
            final = torch.ones_like(values["R"][-1], dtype=torch.bool)
            for name in SCORED_SUCCESS:
                quantity, threshold = SUCCESS_THRESHOLDS[name]
                final &= values[quantity][-1] <= threshold
            score = self.score.compute().flatten().cpu()  # gathered once (every process's scores)
            calibration = score_calibration(score, final)
            coarse = values["R"][-1] <= SUCCESS_THRESHOLDS[COARSE_SUCCESS][1]
            result.update(
                score_auroc=calibration["auroc"],
                score_calibration={"success": " and ".join(SCORED_SUCCESS), **calibration},
                score_auroc_coarse=score_calibration(score, coarse)["auroc"],
            )
        for metric in (*self.errors.values(), self.score):
            metric.reset()
        return result
