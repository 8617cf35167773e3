"""RotationError / rotation_error against scipy's Rotation (angles, symmetries, input forms)."""

import math

import numpy as np
import pytest
import torch
from scipy.optimize import minimize_scalar
from scipy.spatial.transform import Rotation

from metrics import RotationError
from metrics.functional import rotation_error

ORDERS = {"__SYM_NONE": 1, "__SYM_ROTATE_UP_2": 2, "__SYM_ROTATE_UP_4": 4}


def _random(n: int, seed: int) -> Rotation:
    return Rotation.random(n, random_state=seed)


def _matrices(rotations: Rotation) -> torch.Tensor:
    return torch.from_numpy(rotations.as_matrix())


def _reference_discrete(pred: Rotation, gt: Rotation, order: int) -> float:
    """min over k of the angle between pred and gt · rot_y(2πk/order), by scipy."""
    return min(
        (pred.inv() * gt * Rotation.from_rotvec([0.0, 2 * math.pi * k / order, 0.0])).magnitude()
        for k in range(order)
    )


def _reference_continuous(pred: Rotation, gt: Rotation) -> float:
    """min over all θ of the angle between pred and gt · rot_y(θ): dense grid, then a bounded
    search."""

    def angle(theta: float) -> float:
        return (pred.inv() * gt * Rotation.from_rotvec([0.0, theta, 0.0])).magnitude()

    grid = np.linspace(0.0, 2 * math.pi, 721)
    about_up = Rotation.from_rotvec(np.outer(grid, [0.0, 1.0, 0.0]))
    best = grid[np.argmin((pred.inv() * gt * about_up).magnitude())]
    step = grid[1] - grid[0]
    return minimize_scalar(
        angle, bounds=(best - step, best + step), method="bounded", options={"xatol": 1e-12}
    ).fun


def test_plain_angle_matches_scipy_in_radians_and_degrees():
    pred, gt = _random(64, 0), _random(64, 1)
    expected = (pred.inv() * gt).magnitude()
    errors = rotation_error(_matrices(pred), _matrices(gt), reduction="none")
    np.testing.assert_allclose(errors.numpy(), expected, atol=1e-9)
    degrees = rotation_error(_matrices(pred), _matrices(gt), degrees=True, reduction="none")
    np.testing.assert_allclose(degrees.numpy(), np.degrees(expected), atol=1e-7)


@pytest.mark.parametrize("label", ["__SYM_ROTATE_UP_2", "__SYM_ROTATE_UP_4"])
def test_discrete_symmetry_is_the_minimum_over_rotations_about_up(label):
    pred, gt = _random(32, 2), _random(32, 3)
    expected = [_reference_discrete(pred[i], gt[i], ORDERS[label]) for i in range(32)]
    errors = rotation_error(_matrices(pred), _matrices(gt), label, reduction="none")
    np.testing.assert_allclose(errors.numpy(), expected, atol=1e-9)


def test_continuous_symmetry_is_exact_not_sampled():
    pred, gt = _random(12, 4), _random(12, 5)
    expected = [_reference_continuous(pred[i], gt[i]) for i in range(12)]
    errors = rotation_error(_matrices(pred), _matrices(gt), "__SYM_ROTATE_UP_INF", reduction="none")
    np.testing.assert_allclose(errors.numpy(), expected, atol=1e-6)
    # a pure rotation about up by 5° is no error at all (36 samples would give 5°)
    about_up = _matrices(gt * Rotation.from_rotvec([0.0, math.radians(5.0), 0.0]))
    assert rotation_error(about_up, _matrices(gt), "__SYM_ROTATE_UP_INF").item() < 1e-7


