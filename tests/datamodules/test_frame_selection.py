"""Frame selection every 50 cm of camera travel, against hand-worked examples and a naive loop."""

import math

import numpy as np
import pytest
import torch

from datamodules.frame_selection import select_frames, training_frames


def line(n, step, direction=(1.0, 0.0, 0.0)):
    """n camera centres ``step`` apart along a straight line."""
    return np.arange(n)[:, None] * step * np.asarray(direction)


def naive_selection(positions, pixels, length, min_pixels):
    """The rule written out: walk the frames, sum the travel, keep the best visible frame of each
    segment."""
    travelled, best = 0.0, {}
    for i in range(len(positions)):
        if i > 0:
            travelled += math.dist(positions[i], positions[i - 1])
        k = 0
        while (k + 1) * length <= travelled:
            k += 1
        if pixels[i] >= min_pixels and (k not in best or pixels[i] > pixels[best[k]]):
            best[k] = i
    return [best[k] for k in sorted(best)]


def test_a_straight_line_picks_the_largest_view_of_each_segment():
    # 12.5 cm steps (exact in binary): frames 0-3 are segment 0, 4-7 segment 1, 8-11 segment 2
    pixels = [10, 50, 30, 49, 20, 60, 61, 5, 7, 7, 3, 1]
    assert select_frames(line(12, 0.125), pixels) == [1, 6, 8]
    assert select_frames(torch.tensor(line(12, 0.125)), torch.tensor(pixels)) == [1, 6, 8]
    # 10 cm steps, 1 m segments: frames 0-9 and 10-14 (the picks hold on either side of the rounded
    # boundary)
    pixels = [0, 3, 9, 2, 9, 1, 0, 0, 0, 4, 6, 1, 8, 0, 2]
    assert select_frames(line(15, 0.1, (0.0, 0.6, 0.8)), pixels, segment_length=1.0) == [2, 12]


def test_a_frame_exactly_at_a_boundary_starts_the_next_segment():
    # frame 2 has travelled exactly 0.5 m: it is segment 1's, so segment 0 keeps frame 0
    assert select_frames(line(3, 0.25), [5, 1, 9]) == [0, 2]


def test_travel_is_summed_along_the_path_not_measured_from_the_start():
    # out 0.25 m and back: frame 2 is at the start again but has travelled 0.5 m
    positions = np.array([[0.0, 0.0, 0.0], [0.25, 0.0, 0.0], [0.0, 0.0, 0.0]])
    assert select_frames(positions, [1, 2, 3]) == [1, 2]


def test_a_camera_standing_still_is_one_segment():
    positions = np.tile([[1.0, 2.0, 3.0]], (6, 1))
    assert select_frames(positions, [4, 8, 2, 8, 1, 0]) == [1]  # the tie goes to the earliest


def test_ties_go_to_the_earliest_frame():
    assert select_frames(line(4, 0.1), [3, 7, 7, 7]) == [1]


def test_segments_without_a_visible_frame_give_nothing():
    # segments of 4 frames; segment 1 sees nothing, segment 2 too little for min_pixels = 5
    pixels = [2, 1, 0, 0, 0, 0, 0, 0, 4, 3, 0, 1, 6, 0, 0, 0]
    assert select_frames(line(16, 0.125), pixels) == [0, 8, 12]
    assert select_frames(line(16, 0.125), pixels, min_pixels=5) == [12]
    assert select_frames(line(16, 0.125), [0] * 16) == []
    assert select_frames(np.zeros((0, 3)), np.zeros(0, dtype=int)) == []


@pytest.mark.parametrize("seed", range(5))
def test_random_walks_match_the_naive_loop(seed):
    rng = np.random.default_rng(seed)
    n = 300
    steps = rng.normal(size=(n, 3)) * rng.uniform(0.0, 0.1, size=(n, 1))
    steps[rng.random(n) < 0.2] = 0.0  # the camera pauses now and then
    positions = np.cumsum(steps, axis=0)
    # many ties and invisible frames
    pixels = np.where(rng.random(n) < 0.4, 0, rng.integers(0, 30, size=n))
    for length, min_pixels in ((0.5, 1), (0.3, 10), (2.0, 1)):
        expected = naive_selection(positions, pixels, length, min_pixels)
        assert select_frames(positions, pixels, length, min_pixels) == expected
        assert len(expected) > 1


def test_bad_inputs_are_refused_by_name():
    positions, pixels = line(4, 0.1), [1, 2, 3, 4]
    with pytest.raises(ValueError, match=r"camera_positions must have shape \(N, 3\)"):
        select_frames(positions[:, :2], pixels)
    with pytest.raises(ValueError, match=r"mask_pixels must have shape \(4,\)"):
        select_frames(positions, pixels[:3])
    nan = positions.copy()
    nan[2, 1] = np.nan
    with pytest.raises(ValueError, match="camera_positions contains NaN or inf"):
        select_frames(nan, pixels)
    with pytest.raises(ValueError, match="mask_pixels must be non-negative"):
        select_frames(positions, [1, -2, 3, 4])
    for length in (0.0, -0.5, math.inf, math.nan):
        with pytest.raises(ValueError, match="segment_length must be positive"):
            select_frames(positions, pixels, segment_length=length)
    with pytest.raises(ValueError, match="min_pixels must be at least 1"):
        select_frames(positions, pixels, min_pixels=0)


def test_training_frames_are_a_uniform_subset_in_temporal_order():
    selected = [3, 8, 11, 20, 21, 30, 42, 57]
    draws = [training_frames(selected, 5, np.random.default_rng(seed)) for seed in range(4000)]
    for drawn in draws:
        assert len(drawn) == 5 and len(set(drawn)) == 5
        assert set(drawn) <= set(selected) and drawn == sorted(drawn)
    counts = np.array([sum(frame in drawn for drawn in draws) for frame in selected])
    # each frame is drawn with probability 5/8; the binomial standard deviation is about 31 of 4000
    np.testing.assert_allclose(counts, 4000 * 5 / 8, atol=150)
    assert len({tuple(drawn) for drawn in draws}) == math.comb(8, 5)


def test_training_frames_are_reproducible_and_take_all_of_too_few():
    selected = [1, 4, 9, 16, 25, 36]
    first = training_frames(selected, 3, np.random.default_rng(7))
    assert training_frames(selected, 3, np.random.default_rng(7)) == first
    assert (
        len({tuple(training_frames(selected, 3, np.random.default_rng(s))) for s in range(20)}) > 1
    )
    assert training_frames(selected, 6, np.random.default_rng(0)) == selected
    assert training_frames(selected[:2], 5, np.random.default_rng(0)) == [1, 4]
    assert training_frames([], 5, np.random.default_rng(0)) == []


def test_training_frames_refuse_bad_inputs():
    with pytest.raises(ValueError, match="count must be at least 1"):
        training_frames([1, 2], 0, np.random.default_rng(0))
    with pytest.raises(ValueError, match="selected must be increasing"):
        training_frames([4, 2, 7], 2, np.random.default_rng(0))
