"""Multi-start and its score (estimation/multi_start.py, estimation/estimate_score.py): the
per-pixel cost against a naive loop, the score against a pooled naive reference on DeepDDF's
rendering, the start at the truth is the one kept (a pick that kept the worst start fails), and
every kept hypothesis runs exactly as it would alone (the batch bookkeeping of pruning, the decoder
momentum included), on the shipped tiny weights."""

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from benchmarks.time_to_accuracy import load_test_batches
from estimation.estimate_score import estimate_score, silhouette_depth_cost
from estimation.loop import active_views, estimate_shape_and_pose, render_views
from estimation.multi_start import (
    MultiStart,
    best_rows,
    estimate_with_starts,
    pick_best,
    repeat_views,
)
from geometry.rotations import geodesic_angle
from lightning_modules.transposer_module import TransPoserModule
from networks.estimate import Estimate
from networks.transposer import TransPoser

CHECKPOINT = "weights/tiny/transposer_tiny.ckpt"
CONFIG = "configs/transposer_tiny.yaml"
TURNS_DEG = (70.0, 100.0, 180.0)  # the wrong starts: the truth turned by these about random axes


def test_the_pixel_cost_matches_a_pixel_loop():
    generator = torch.Generator().manual_seed(0)
    observed_depth, rendered_depth = (
        torch.rand(3, 5, 7, generator=generator, dtype=torch.float64) * 2 for _ in range(2)
    )
    observed_mask, rendered_mask = (
        torch.rand(3, 5, 7, generator=generator) > 0.4 for _ in range(2)
    )
    cost, pixels = silhouette_depth_cost(
        observed_depth, observed_mask, rendered_depth, rendered_mask, 0.3
    )
    for n in range(3):
        total, union = 0.0, 0
        for i in range(5):
            for j in range(7):
                seen, drawn = bool(observed_mask[n, i, j]), bool(rendered_mask[n, i, j])
                if seen and drawn:
                    total += min(
                        abs(float(observed_depth[n, i, j] - rendered_depth[n, i, j])) / 0.3, 1.0
                    )
                elif seen or drawn:
                    total += 1.0
                union += seen or drawn
        assert float(cost[n]) == pytest.approx(total) and int(pixels[n]) == union
    with pytest.raises(ValueError, match="depth_tolerance"):
        silhouette_depth_cost(observed_depth, observed_mask, rendered_depth, rendered_mask, 0.0)


def test_best_rows_and_pick_best_keep_the_lowest_scores():
    score = torch.tensor([[0.5, 0.1, 0.9], [0.2, 0.8, 0.05]], dtype=torch.float64)
    assert best_rows(score, 2).tolist() == [1, 0, 5, 3]
    estimates = [
        Estimate.from_pose(
            torch.eye(3).expand(6, 3, 3),
            torch.ones(6, 3),
            torch.arange(6.0)[:, None].expand(6, 3),
            torch.zeros(6, 2),
        )
    ]
    picked, best, start = pick_best(estimates, score.reshape(-1), 3)
    assert (
        picked[0].p[:, 0].tolist() == [1.0, 5.0]
        and best.tolist() == [0.1, 0.05]
        and start.tolist() == [1, 2]
    )


@pytest.fixture(scope="module")
def shipped():
    module = TransPoserModule.load_from_checkpoint(CHECKPOINT, map_location="cpu").eval()
    data, batches = load_test_batches(CONFIG, CHECKPOINT, 3, 3, torch.device("cpu"))
    return module, batches[0], module.views(batches[0])


def starts_with_the_truth_at(module, batch, row: int) -> Estimate:
    """(B·4) starts per trajectory: the true pose at ``row``, the truth turned by :data:`TURNS_DEG`
    elsewhere."""
    size = len(batch["rotation"])
    rotations = []
    for b in range(size):
        truth = Rotation.from_matrix(batch["rotation"][b].double().numpy())
        axes = Rotation.random(len(TURNS_DEG), random_state=b).as_rotvec()
        axes /= np.linalg.norm(axes, axis=1, keepdims=True)
        turned = [
            (Rotation.from_rotvec(axis * math.radians(angle)) * truth).as_matrix()
            for axis, angle in zip(axes, TURNS_DEG, strict=True)
        ]
        turned.insert(row, truth.as_matrix())
        rotations.extend(turned)
    rotation = torch.as_tensor(np.stack(rotations), dtype=torch.float32)
    scale, translation = (
        batch[name].repeat_interleave(4, dim=0) for name in ("scale", "translation")
    )
    return Estimate.from_pose(
        rotation, scale, translation, module.latent_table.mean(0).expand(4 * size, -1)
    )


