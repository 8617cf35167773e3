"""Estimators: what turns each trajectory's H initial estimates into its best-scored result over its
views.

The evaluation module (:class:`lightning_modules.transposer_module.TransPoserModule`, and the
modules built on it) runs whichever :class:`Estimator` it is given in ``test`` and ``predict``, so
the learned optimiser and the classical ones share the starts, the view schedule, the score and
every report:

- :class:`LearnedEstimator`: TransPoser or the Ma-et-al. baseline (:mod:`estimation.loop`), the H
  starts pruned as :class:`~estimation.multi_start.MultiStart` says, then the optional pose
  refinement (:mod:`estimation.pose_refinement`), appended as one more estimate with its own score.
- :class:`ClassicalEstimator`: Adam or Levenberg–Marquardt through DeepDDF
  (:mod:`estimation.classical`), every start to the end (a classical optimiser has no batch of
  hypotheses to prune), with its seconds per iteration.

Shapes: B trajectories, H starts each (trajectory-major rows: B·H), K views. Frames: world = the
first camera.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

from torch import nn

from estimation.classical import ClassicalSettings, optimise_shape_and_pose
from estimation.estimate_score import estimate_score
from estimation.loop import EstimationResult, Views, active_views
from estimation.multi_start import (
    MultiStart,
    ScoredResult,
    estimate_with_starts,
    pick_best,
    repeat_views,
)
from estimation.pose_refinement import NO_REFINEMENT, PoseRefinement, refine_pose
from networks.deepddf import DeepDDF
from networks.estimate import Estimate


@dataclass(frozen=True)
class Schedule:
    """The estimation loop's length and views: ``iterations`` updates, the k-th view used from
    iteration ``k · views_every`` on (:func:`estimation.loop.active_views`)."""

    iterations: int = 10
    views_every: int = 2

    def __post_init__(self):
        if self.iterations < 1 or self.views_every < 1:
            raise ValueError(
                f"iterations and views_every must be at least 1, got {self.iterations} and "
                f"{self.views_every}"
            )

    def last_views(self, views: Views):
        """(B, K) the views the last iteration uses (the score's)."""
        return active_views(views, self.iterations - 1, self.views_every)


class Estimator(Protocol):
    """Optimises (B·H) initial estimates on (B, K) views and keeps each trajectory's best-scored
    start."""

    schedule: Schedule
    multi_start: MultiStart

    def estimate(self, deepddf: DeepDDF, views: Views, initial: Estimate) -> ScoredResult:
        """The kept start's estimates (the initial one first, each (B, ·)), their final score (B,)
        and the start each came from (B,)."""


@dataclass
class LearnedEstimator:
    """The learned optimiser (module docstring); ``network`` is TransPoser or the baseline."""

    network: nn.Module
    schedule: Schedule
    crop_size: int
    multi_start: MultiStart
    refinement: PoseRefinement = NO_REFINEMENT

    def estimate(self, deepddf: DeepDDF, views: Views, initial: Estimate) -> ScoredResult:
        scored = estimate_with_starts(
            self.network,
            deepddf,
            views,
            initial,
            self.multi_start,
            self.schedule.iterations,
            self.schedule.views_every,
            self.crop_size,
        )
        if not self.refinement.enabled:
            return scored
        result = scored.result
        refined = refine_pose(deepddf, views, result.estimates[-1], self.refinement)
        score = estimate_score(
            deepddf,
            refined,
            views,
            self.schedule.last_views(views),
            self.multi_start.depth_tolerance,
        )
        return ScoredResult(
            EstimationResult([*result.estimates, refined], result.attention, result.inputs),
            score,
            scored.start,
        )


@dataclass
class ClassicalEstimator:
    """Adam or Levenberg–Marquardt (module docstring); each call appends the seconds of each
    iteration per trajectory (wall clock of the batch over its B trajectories) to ``seconds``."""

    settings: ClassicalSettings
    schedule: Schedule
    multi_start: MultiStart
    seconds: list[list[float]] = field(default_factory=list)

    def estimate(self, deepddf: DeepDDF, views: Views, initial: Estimate) -> ScoredResult:
        starts = self.multi_start.starts
        wide = repeat_views(views, starts) if starts > 1 else views
        result = optimise_shape_and_pose(
            deepddf,
            wide,
            initial,
            self.schedule.iterations,
            self.schedule.views_every,
            self.settings,
        )
        score = estimate_score(
            deepddf,
            result.estimates[-1],
            wide,
            self.schedule.last_views(wide),
            self.multi_start.depth_tolerance,
        )
        estimates, best, start = pick_best(result.estimates, score, starts)
        self.seconds.append([seconds / len(views.depth) for seconds in result.seconds])
        return ScoredResult(EstimationResult(estimates, result.attention, None), best, start)