def test_per_sample_labels_mix():
    labels = ["__SYM_NONE", "__SYM_ROTATE_UP_2", "__SYM_ROTATE_UP_4", "__SYM_ROTATE_UP_INF"] * 4
    pred, gt = _random(16, 6), _random(16, 7)
    expected = [
        _reference_continuous(pred[i], gt[i])
        if label == "__SYM_ROTATE_UP_INF"
        else _reference_discrete(pred[i], gt[i], ORDERS[label])
        for i, label in enumerate(labels)
    ]
    errors = rotation_error(_matrices(pred), _matrices(gt), labels, reduction="none")
    np.testing.assert_allclose(errors.numpy(), expected, atol=1e-6)


def test_quaternion_and_two_axis_inputs_equal_matrices():
    pred, gt = _random(20, 8), _random(20, 9)
    expected = (pred.inv() * gt).magnitude()
    quaternions = torch.from_numpy(pred.as_quat(scalar_first=True))
    target = _matrices(gt)
    np.testing.assert_allclose(
        rotation_error(quaternions, target, reduction="none").numpy(), expected, atol=1e-7
    )
    matrix = _matrices(pred)
    # not unit, not orthogonal
    two_axis = (
        3.0 * matrix[..., :, 1],
        matrix[..., :, 0] + 0.5 * matrix[..., :, 1],
    )
    np.testing.assert_allclose(
        rotation_error(two_axis, target, reduction="none").numpy(), expected, atol=1e-7
    )


def test_reductions_match_numpy():
    pred, gt = _random(9, 10), _random(9, 11)
    expected = (pred.inv() * gt).magnitude()
    pred, gt = _matrices(pred), _matrices(gt)
    assert rotation_error(pred, gt).item() == pytest.approx(expected.mean())
    assert rotation_error(pred, gt, reduction="median").item() == pytest.approx(np.median(expected))


@pytest.mark.parametrize("reduction", ["mean", "median", "none"])
def test_metric_batches_equal_one_shot(reduction):
    pred, gt = _matrices(_random(10, 12)).float(), _matrices(_random(10, 13)).float()
    labels = [
        "__SYM_ROTATE_UP_2",
        "__SYM_NONE",
        "__SYM_ROTATE_UP_INF",
        "__SYM_ROTATE_UP_4",
        "__SYM_NONE",
    ] * 2
    metric = RotationError(degrees=True, reduction=reduction)
    for start, stop in ((0, 3), (3, 7), (7, 10)):
        metric.update(pred[start:stop], gt[start:stop], labels[start:stop])
    expected = rotation_error(pred, gt, labels, degrees=True, reduction=reduction)
    torch.testing.assert_close(metric.compute(), expected)


def test_bad_input_is_named():
    eye = torch.eye(3).expand(2, 3, 3).clone()
    nan = eye.clone()
    nan[1, 0, 0] = torch.nan
    with pytest.raises(ValueError, match=r"preds contains NaN or inf \(batch indices \[1\]\)"):
        rotation_error(nan, eye)
    with pytest.raises(ValueError, match="quaternion 1 has norm 2"):
        rotation_error(torch.tensor([[1.0, 0, 0, 0], [2.0, 0, 0, 0]]), eye)
    with pytest.raises(
        ValueError, match=r"target: matrices at batch indices \[0\] are not rotations"
    ):
        rotation_error(eye, torch.stack([2 * torch.eye(3), torch.eye(3)]))
    with pytest.raises(
        ValueError, match=r"target: matrices at batch indices \[0\] are not rotations"
    ):
        rotation_error(eye, torch.stack([-torch.eye(3), torch.eye(3)]))  # a reflection
    with pytest.raises(ValueError, match="unknown symmetry labels"):
        rotation_error(eye, eye, "__SYM_ROTATE_UP_3")
    with pytest.raises(ValueError, match="symmetry has 1 labels for a batch of 2"):
        rotation_error(eye, eye, ["__SYM_NONE"])
    with pytest.raises(ValueError, match="preds and target hold 2 and 1 rotations"):
        rotation_error(eye, eye[:1])
    with pytest.raises(ValueError, match="reduction must be one of"):
        rotation_error(eye, eye, reduction="sum")