def test_the_score_pools_the_union_pixels_of_a_trajectorys_views(shipped):
    module, batch, views = shipped
    initial = starts_with_the_truth_at(module, batch, 0)
    wide = repeat_views(views, 4)
    scored = active_views(wide, 2, 2)  # two views each
    score = estimate_score(module.deepddf, initial, wide, scored)
    rendered, _ = render_views(module.deepddf, initial, wide, scored)
    height, width = views.depth.shape[2:]
    observed = wide.depth.reshape(-1, height, width)[scored.reshape(-1)].numpy()
    mask = wide.mask.reshape(-1, height, width)[scored.reshape(-1)].numpy()
    drawn, depth = rendered.mask.numpy(), rendered.depth.numpy()
    per_view = scored.sum(1).tolist()
    first = 0
    for row, count in enumerate(per_view):
        pixels = slice(first, first + count)
        both, union = mask[pixels] & drawn[pixels], mask[pixels] | drawn[pixels]
        cost = np.where(
            both, np.minimum(np.abs(observed[pixels] - depth[pixels]) / 0.05, 1.0), union
        )
        assert float(score[row]) == pytest.approx(cost.sum() / union.sum(), rel=1e-5)
        first += count
    truth_rows = torch.arange(0, len(score), 4)
    assert (
        score[truth_rows] < score.reshape(-1, 4)[:, 1:].min(1).values
    ).all()  # the truth explains it best


@pytest.mark.parametrize(
    "schedule", [MultiStart(4, scored_after=1, kept=2), MultiStart(4, scored_after=None)]
)
def test_the_start_at_the_truth_is_kept_by_an_optimiser_that_never_moves(shipped, schedule):
    module, batch, views = shipped
    torch.manual_seed(0)
    standing = TransPoser(module.config).eval()  # untrained: the identity update
    initial = starts_with_the_truth_at(module, batch, 2)
    with torch.inference_mode():
        scored = estimate_with_starts(
            standing, module.deepddf, views, initial, schedule, 3, crop_size=64
        )
    assert scored.start.tolist() == [2] * len(batch["rotation"])
    torch.testing.assert_close(
        scored.result.estimates[-1].rotation(), batch["rotation"], atol=1e-5, rtol=0
    )
    assert len(scored.result.estimates) == 4 and len(scored.result.attention) == 3


def test_every_kept_hypothesis_runs_as_it_would_alone(shipped):
    module, batch, views = shipped
    initial = starts_with_the_truth_at(module, batch, 1)
    schedule = MultiStart(4, scored_after=1, kept=2)
    with torch.inference_mode():
        scored = estimate_with_starts(
            module.net, module.deepddf, views, initial, schedule, 4, crop_size=64
        )
        rows = torch.arange(len(batch["rotation"])) * 4 + scored.start
        alone = estimate_shape_and_pose(
            module.net, module.deepddf, views, initial.rows(rows), 4, crop_size=64
        )
        final = alone.estimates[-1]
        score = estimate_score(module.deepddf, final, views, active_views(views, 3, 2))
    # float32 sums over a batch of 12 rows or 3 differ by ~3e-5, which 4 iterations of a trained
    # network amplify up to ~1e-3; another row's estimate differs by > 1e-2
    for mine, theirs in zip(scored.result.estimates, alone.estimates, strict=True):
        for a, b in zip(mine.as_tuple(), theirs.as_tuple(), strict=True):
            torch.testing.assert_close(a, b, atol=3e-3, rtol=0)
    torch.testing.assert_close(scored.score, score, atol=1e-4, rtol=1e-3)
    differs = (
        scored.result.inputs.difference - alone.inputs.difference
    ).abs() > 1e-3  # a few silhouette-edge pixels
    assert float(differs.float().mean()) < 1e-3


