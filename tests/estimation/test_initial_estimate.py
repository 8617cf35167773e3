"""Supplement B.3's initial estimates: translation = truth + U[−0.3, 0.3] per axis, scale U[0.7, 1.3] per axis,
a uniformly random rotation, the mean latent; fixed estimates depend only on their trajectory's seed."""

import math
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from estimation.initial_estimate import initial_estimate, sample_seed

N = 4000  # the statistical checks below are > 5 standard errors wide at this size
LATENT = torch.tensor([0.5, -1.0, 2.0, 0.25])


def truths(n, seed=0, dtype=torch.float32):
    return torch.randn(n, 3, generator=torch.Generator().manual_seed(seed), dtype=dtype) * 2.0


def draw(n=N, fixed=True, **kwargs):
    """(truth, estimate) of n trajectories, with fixed seeds or from the (seeded) global generator."""
    translation = truths(n)
    seeds = [sample_seed(7, i, i % 3) for i in range(n)] if fixed else None
    if not fixed:
        torch.manual_seed(11)
    return translation, initial_estimate(translation, LATENT, seeds=seeds, **kwargs)


@pytest.fixture(scope="module", params=[True, False], ids=["fixed", "global"])
def drawn(request):
    """N estimates with fixed seeds, and N from the seeded global generator (a fixture, not a module-level
    cache, so that every test session computes them with the code under test)."""
    return draw(N, request.param)


def test_translation_noise_fills_its_range_per_axis(drawn):
    translation, estimate = drawn
    noise = (estimate.p - translation).double()
    assert noise.abs().max() <= 0.3 + 1e-6
    # U[-0.3, 0.3]: the extremes are reached, mean 0, standard deviation 0.3 / sqrt(3)
    assert (noise.amin(0) < -0.29).all() and (noise.amax(0) > 0.29).all()
    torch.testing.assert_close(noise.mean(0), torch.zeros(3, dtype=torch.float64), atol=0.015, rtol=0)
    torch.testing.assert_close(noise.std(0), torch.full((3,), 0.3 / math.sqrt(3), dtype=torch.float64),
                               atol=0.01, rtol=0)
    # each axis draws its own noise, independent of the other axes and of the scale
    correlation = np.corrcoef(torch.cat([noise, estimate.s.double()], 1).T.numpy())
    assert np.abs(correlation - np.eye(6)).max() < 0.1


def test_scale_is_uniform_on_its_range_per_axis(drawn):
    _, estimate = drawn
    scale = estimate.s.double()
    assert scale.min() >= 0.7 and scale.max() <= 1.3
    assert (scale.amin(0) < 0.71).all() and (scale.amax(0) > 1.29).all()
    torch.testing.assert_close(scale.mean(0), torch.ones(3, dtype=torch.float64), atol=0.015, rtol=0)
    torch.testing.assert_close(scale.std(0), torch.full((3,), 0.6 / math.sqrt(12), dtype=torch.float64),
                               atol=0.01, rtol=0)


def test_other_ranges_are_respected():
    translation, estimate = draw(1000, True, translation_noise=0.05, scale_range=(2.0, 2.5))
    noise = estimate.p - translation
    assert noise.abs().max() <= 0.05 + 1e-6 and noise.abs().max() > 0.045
    assert estimate.s.min() >= 2.0 and estimate.s.max() <= 2.5
    assert estimate.s.min() < 2.02 and estimate.s.max() > 2.48


def test_rotations_are_uniform(drawn):
    """Haar-uniform rotations: proper, E[R] = 0, E[R_ij²] = 1/3, and the angle's CDF (θ − sin θ) / π."""
    _, estimate = drawn
    rotation = estimate.rotation().double()
    identity = torch.eye(3, dtype=torch.float64).expand(N, 3, 3)
    torch.testing.assert_close(rotation @ rotation.mT, identity, atol=1e-5, rtol=0)
    assert (torch.linalg.det(rotation) > 0).all()
    torch.testing.assert_close(rotation.mean(0), torch.zeros(3, 3, dtype=torch.float64), atol=0.05, rtol=0)
    torch.testing.assert_close(rotation.square().mean(0), torch.full((3, 3), 1 / 3, dtype=torch.float64),
                               atol=0.03, rtol=0)
    angle = torch.arccos(((rotation.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1)).numpy()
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
    """Every parameter on ``translation``'s device (the meta device stands in for an accelerator here)."""
    translation = torch.zeros(2, 3, device="meta", dtype=torch.float64)
    estimate = initial_estimate(translation, LATENT.to("meta", torch.float64), seeds=seeds)
    for value in estimate.as_tuple():
        assert value.device.type == "meta" and value.dtype == torch.float64


def test_fixed_estimates_depend_only_on_their_seed():
    """The same seed gives the same estimate whatever the batch around it, its position, the global RNG;
    different seeds give different estimates."""
    seeds = [sample_seed(0, instance, trajectory) for instance, trajectory in [(3, 0), (3, 1), (4, 0), (9, 2)]]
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
    assert len({tuple(row) for row in noise.tolist()}) == 4  # different trajectories, different estimates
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
    values = {sample_seed(seed, instance, trajectory) for seed in range(3) for instance in range(10)
              for trajectory in range(4)}
    assert len(values) == 3 * 10 * 4
    assert all(0 <= value < 2**63 for value in values)
    assert sample_seed(1, 2, 3) != sample_seed(1, 3, 2)
    code = "from estimation.initial_estimate import sample_seed; print(sample_seed(5, 17, 2))"
    outputs = set()
    for hash_seed in ("0", "12345"):
        env = {**os.environ, "PYTHONHASHSEED": hash_seed}
        outputs.add(subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                                   check=True, cwd=os.path.dirname(os.path.dirname(os.path.dirname(__file__))))
                    .stdout.strip())
    assert outputs == {str(sample_seed(5, 17, 2))}
