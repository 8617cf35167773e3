"""Supplement B.3's initial estimates: translation = truth + U[−0.3, 0.3] per axis, scale U[0.7,
1.3] per axis, a uniformly random rotation, the mean latent; fixed estimates depend only on their
trajectory's seed."""

import math
import os
import subprocess
import sys

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from estimation.initial_estimate import initial_estimate, sample_seed
from geometry.rotations import spread_rotations

N = 4000  # the statistical checks below are > 5 standard errors wide at this size
LATENT = torch.tensor([0.5, -1.0, 2.0, 0.25])


def truths(n, seed=0, dtype=torch.float32):
    return torch.randn(n, 3, generator=torch.Generator().manual_seed(seed), dtype=dtype) * 2.0


def draw(n=N, fixed=True, **kwargs):
    """(truth, estimate) of n trajectories, with fixed seeds or from the (seeded) global
    generator."""
    translation = truths(n)
    seeds = [sample_seed(7, i, i % 3) for i in range(n)] if fixed else None
    if not fixed:
        torch.manual_seed(11)
    return translation, initial_estimate(translation, LATENT, seeds=seeds, **kwargs)


@pytest.fixture(scope="module", params=[True, False], ids=["fixed", "global"])
def drawn(request):
    """N estimates with fixed seeds, and N from the seeded global generator (a fixture, not a
    module-level cache, so that every test session computes them with the code under test)."""
    return draw(N, request.param)


def test_translation_noise_fills_its_range_per_axis(drawn):
    translation, estimate = drawn
    noise = (estimate.p - translation).double()
    assert noise.abs().max() <= 0.3 + 1e-6
    # U[-0.3, 0.3]: the extremes are reached, mean 0, standard deviation 0.3 / sqrt(3)
    assert (noise.amin(0) < -0.29).all() and (noise.amax(0) > 0.29).all()
    torch.testing.assert_close(
        noise.mean(0), torch.zeros(3, dtype=torch.float64), atol=0.015, rtol=0
    )
    torch.testing.assert_close(
        noise.std(0), torch.full((3,), 0.3 / math.sqrt(3), dtype=torch.float64), atol=0.01, rtol=0
    )
    # each axis draws its own noise, independent of the other axes and of the scale
    correlation = np.corrcoef(torch.cat([noise, estimate.s.double()], 1).T.numpy())
    assert np.abs(correlation - np.eye(6)).max() < 0.1


def test_scale_is_uniform_on_its_range_per_axis(drawn):
    _, estimate = drawn
    scale = estimate.s.double()
    assert scale.min() >= 0.7 and scale.max() <= 1.3
    assert (scale.amin(0) < 0.71).all() and (scale.amax(0) > 1.29).all()
    torch.testing.assert_close(
        scale.mean(0), torch.ones(3, dtype=torch.float64), atol=0.015, rtol=0
    )
    torch.testing.assert_close(
        scale.std(0), torch.full((3,), 0.6 / math.sqrt(12), dtype=torch.float64), atol=0.01, rtol=0
    )


def test_other_ranges_are_respected():
    translation, estimate = draw(1000, True, translation_noise=0.05, scale_range=(2.0, 2.5))
    noise = estimate.p - translation
    assert noise.abs().max() <= 0.05 + 1e-6 and noise.abs().max() > 0.045
    assert estimate.s.min() >= 2.0 and estimate.s.max() <= 2.5
    assert estimate.s.min() < 2.02 and estimate.s.max() > 2.48


