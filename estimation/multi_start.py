"""Multi-start: H initial estimates per trajectory, run together as one batch, the best kept by the
score.

A learned local optimiser fails from some starting orientations; given H starts that cover the
rotations (:func:`estimation.initial_estimate.initial_estimate`'s ``starts``: an even spread on
SO(3) for ``haar``, H yaws for ``yaw``), one of them is usually inside its basin, and the score
(:mod:`estimation.estimate_score`: how well DeepDDF's rendering at an estimate explains the observed
views) tells which. The schedule (:class:`MultiStart`): all H hypotheses of every trajectory run as
one (B·H) batch for the first ``scored_after`` iterations; then each trajectory keeps its ``kept``
best-scored hypotheses, which run to the end as a (B·kept) batch; the best-scored of those is the
estimate. ``starts = 1`` is the single-start loop.

Rows: hypotheses are trajectory-major, row ``b·H + h`` is start h of trajectory b (the order
``initial_estimate`` and :func:`repeat_views` use). Shapes: B trajectories, H starts, K views.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch

from estimation.estimate_score import DEPTH_TOLERANCE, estimate_score
from estimation.loop import (
    EstimationResult,
    LoopState,
    Sections,
    StepInputs,
    Views,
    active_views,
    no_sections,
    run_iterations,
)
from networks.deepddf import DeepDDF
from networks.estimate import Estimate


@dataclass(frozen=True)
class MultiStart:
    """How many starts, when they are first scored and how many go on (module docstring).

    Attributes:
        starts: H, the initial estimates per trajectory (1: a single start).
        scored_after: the iterations every start runs before the pick (None, or at least the run's
            iteration count: all starts run to the end and one pick is made there).
        kept: the hypotheses each trajectory keeps after ``scored_after`` iterations (at most H).
        depth_tolerance: the score's residual scale
            (:data:`estimation.estimate_score.DEPTH_TOLERANCE`).
        keep_up: every hypothesis keeps its start's up axis through the iterations, turning only
            about it (False). For upright starts where gravity is known (``yaw`` starts, a scan's or
            robot's up direction): the network's tilt is then discarded, not only its first one.
    """

    starts: int = 1
    scored_after: int | None = 2
    kept: int = 2
    depth_tolerance: float = DEPTH_TOLERANCE
    keep_up: bool = False

    def initial_state(self, initial: Estimate) -> LoopState:
        """The loop's state at the (N, ·) starts ``initial``: detached, with their up axes when
        ``keep_up``."""
        initial = initial.detach()
        return LoopState(initial, up=initial.d_g if self.keep_up else None)

    def __post_init__(self):
        if self.starts < 1 or self.kept < 1:
            raise ValueError(
                f"starts and kept must be at least 1, got starts={self.starts}, kept={self.kept}"
            )
        if self.scored_after is not None and self.scored_after < 1:
            raise ValueError(
                "scored_after must be at least 1 (or None: score at the end), got "
                f"{self.scored_after}"
            )
        if self.depth_tolerance <= 0:
            raise ValueError(f"depth_tolerance must be positive, got {self.depth_tolerance}")


SINGLE_START = MultiStart()
"""The default schedule: one start (the single-start loop, with a score)."""


@dataclass
class ScoredResult:
    """The estimation loop's result for the picked hypothesis of each trajectory (its estimates from
    its own initial estimate on), with its (B,) ``score`` (lower is better) and ``start`` (B,) index
    in 0 … H − 1."""

    result: EstimationResult
    score: torch.Tensor
    start: torch.Tensor


def repeat_views(views: Views, copies: int) -> Views:
    """Each trajectory's views ``copies`` times, trajectory-major ((B·copies, K, …))."""
    return Views(*(getattr(views, f.name).repeat_interleave(copies, dim=0) for f in fields(Views)))


def _rows_of_inputs(inputs: StepInputs, rows: torch.Tensor) -> StepInputs:
    return StepInputs(*(getattr(inputs, f.name)[rows] for f in fields(StepInputs)))


