import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from geometry.rotations import (
    SPREAD_CANDIDATES,
    geodesic_angle,
    matrix_to_quaternion,
    matrix_to_two_axis,
    quaternion_to_matrix,
    random_rotations,
    random_rotations_about_gravity,
    rotation_about_y,
    spread_rotations,
    spread_yaws,
    super_fibonacci_rotations,
    symmetry_rotations,
    two_axis_to_matrix,
)

RNG_SEED = 1234


def scipy_rotations(n: int) -> Rotation:
    return Rotation.random(n, random_state=RNG_SEED)


def test_quaternion_conversions_match_scipy_scalar_first():
    reference = scipy_rotations(64)
    quat = torch.from_numpy(reference.as_quat(scalar_first=True))
    matrix = quaternion_to_matrix(quat)
    np.testing.assert_allclose(matrix.numpy(), reference.as_matrix(), atol=1e-10)
    back = matrix_to_quaternion(torch.from_numpy(reference.as_matrix()))
    expected = reference.as_quat(scalar_first=True)
    expected *= np.sign(expected[:, :1])
    np.testing.assert_allclose(back.numpy(), expected, atol=1e-7)


def test_quaternion_input_is_normalised_and_bad_input_raises():
    quat = torch.tensor([[2.0, 0.0, 0.0, 0.0]], dtype=torch.float64)
    torch.testing.assert_close(quaternion_to_matrix(quat)[0], torch.eye(3, dtype=torch.float64))
    with pytest.raises(ValueError, match="zero length"):
        quaternion_to_matrix(torch.zeros(4))
    with pytest.raises(ValueError, match="NaN"):
        quaternion_to_matrix(torch.tensor([float("nan"), 0.0, 0.0, 1.0]))


def test_geodesic_angle_matches_scipy_including_near_zero_and_pi():
    a, b = scipy_rotations(200), Rotation.random(200, random_state=RNG_SEED + 1)
    small = Rotation.from_rotvec(np.array([[1e-7, 0, 0], [0, 0, math.pi - 1e-7], [0, 2e-5, 0]]))
    a = Rotation.concatenate([a, Rotation.identity(3)])
    b = Rotation.concatenate([b, small])
    expected = (a.inv() * b).magnitude()
    angle = geodesic_angle(torch.from_numpy(a.as_matrix()), torch.from_numpy(b.as_matrix()))
    np.testing.assert_allclose(angle.numpy(), expected, atol=1e-9)


def test_two_axis_round_trip_and_green_axis_kept_exact():
    matrix = torch.from_numpy(scipy_rotations(50).as_matrix())
    d_g, d_r = matrix_to_two_axis(matrix)
    torch.testing.assert_close(two_axis_to_matrix(d_g, d_r), matrix)
    # perturbed, unnormalised axes: d_g keeps its direction, the result is a proper rotation
    noisy_g, noisy_r = 3.0 * d_g + 0.1, d_r - 0.2
    rebuilt = two_axis_to_matrix(noisy_g, noisy_r)
    torch.testing.assert_close(rebuilt[..., :, 1], noisy_g / noisy_g.norm(dim=-1, keepdim=True))
    identity = torch.eye(3, dtype=torch.float64).expand(50, 3, 3)
    torch.testing.assert_close(rebuilt.mT @ rebuilt, identity)
    torch.testing.assert_close(torch.linalg.det(rebuilt), torch.ones(50, dtype=torch.float64))
    # the red axis is d_r with its component along d_g removed
    y = rebuilt[..., :, 1]
    x_expected = noisy_r - (noisy_r * y).sum(-1, keepdim=True) * y
    torch.testing.assert_close(
        rebuilt[..., :, 0], x_expected / x_expected.norm(dim=-1, keepdim=True)
    )


@pytest.mark.parametrize(
    "d_g, d_r",
    [
        ([0.0, 0.0, 0.0], [1.0, 0.0, 0.0]),  # zero up axis -> +Y
        ([0.0, 1.0, 0.0], [0.0, 0.0, 0.0]),  # zero red axis
        ([0.0, 2.0, 0.0], [0.0, -5.0, 0.0]),  # parallel axes
        ([1.0, 0.0, 0.0], [3.0, 0.0, 0.0]),  # parallel to world X: fallback must not be X
        ([0.0, 0.0, 0.0], [0.0, 0.0, 0.0]),
    ],
)
def test_degenerate_axes_give_a_proper_rotation(d_g, d_r):
    matrix = two_axis_to_matrix(torch.tensor(d_g), torch.tensor(d_r))
    assert torch.isfinite(matrix).all()
    torch.testing.assert_close(matrix.mT @ matrix, torch.eye(3), atol=1e-6, rtol=0)
    assert torch.linalg.det(matrix).item() == pytest.approx(1.0, abs=1e-6)
    if any(d_g):
        torch.testing.assert_close(matrix[:, 1], torch.tensor(d_g) / torch.tensor(d_g).norm())
    else:
        torch.testing.assert_close(matrix[:, 1], torch.tensor([0.0, 1.0, 0.0]))


def test_gradients_in_float64():
    generator = torch.Generator().manual_seed(0)
    d_g = torch.randn(4, 3, dtype=torch.float64, generator=generator, requires_grad=True)
    d_r = torch.randn(4, 3, dtype=torch.float64, generator=generator, requires_grad=True)
    assert torch.autograd.gradcheck(two_axis_to_matrix, (d_g, d_r))
    a = torch.from_numpy(scipy_rotations(4).as_matrix()).requires_grad_(True)
    b = torch.from_numpy(Rotation.random(4, random_state=7).as_matrix())
    assert torch.autograd.gradcheck(lambda m: geodesic_angle(m, b), (a,))