def test_rotations_are_uniform(drawn):
    """Haar-uniform rotations: proper, E[R] = 0, E[R_ij²] = 1/3, and the angle's CDF (θ − sin θ) /
    π."""
    _, estimate = drawn
    rotation = estimate.rotation().double()
    identity = torch.eye(3, dtype=torch.float64).expand(N, 3, 3)
    torch.testing.assert_close(rotation @ rotation.mT, identity, atol=1e-5, rtol=0)
    assert (torch.linalg.det(rotation) > 0).all()
    torch.testing.assert_close(
        rotation.mean(0), torch.zeros(3, 3, dtype=torch.float64), atol=0.05, rtol=0
    )
    torch.testing.assert_close(
        rotation.square().mean(0), torch.full((3, 3), 1 / 3, dtype=torch.float64), atol=0.03, rtol=0
    )
    angle = torch.arccos(
        ((rotation.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1)
    ).numpy()
    for theta in (math.pi / 4, math.pi / 2, 3 * math.pi / 4):
        assert abs((angle <= theta).mean() - (theta - math.sin(theta)) / math.pi) < 0.03


@pytest.mark.parametrize("dtype", [torch.float64, torch.bfloat16])
def test_latent_is_the_mean_latent_and_dtype_follows_the_translation(dtype):
    translation = truths(5, dtype=dtype)
    estimate = initial_estimate(translation, LATENT, seeds=[1, 2, 3, 4, 5])
    assert estimate.z.shape == (5, 4) and (estimate.z == LATENT).all()
    for value in estimate.as_tuple()[:4]:
        assert value.dtype == dtype and value.shape == (5, 3)
    with pytest.raises(ValueError, match=r"^seeds: need one per trajectory \(5\), got 2$"):
        initial_estimate(translation, LATENT, seeds=[1, 2])


@pytest.mark.parametrize("seeds", [None, [1, 2]])
def test_estimate_is_on_the_translations_device(seeds):
    """Every parameter on ``translation``'s device (the meta device stands in for an accelerator
    here)."""
    translation = torch.zeros(2, 3, device="meta", dtype=torch.float64)
    estimate = initial_estimate(translation, LATENT.to("meta", torch.float64), seeds=seeds)
    for value in estimate.as_tuple():
        assert value.device.type == "meta" and value.dtype == torch.float64


def test_fixed_estimates_depend_only_on_their_seed():
    """The same seed gives the same estimate whatever the batch around it, its position, the global
    RNG; different seeds give different estimates."""
    seeds = [
        sample_seed(0, instance, trajectory)
        for instance, trajectory in [(3, 0), (3, 1), (4, 0), (9, 2)]
    ]
    translation = truths(4)
    torch.manual_seed(0)
    full = initial_estimate(translation, LATENT, seeds=seeds)
    torch.manual_seed(123)
    order = [2, 0, 3, 1]
    shuffled = initial_estimate(translation[order], LATENT, seeds=[seeds[i] for i in order])
    single = initial_estimate(translation[1:2], LATENT, seeds=seeds[1:2])
    pair = initial_estimate(translation[[3, 1]], LATENT, seeds=[seeds[3], seeds[1]])
    for name in ("p", "d_g", "d_r", "s"):
        value = getattr(full, name)
        assert torch.equal(getattr(shuffled, name), value[order])
        assert torch.equal(getattr(single, name)[0], value[1])
        assert torch.equal(getattr(pair, name), value[[3, 1]])
    noise = full.p - translation
    # different trajectories, different estimates
    assert len({tuple(row) for row in noise.tolist()}) == 4
    assert len({tuple(row) for row in full.s.tolist()}) == 4
    assert len({tuple(row) for row in full.d_g.tolist()}) == 4
    # without seeds the draw follows the global generator
    torch.manual_seed(5)
    first = initial_estimate(translation, LATENT)
    torch.manual_seed(5)
    again = initial_estimate(translation, LATENT)
    second = initial_estimate(translation, LATENT)
    assert torch.equal(first.p, again.p) and not torch.equal(first.p, second.p)


def test_sample_seed_is_a_function_of_its_arguments_only():
    values = {
        sample_seed(seed, instance, trajectory)
        for seed in range(3)
        for instance in range(10)
        for trajectory in range(4)
    }
    assert len(values) == 3 * 10 * 4
    assert all(0 <= value < 2**63 for value in values)
    assert sample_seed(1, 2, 3) != sample_seed(1, 3, 2)
    code = "from estimation.initial_estimate import sample_seed; print(sample_seed(5, 17, 2))"
    outputs = set()
    for hash_seed in ("0", "12345"):
        env = {**os.environ, "PYTHONHASHSEED": hash_seed}
        outputs.add(
            subprocess.run(
                [sys.executable, "-c", code],
                env=env,
                capture_output=True,
                text=True,
                check=True,
                cwd=os.path.dirname(os.path.dirname(os.path.dirname(__file__))),
            ).stdout.strip()
        )
    assert outputs == {str(sample_seed(5, 17, 2))}


def true_rotations(n, seed=3):
    return torch.as_tensor(Rotation.random(n, random_state=seed).as_matrix(), dtype=torch.float32)


def angles_to(rotation, truth):
    """Geodesic angles in degrees, through scipy (an independent reference)."""
    relative = rotation.double() @ truth.double().mT
    return np.degrees(Rotation.from_matrix(relative.numpy()).magnitude())


def test_haar_draws_what_it_drew_before_the_other_modes():
    """The default mode keeps today's fixed starts: noise, scale, then a normalised Gaussian
    quaternion."""
    seeds = [sample_seed(0, i, 0) for i in range(6)]
    translation = truths(6)
    estimate = initial_estimate(translation, LATENT, seeds=seeds, rotation=true_rotations(6))
    for i, seed in enumerate(seeds):
        generator = torch.Generator().manual_seed(seed)
        torch.rand(6, generator=generator)
        quaternion = torch.randn(4, generator=generator, dtype=torch.float64).numpy()
        expected = Rotation.from_quat(quaternion[[1, 2, 3, 0]]).as_matrix()
        np.testing.assert_allclose(estimate.rotation()[i].double().numpy(), expected, atol=2e-6)


@pytest.mark.parametrize("max_deg", [0.0, 15.0, 90.0, 180.0])
def test_axis_angle_turns_the_truth_by_a_uniform_angle_about_a_uniform_axis(max_deg):
    translation, truth = truths(N), true_rotations(N)
    seeds = [sample_seed(7, i, 0) for i in range(N)]
    estimate = initial_estimate(
        translation,
        LATENT,
        seeds=seeds,
        rotation=truth,
        rotation_mode="axis_angle",
        rotation_max_deg=max_deg,
    )
    angle = angles_to(estimate.rotation(), truth)
    if max_deg == 0.0:
        np.testing.assert_allclose(angle, 0.0, atol=0.05)
        return
    assert angle.max() <= max_deg + 0.05 and angle.max() > 0.98 * max_deg
    for fraction in (0.25, 0.5, 0.75):  # the angle's CDF is linear
        assert abs((angle <= fraction * max_deg).mean() - fraction) < 0.03
    axis = Rotation.from_matrix(
        (estimate.rotation().double() @ truth.double().mT).numpy()
    ).as_rotvec()
    axis = axis / np.linalg.norm(axis, axis=1, keepdims=True)
    np.testing.assert_allclose(axis.mean(0), 0.0, atol=0.05)
    np.testing.assert_allclose((axis**2).mean(0), 1 / 3, atol=0.03)


def test_yaw_keeps_the_objects_up_axis_and_draws_a_uniform_yaw():
    translation, truth = truths(N), true_rotations(N)
    estimate = initial_estimate(
        translation,
        LATENT,
        seeds=[sample_seed(2, i, 1) for i in range(N)],
        rotation=truth,
        rotation_mode="yaw",
    )
    rotation = estimate.rotation().double()
    torch.testing.assert_close(rotation[:, :, 1], truth.double()[:, :, 1], atol=1e-5, rtol=0)
    # the turn in the object frame is about +Y by a yaw uniform in [0, 360)
    turn = Rotation.from_matrix((truth.double().mT @ rotation).numpy()).as_rotvec()
    np.testing.assert_allclose(turn[:, [0, 2]], 0.0, atol=1e-4)
    yaw = np.degrees(np.arctan2(np.sin(turn[:, 1]), np.cos(turn[:, 1]))) % 360
    for quarter in (90, 180, 270):
        assert abs((yaw <= quarter).mean() - quarter / 360) < 0.03


def test_translation_and_scale_do_not_depend_on_the_rotation_mode():
    translation, truth = truths(8), true_rotations(8)
    seeds = [sample_seed(1, i, 2) for i in range(8)]
    drawn = [
        initial_estimate(translation, LATENT, seeds=seeds, rotation=truth, rotation_mode=mode)
        for mode in ("haar", "axis_angle", "yaw")
    ]
    for other in drawn[1:]:
        assert torch.equal(other.p, drawn[0].p) and torch.equal(other.s, drawn[0].s)
        assert not torch.allclose(other.rotation(), drawn[0].rotation())


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (
            {"rotation_mode": "uniform"},
            r"init_rotation must be one of \('haar', 'axis_angle', 'yaw'\), got 'uniform'",
        ),
        (
            {"rotation_mode": "axis_angle", "rotation_max_deg": 200.0},
            r"init_rotation_max_deg must lie in \[0, 180\]",
        ),
        (
            {"rotation_mode": "axis_angle", "rotation_max_deg": -1.0},
            r"init_rotation_max_deg must lie in \[0, 180\]",
        ),
        (
            {"rotation_mode": "yaw"},
            r"rotation_mode 'yaw' turns the true rotation: pass rotation as \(3, 3, 3\), "
            r"got None",
        ),
    ],
)
def test_bad_rotation_settings_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        initial_estimate(truths(3), LATENT, seeds=[1, 2, 3], **kwargs)