def test_a_single_start_is_the_plain_loop_with_a_score(shipped):
    module, batch, views = shipped
    initial = module.initial_estimate(batch, fixed=True)
    with torch.inference_mode():
        scored = estimate_with_starts(
            module.net, module.deepddf, views, initial, MultiStart(), 3, crop_size=64
        )
        plain = estimate_shape_and_pose(module.net, module.deepddf, views, initial, 3, crop_size=64)
    for mine, theirs in zip(scored.result.estimates, plain.estimates, strict=True):
        torch.testing.assert_close(mine.p, theirs.p, atol=0, rtol=0)
    assert scored.start.tolist() == [0] * len(batch["rotation"]) and (scored.score > 0).all()


def test_bad_schedules_and_row_counts_are_refused(shipped):
    module, batch, views = shipped
    for bad in ({"starts": 0}, {"kept": 0}, {"scored_after": 0}, {"depth_tolerance": -1.0}):
        with pytest.raises(ValueError):
            MultiStart(**bad)
    with pytest.raises(ValueError, match="initial: need"):
        estimate_with_starts(
            module.net,
            module.deepddf,
            views,
            module.initial_estimate(batch, fixed=True),
            MultiStart(2),
            3,
            crop_size=64,
        )


@pytest.mark.parametrize(
    "schedule",
    [
        MultiStart(4, scored_after=1, kept=2, keep_up=True),
        MultiStart(4, scored_after=None, keep_up=True),
    ],
)
def test_keep_up_turns_every_hypothesis_only_about_its_starts_up_axis(shipped, schedule):
    module, batch, views = shipped
    initial = starts_with_the_truth_at(module, batch, 1)
    with torch.inference_mode():
        scored = estimate_with_starts(
            module.net, module.deepddf, views, initial, schedule, 4, crop_size=64
        )
        free = estimate_with_starts(
            module.net,
            module.deepddf,
            views,
            initial,
            MultiStart(4, schedule.scored_after, schedule.kept),
            4,
            crop_size=64,
        )
    rows = torch.arange(len(batch["rotation"])) * 4 + scored.start
    for estimate in scored.result.estimates:
        torch.testing.assert_close(
            estimate.rotation()[:, :, 1], initial.rows(rows).d_g, atol=1e-6, rtol=0
        )
    free_rows = torch.arange(len(batch["rotation"])) * 4 + free.start
    moved = (free.result.estimates[-1].d_g - initial.rows(free_rows).d_g).norm(dim=-1)
    assert moved.max() > 1e-2  # without keep_up the network tilts the up axis


def test_the_classical_optimisers_refuse_keep_up():
    from estimation.classical import ClassicalSettings
    from lightning_modules.classical_module import ClassicalModule

    with pytest.raises(ValueError, match="keep_up"):
        ClassicalModule(
            "weights/tiny/deepddf_tiny.ckpt",
            ClassicalSettings(method="adam"),
            multi_start=MultiStart(2, keep_up=True),
        )


@pytest.mark.parametrize("method", ["adam", "lm"])
def test_the_classical_optimisers_keep_the_start_at_the_truth_too(shipped, method):
    """Adam and LM take the same H starts (all run to the end, the best-scored kept): the true pose
    is kept."""
    from estimation.classical import ClassicalSettings
    from lightning_modules.classical_module import ClassicalModule

    module, batch, views = shipped
    classical = ClassicalModule(
        "weights/tiny/deepddf_tiny.ckpt",
        ClassicalSettings(method=method, steps_per_iteration=1, pixels_per_view=64),
        iterations=2,
        multi_start=MultiStart(4, scored_after=None),
    )
    initial = starts_with_the_truth_at(module, batch, 3)
    scored = classical.estimator().estimate(classical.deepddf, views, initial)
    assert scored.start.tolist() == [3] * len(batch["rotation"])
    angle = torch.rad2deg(geodesic_angle(scored.result.estimates[-1].rotation(), batch["rotation"]))
    assert (angle < 10).all()  # two small steps from the truth
    assert len(classical.iteration_seconds) == 1 and len(scored.result.estimates) == 3
