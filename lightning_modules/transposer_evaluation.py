"""TransPoser's evaluation metrics, per iteration t = 0 … T (0 = the initial estimate), in the
paper's units.

T = translation MSE (×10⁻²), R = symmetry-aware Riemannian distance (×10⁻¹ rad), S = squared Chamfer
distance of the estimated shape to the true mesh in the canonical frame (×10⁻³); the latent error is
the mean squared error of the estimated latent to the true one (raw units), for items that have one.
Every table is a :class:`metrics.per_iteration.PerIteration` of the project's metrics, synced across
processes.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn
from torchmetrics import MeanMetric, SumMetric

from geometry.rotations import SYMMETRY_LABELS
from lightning_modules.error_distributions import METRIC_SCALES, ErrorDistributions
from metrics.per_iteration import PerIteration
from metrics.rotation import RotationError
from metrics.translation import TranslationError
from networks.estimate import Estimate
from networks.transposer import view_attention


def batch_symmetry_labels(batch: dict[str, torch.Tensor]) -> list[str]:
    """The B Scan2CAD symmetry labels of a batch's ``symmetry`` codes."""
    return [SYMMETRY_LABELS[int(code)] for code in batch["symmetry"]]


def _pose_updates(
    errors: nn.ModuleDict, estimates: list[Estimate], batch: dict[str, torch.Tensor]
) -> None:
    labels = batch_symmetry_labels(batch)
    for t, estimate in enumerate(estimates):
        errors["T"].update(t, estimate.p, batch["translation"])
        errors["R"].update(t, estimate.rotation(), batch["rotation"], labels)


def _latent_updates(
    latent_error: PerIteration, estimates: list[Estimate], latent: torch.Tensor, known: torch.Tensor
) -> None:
    for t, estimate in enumerate(estimates):
        latent_error.update(t, (estimate.z - latent)[known].pow(2).mean(-1))


class LatentSteps(nn.Module):
    """Per iteration t = 1 … T: the mean length of the latent step Δz_t = z_t − z_{t−1} and the mean
    cosine between Δz_t and the direction to the truth, z_true − z_{t−1} (1: straight at it, 0:
    blind, < 0: away; steps of length 0 are left out of the cosine). Diagnoses whether the latent
    update is learned."""

    def __init__(self, iterations: int):
        super().__init__()
        self.norm = PerIteration(MeanMetric, iterations)
        self.cosine = PerIteration(MeanMetric, iterations)

    def update(self, estimates: list[Estimate], latent: torch.Tensor, known: torch.Tensor) -> None:
        for t in range(1, len(estimates)):
            before = estimates[t - 1].z[known]
            step, wanted = estimates[t].z[known] - before, latent[known] - before
            self.norm.update(t - 1, step.norm(dim=-1))
            moved = step.norm(dim=-1) > 0
            self.cosine.update(
                t - 1, nn.functional.cosine_similarity(step[moved], wanted[moved], dim=-1)
            )

    def summary(self) -> dict[str, list[float]]:
        """``{"latent_step_norm_per_iteration", "latent_step_cosine_per_iteration"}`` (iterations 1
        … T), then reset."""
        result = {
            "latent_step_norm_per_iteration": self.norm.compute().tolist(),
            "latent_step_cosine_per_iteration": self.cosine.compute().tolist(),
        }
        self.norm.reset()
        self.cosine.reset()
        return result


def curves(errors: nn.ModuleDict) -> dict[str, list[float]]:
    """``{name: per-iteration values}`` in the paper's units (:data:`METRIC_SCALES`)."""
    return {
        name: [value / METRIC_SCALES[name] for value in metric.compute().tolist()]
        for name, metric in errors.items()
    }