def test_random_rotations_are_haar_distributed():
    matrix = random_rotations(20000, torch.Generator().manual_seed(3), dtype=torch.float64)
    torch.testing.assert_close(
        matrix.mT @ matrix, torch.eye(3, dtype=torch.float64).expand_as(matrix)
    )
    # E[R] = 0 under the Haar measure, and the angle CDF is (θ - sin θ) / π
    assert matrix.mean(0).abs().max() < 0.02
    angle = geodesic_angle(torch.eye(3, dtype=torch.float64), matrix).numpy()
    for theta in (0.5, 1.0, 2.0, 3.0):
        assert np.mean(angle < theta) == pytest.approx(
            (theta - math.sin(theta)) / math.pi, abs=0.015
        )


def test_random_rotations_about_gravity_keep_up_axis():
    matrix = random_rotations_about_gravity(1000, torch.Generator().manual_seed(5))
    torch.testing.assert_close(matrix[:, :, 1], torch.tensor([0.0, 1.0, 0.0]).expand(1000, 3))
    angles = torch.atan2(matrix[:, 0, 2], matrix[:, 0, 0])
    counts = torch.histc(angles, bins=4, min=-math.pi, max=math.pi)
    assert counts.min() > 200


def test_rotation_about_y_matches_scipy():
    angles = torch.linspace(-3, 3, 7, dtype=torch.float64)
    expected = Rotation.from_euler("y", angles.numpy()[:, None]).as_matrix()
    np.testing.assert_allclose(rotation_about_y(angles).numpy(), expected, atol=1e-12)


@pytest.mark.parametrize(
    "label, order",
    [
        ("__SYM_NONE", 1),
        ("__SYM_ROTATE_UP_2", 2),
        ("__SYM_ROTATE_UP_4", 4),
        ("__SYM_ROTATE_UP_INF", 36),
    ],
)
def test_symmetry_rotations(label, order):
    rotations = symmetry_rotations(label, dtype=torch.float64)
    assert rotations.shape == (order, 3, 3)
    torch.testing.assert_close(rotations[0], torch.eye(3, dtype=torch.float64))
    torch.testing.assert_close(
        rotations[:, :, 1], torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64).expand(order, 3)
    )
    if order > 1:
        step = rotations[1]
        torch.testing.assert_close(
            torch.linalg.matrix_power(step, order), torch.eye(3, dtype=torch.float64)
        )
        assert geodesic_angle(rotations[0], step).item() == pytest.approx(2 * math.pi / order)


def test_unknown_symmetry_label():
    with pytest.raises(ValueError, match="__SYM_ROTATE_UP_2"):
        symmetry_rotations("__SYM_ROTATE_UP_3")


def _covering_degrees(rotations: np.ndarray, probes: Rotation) -> tuple[float, float]:
    """(largest, median) over the probes of the angle to the nearest of ``rotations``, by scipy."""
    angles = np.stack(
        [(probes * Rotation.from_matrix(r).inv()).magnitude() for r in rotations], axis=1
    ).min(1)
    return float(np.degrees(angles.max())), float(np.degrees(np.median(angles)))


def test_spread_rotations_cover_so3_nearly_as_well_as_the_octahedral_group():
    probes = Rotation.random(4000, random_state=RNG_SEED)
    spread = spread_rotations(24, torch.float64).numpy()
    group_largest, group_median = _covering_degrees(Rotation.create_group("O").as_matrix(), probes)
    largest, median = _covering_degrees(spread, probes)
    assert largest <= 1.15 * group_largest and median <= 1.05 * group_median
    random_largest, random_median = _covering_degrees(scipy_rotations(24).as_matrix(), probes)
    assert largest < random_largest and median < random_median
    first_candidate = super_fibonacci_rotations(SPREAD_CANDIDATES, torch.float64)[0]
    torch.testing.assert_close(spread_rotations(1, torch.float64)[0], first_candidate)


def test_spread_rotations_are_distinct_and_the_first_n_of_a_larger_set():
    spread = spread_rotations(16, torch.float64)
    pairwise = geodesic_angle(spread[:, None], spread[None])
    assert pairwise[~torch.eye(16, dtype=torch.bool)].min() > math.radians(40)
    torch.testing.assert_close(spread_rotations(8, torch.float64), spread[:8])  # greedy: a prefix
    with pytest.raises(ValueError, match="at least 1"):
        spread_rotations(0)


def test_super_fibonacci_quaternions_have_the_uniform_second_moment():
    """A uniform distribution on the quaternion sphere has E[q qᵀ] = I / 4 (scipy's quaternions,
    sign-free)."""
    quaternions = Rotation.from_matrix(
        super_fibonacci_rotations(512, torch.float64).numpy()
    ).as_quat()
    np.testing.assert_allclose(quaternions.T @ quaternions / 512, np.eye(4) / 4, atol=5e-3)


def test_spread_yaws_are_evenly_spaced_about_up():
    yaws = spread_yaws(6, torch.float64)
    expected = Rotation.from_euler("y", np.arange(6)[:, None] * 60.0, degrees=True).as_matrix()
    np.testing.assert_allclose(yaws.numpy(), expected, atol=1e-12)