def test_multi_starts_share_translation_and_scale_and_cover_the_rotations():
    """H starts of a trajectory: its single start's translation and scale, rotations ``G·Qᵢ`` (haar:
    the spread turned by one Haar draw per trajectory, scipy checks the relative turns) or H evenly
    spaced yaws."""
    translation, truth = truths(5), true_rotations(5)
    seeds = [sample_seed(3, i, 0) for i in range(5)]
    single = initial_estimate(translation, LATENT, seeds=seeds, rotation=truth)
    many = initial_estimate(translation, LATENT, seeds=seeds, rotation=truth, starts=6)
    assert many.p.shape == (30, 3) and many.z.shape == (30, 4)
    torch.testing.assert_close(many.p, single.p.repeat_interleave(6, dim=0), rtol=0, atol=0)
    torch.testing.assert_close(many.s, single.s.repeat_interleave(6, dim=0), rtol=0, atol=0)
    spread = spread_rotations(6, torch.float64).numpy()
    rotation = many.rotation().double().numpy().reshape(5, 6, 3, 3)
    for b in range(5):  # the same Haar offset as the single start, then the spread
        np.testing.assert_allclose(
            rotation[b], single.rotation()[b].double().numpy() @ spread, atol=2e-6
        )
    yaws = initial_estimate(
        translation, LATENT, seeds=seeds, rotation=truth, rotation_mode="yaw", starts=4
    )
    turns = Rotation.from_matrix(
        (truth.double().repeat_interleave(4, 0).mT @ yaws.rotation().double()).numpy()
    )
    angle = np.degrees(turns.as_rotvec()[:, 1]).reshape(5, 4)
    np.testing.assert_allclose(turns.as_rotvec()[:, [0, 2]], 0.0, atol=1e-4)
    np.testing.assert_allclose((np.diff(angle, axis=1) + 180) % 360 - 180, 90.0, atol=1e-3)
    with pytest.raises(ValueError, match="starts must be at least 1"):
        initial_estimate(translation, LATENT, seeds=seeds, starts=0)