def _rows_of_result(result: EstimationResult, rows: torch.Tensor) -> EstimationResult:
    attention = [None if a is None else a[rows] for a in result.attention]
    return EstimationResult(
        [e.rows(rows) for e in result.estimates],
        attention,
        None if result.inputs is None else _rows_of_inputs(result.inputs, rows),
    )


def best_rows(score: torch.Tensor, count: int) -> torch.Tensor:
    """The rows of the ``count`` lowest scores of each trajectory: (B·count,) into the (B·H,) rows
    of the (B, H) ``score``, best first within each trajectory."""
    batch, starts = score.shape
    best = score.topk(min(count, starts), dim=1, largest=False).indices
    return (torch.arange(batch, device=score.device)[:, None] * starts + best).reshape(-1)


def pick_best(
    estimates: list[Estimate], score: torch.Tensor, starts: int
) -> tuple[list[Estimate], torch.Tensor, torch.Tensor]:
    """For runs that kept every start to the end (the classical optimisers): per trajectory the
    best-scored start's T + 1 estimates, its score and its start index, from the (B·H, ·)
    ``estimates`` and (B·H,) ``score``."""
    rows = best_rows(score.reshape(-1, starts), 1)
    return [e.rows(rows) for e in estimates], score[rows], rows % starts


def estimate_with_starts(
    network: torch.nn.Module,
    deepddf: DeepDDF,
    views: Views,
    initial: Estimate,
    schedule: MultiStart,
    iterations: int,
    views_every: int = 2,
    crop_size: int = 128,
    sections: Sections = no_sections,
) -> ScoredResult:
    """TransPoser (or the baseline) from ``schedule.starts`` initial estimates per trajectory
    (module docstring).

    Args:
        views: the B trajectories' observations. initial: the (B·H, ·) starts, trajectory-major.
        schedule: H, when to pick and how many to keep. iterations, views_every, crop_size: the
            loop's.

    Returns:
        The picked hypotheses (:class:`ScoredResult`), scored on the views the last iteration used.
    """
    starts, batch = schedule.starts, len(views.depth)
    if len(initial.p) != batch * starts:
        raise ValueError(
            f"initial: need {batch} trajectories x {starts} starts = {batch * starts} rows, got "
            f"{len(initial.p)}"
        )
    wide = repeat_views(views, starts) if starts > 1 else views
    split = iterations if schedule.scored_after is None else min(schedule.scored_after, iterations)
    prune = split < iterations and schedule.kept < starts
    first, state = run_iterations(
        network,
        deepddf,
        wide,
        schedule.initial_state(initial),
        range(split if prune else iterations),
        views_every,
        crop_size,
        sections=sections,
    )
    kept_rows = torch.arange(batch * starts, device=wide.depth.device)
    final_views = wide
    if prune:
        early = estimate_score(
            deepddf,
            state.estimate,
            wide,
            active_views(wide, split - 1, views_every),
            schedule.depth_tolerance,
        )
        kept_rows = best_rows(early.reshape(batch, starts), schedule.kept)
        final_views = repeat_views(views, schedule.kept)
        second, state = run_iterations(
            network,
            deepddf,
            final_views,
            state.rows(kept_rows),
            range(split, iterations),
            views_every,
            crop_size,
            sections=sections,
        )
    score = estimate_score(
        deepddf,
        state.estimate,
        final_views,
        active_views(final_views, iterations - 1, views_every),
        schedule.depth_tolerance,
    )
    per_trajectory = len(kept_rows) // batch
    best = best_rows(score.reshape(batch, per_trajectory), 1)  # rows of the kept batch
    original = kept_rows[best]  # the same hypotheses' rows in the (B·H) batch
    result = _rows_of_result(first, original)
    if prune:
        rest = _rows_of_result(second, best)
        result = EstimationResult(
            result.estimates + rest.estimates[1:], result.attention + rest.attention, rest.inputs
        )
    return ScoredResult(result, score[best], original % starts)