class TransPoserEvaluation(nn.Module):
    """The validation and test metrics of
    :class:`lightning_modules.transposer_module.TransPoserModule`.

    Args:
        iterations: T. views_every: a view is added every this many iterations (so at most
            ``1 + (T − 1) // views_every`` views are used, the attention table's width).
        refined_estimates: estimates the test appends after the last iteration's (1 with the pose
            refinement, :mod:`estimation.pose_refinement`): the test's per-iteration errors have T +
            1 + this many entries.
    """

    def __init__(self, iterations: int, views_every: int, refined_estimates: int = 0):
        super().__init__()
        steps, test_steps = iterations + 1, iterations + 1 + refined_estimates
        self.max_views = 1 + (iterations - 1) // views_every
        self.val_errors = nn.ModuleDict(
            {"T": PerIteration(TranslationError, steps), "R": PerIteration(RotationError, steps)}
        )
        self.val_loss = MeanMetric()
        self.val_distributions = ErrorDistributions(steps)
        self.val_latent_error = PerIteration(MeanMetric, steps)
        self.val_latent_steps = LatentSteps(iterations)
        self.test_errors = nn.ModuleDict(
            {
                "T": PerIteration(TranslationError, test_steps),
                "R": PerIteration(RotationError, test_steps),
                "S": PerIteration(MeanMetric, test_steps),
            }
        )
        self.test_attention = PerIteration(
            lambda: PerIteration(MeanMetric, self.max_views), iterations
        )
        self.test_distributions = ErrorDistributions(test_steps, with_shape=True)
        # S values dropped: DeepDDF drew no surface
        self.test_shape_missing = PerIteration(SumMetric, test_steps)
        self.test_shape_floor = MeanMetric()  # S of the true latents, for test items that have one
        self.test_latent_error = PerIteration(MeanMetric, test_steps)
        self.test_latent_steps = LatentSteps(test_steps - 1)
        self.attention_example: tuple[np.ndarray, np.ndarray] | None = None

    # ------------------------------------------------------------------------------------
    # validation

    def update_validation(
        self,
        estimates: list[Estimate],
        batch: dict[str, torch.Tensor],
        latent: torch.Tensor,
        loss: torch.Tensor,
    ) -> None:
        """One batch: the T + 1 estimates, the batch, the (B, Z) true latents and the summed loss (a
        mean over the batch's trajectories, so weighted by B: the epoch's value does not depend on
        how the trajectories were batched or split over processes)."""
        self.val_loss.update(loss, weight=len(latent))
        _pose_updates(self.val_errors, estimates, batch)
        self.val_distributions.update(estimates, batch, batch_symmetry_labels(batch))
        every = torch.ones(len(latent), dtype=torch.bool, device=latent.device)
        _latent_updates(self.val_latent_error, estimates, latent, every)
        self.val_latent_steps.update(estimates, latent, every)

    def validation_summary(self) -> dict:
        """``{"loss", "per_iteration": {"T", "R"}, "latent_mse_per_iteration"}``, the medians and
        success rates (:class:`~lightning_modules.error_distributions.ErrorDistributions`) and the
        latent steps (:class:`LatentSteps`), then reset."""
        summary = {
            "loss": float(self.val_loss.compute()),
            "per_iteration": curves(self.val_errors),
            **self.val_distributions.summary(),
            "latent_mse_per_iteration": self.val_latent_error.compute().tolist(),
            **self.val_latent_steps.summary(),
        }
        for metric in (self.val_loss, *self.val_errors.values(), self.val_latent_error):
            metric.reset()
        return summary

    # ------------------------------------------------------------------------------------ test

    def update_test(
        self,
        estimates: list[Estimate],
        shape_errors: list[torch.Tensor],
        batch: dict[str, torch.Tensor],
        target: dict[str, torch.Tensor],
        floor: torch.Tensor | None,
        score: torch.Tensor | None = None,
    ) -> None:
        """One batch: the T + 1 estimates, their (B,) shape errors (NaN: no surface; dropped), the
        target, the (B,) S of the true latents (None when no item has one) and the final estimates'
        (B,) scores."""
        _pose_updates(self.test_errors, estimates, batch)
        self.test_distributions.update(
            estimates, batch, batch_symmetry_labels(batch), shape_errors, score
        )
        for t, errors in enumerate(shape_errors):
            finite = torch.isfinite(errors)
            self.test_errors["S"].update(t, errors[finite])
            self.test_shape_missing.update(t, (~finite).sum())
        known = target["has_latent"]
        # the floor of S (DeepDDF's own shape for the true latent) and the latent's error
        if floor is not None:
            self.test_shape_floor.update(floor[known & torch.isfinite(floor)])
            _latent_updates(self.test_latent_error, estimates, target["latent"], known)
            self.test_latent_steps.update(estimates, target["latent"], known)

    def update_attention(
        self, attention: list[torch.Tensor | None], valid: torch.Tensor, depth: torch.Tensor
    ) -> None:
        """Accumulate the per-view attention of every iteration (``valid`` (B, K) views); keep the
        first trajectory (its (B, K, H, W) ``depth``) as the figure's example."""
        if attention[0] is None:  # the baseline has no attention
            return
        per_view = torch.stack([view_attention(a) for a in attention], dim=1)  # (B, T, K)
        views = min(per_view.shape[2], self.max_views)
        for t in range(per_view.shape[1]):
            for k in range(views):
                self.test_attention.update(t, k, per_view[valid[:, k], t, k])
        if self.attention_example is None:
            self.attention_example = (
                depth[0, :views].float().cpu().numpy(),
                per_view[0, :, :views].float().cpu().numpy(),
            )

    def test_summary(self) -> dict:
        """``{"per_iteration": {"T", "R", "S"}, "S_missing_per_iteration"}`` (trajectories left out
        of S because DeepDDF drew no surface for their latent: counted, not hidden), the medians and
        success rates (:class:`~lightning_modules.error_distributions.ErrorDistributions`) plus,
        when measured, ``S_true_latent``, ``S_gap_closed_per_iteration`` ((S₀ − S_t) / (S₀ −
        S_true), from the means), ``latent_mse_per_iteration``, the latent steps
        (:class:`LatentSteps`) and ``attention_per_iteration``; then reset."""
        summary = {
            "per_iteration": curves(self.test_errors),
            **self.test_distributions.summary(),
            "S_missing_per_iteration": [
                0 if math.isnan(n) else int(n) for n in self.test_shape_missing.compute().tolist()
            ],
        }
        if self.test_shape_floor.update_called:
            summary["S_true_latent"] = float(self.test_shape_floor.compute()) / METRIC_SCALES["S"]
            shape = summary["per_iteration"]["S"]
            gap = shape[0] - summary["S_true_latent"]
            summary["S_gap_closed_per_iteration"] = [
                (shape[0] - s) / gap if gap > 0 else math.nan for s in shape
            ]
            summary["latent_mse_per_iteration"] = self.test_latent_error.compute().tolist()
            summary.update(self.test_latent_steps.summary())
        if self.attention_example is not None:
            views = self.attention_example[0].shape[0]
            summary["attention_per_iteration"] = self.test_attention.compute()[:, :views].tolist()
        for metric in (
            *self.test_errors.values(),
            self.test_attention,
            self.test_shape_missing,
            self.test_shape_floor,
            self.test_latent_error,
        ):
            metric.reset()
        return summary
