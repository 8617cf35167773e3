"""Smoke test of benchmarks.deepddf_speed on tiny networks and images (a few seconds)."""

import math

import pytest
import torch
from torch.nn import functional as F

from benchmarks import deepddf_flops as flops
from benchmarks import deepddf_speed as speed
from networks.deepddf import DeepDDF
from networks.deepddf_config import DeepDDFConfig

SMALL = DeepDDFConfig(
    latent_dim=16,
    decoder_fc_dim=64,
    num_upsamplings=3,
    samples_per_ray=8,
    first_dim=26,
    hidden_dim=32,
    num_layers=6,
    skip_layer=4,
)


def independent_flops(c: DeepDDFConfig, pixels: int) -> int:
    """2 · multiply-adds from the config's numbers alone (supplement A.1's layer list)."""
    channels = c.decoder_fc_dim // 2**c.num_upsamplings
    ray = c.first_dim + 6
    fan_ins = [c.samples_per_ray * channels, ray] + [c.hidden_dim] * (c.num_layers - 2)
    fan_ins[c.skip_layer - 1] += (
        ray  # layer `skip_layer` (1-based) also sees the first layer's vector
    )
    fan_outs = [c.first_dim] + [c.hidden_dim] * (c.num_layers - 2) + [1]
    mlp = sum(2 * i * o for i, o in zip(fan_ins, fan_outs, strict=True))
    decoder = 2 * c.latent_dim * c.decoder_fc_dim
    for level in range(c.num_upsamplings):  # input grid 2^level per side, kernel 4³
        c_in = c.decoder_fc_dim // 2**level
        # from a single voxel only the 2³ central taps reach the output
        taps = 2**3 if level == 0 else 4**3
        decoder += 2 * c_in * (c_in // 2) * taps * (2**level) ** 3
    return decoder + pixels * mlp


@pytest.fixture(autouse=True)
def _tiny_networks(monkeypatch):
    monkeypatch.setitem(speed.NETWORKS, "small", SMALL)


@pytest.mark.parametrize("name", ["small", "tiny", "paper"])
def test_flop_count_matches_an_independent_count(name):
    config = speed.NETWORKS[name]
    model = DeepDDF(config)
    assert flops.flops_per_image(model, 12, 10) == independent_flops(config, 120)


def naive_entering_rays(
    intrinsics: torch.Tensor, cam_to_obj: torch.Tensor, size: int, radius: float
) -> int:
    """Pixels whose ray (through the pixel centre, OpenCV) crosses the ball of ``radius`` ahead of
    the camera."""
    inverse_k, rotation, origin = (
        torch.linalg.inv(intrinsics[0].double()),
        cam_to_obj[0, :3, :3].double(),
        cam_to_obj[0, :3, 3].double(),
    )
    count = 0
    for v in range(size):
        for u in range(size):
            direction = rotation @ (inverse_k @ torch.tensor([u, v, 1.0], dtype=torch.float64))
            direction = direction / direction.norm()
            b, c = float(origin @ direction), float(origin @ origin) - radius**2
            count += b * b - c > 0 and -b + math.sqrt(max(b * b - c, 0.0)) > 0
    return count


def test_flop_count_agrees_with_flop_counter_mode():
    model = speed.build_model("small")
    _, intrinsics, cam_to_obj = speed.views(model, 1)
    radius = model.config.surface_radius
    rays = flops.entering_rays(intrinsics(16), cam_to_obj, 16, radius)
    # some rays are skipped
    assert rays == naive_entering_rays(intrinsics(16), cam_to_obj, 16, radius) < 16 * 16
    analytical = flops.flops_per_image(model, 16, 16, rays)
    counted = speed.counted_flops(model, 16, chunk_rays=100)
    # FlopCounterMode also counts the 3×3 ray-geometry products, nothing else
    assert analytical <= counted <= analytical * 1.01


def test_measure_returns_sane_numbers():
    result = speed.measure("small", 16, "fp32", repeats=2, chunk_rays=100)
    _, intrinsics, cam_to_obj = speed.views(DeepDDF(SMALL), 1)
    rays = naive_entering_rays(intrinsics(16), cam_to_obj, 16, SMALL.surface_radius)
    assert result.flops == independent_flops(SMALL, rays)
    for value in (
        result.seconds,
        result.rays_per_second,
        result.achieved_gflops,
        result.gemm_gflops,
        result.fraction,
        result.peak_bytes + 1,
    ):
        assert value > 0 and math.isfinite(value)
    assert result.rays_per_second == pytest.approx(256 / result.seconds)
    assert result.achieved_gflops == pytest.approx(result.flops / result.seconds / 1e9)
    assert len(result.all_seconds) == len(result.all_fractions) == 2
    stages = result.stages
    assert set(stages) == {"decoder", "sampling", "mlp", "rest", "total"}
    assert all(stages[k] >= 0 for k in stages) and stages["mlp"] > 0 and stages["sampling"] > 0
    assert sum(stages[k] for k in ("decoder", "sampling", "mlp", "rest")) >= stages["total"] * 0.999


def test_bf16_agreement_and_report():
    model = speed.build_model("small")
    latent, intrinsics, cam_to_obj = speed.views(model, 2)
    agreement = speed.bf16_agreement(model, latent, intrinsics(12), cam_to_obj, 12, chunk_rays=50)
    assert agreement.views == 2 and agreement.size == 12
    assert (
        0 <= agreement.mean_abs <= agreement.max_abs < 0.5 * max(agreement.mean_fp32, 1e-6) + 0.05
    )
    assert 0 <= agreement.mask_disagreement <= 1 and 0 <= agreement.both_hit <= 1
    row = speed.format_agreement([("small", agreement)]).splitlines()[-1]
    assert row.startswith("| small | 2 | 12² |")


def test_main_prints_one_row_per_configuration(capsys):
    speed.main(
        [
            "--networks",
            "small",
            "--sizes",
            "8",
            "--dtypes",
            "fp32",
            "bf16",
            "--repeats",
            "1",
            "--chunk-rays",
            "32",
            "--in-process",
            "--agreement-size",
            "8",
            "--agreement-views",
            "1",
            "--square-gemm",
            "64",
            "--threads",
            str(torch.get_num_threads()),
        ]
    )
    out = capsys.readouterr().out
    assert "| small | 8² | fp32 |" in out and "| small | 8² | bf16 |" in out
    assert "bf16 matrix units:" in out and "fp32 vs bf16" in out


@pytest.mark.slow
def test_subprocess_probe_reports_peak_memory():
    result = speed.measure_in_subprocess("tiny", 16, "fp32", repeats=1, chunk_rays=64, threads=1)
    assert result.network == "tiny" and result.seconds > 0 and result.peak_bytes >= 0


def test_fast_trilinear_sampling_matches_grid_sample():
    """The CPU sampler (embedding_bag over a channels-last table) against the grid_sample reference,
    values and gradients, with a batch and samples outside the cube."""
    torch.manual_seed(0)
    model = DeepDDF(SMALL).double()
    grid = torch.randn(2, model.decoder.channels, 8, 8, 8, dtype=torch.float64, requires_grad=True)
    entry = F.normalize(torch.randn(2, 40, 3, dtype=torch.float64), dim=-1)
    direction = F.normalize(-entry + 0.6 * torch.randn(2, 40, 3, dtype=torch.float64), dim=-1)
    entry.requires_grad_(True)
    fast = model._ray_features_table(grid, entry, direction)
    reference = model._ray_features_grid_sample(grid, entry, direction)
    torch.testing.assert_close(fast, reference)
    assert (reference == 0).any() and (reference != 0).any()
    weights = torch.randn_like(fast)
    fast_grads = torch.autograd.grad((fast * weights).sum(), [grid, entry])
    reference_grads = torch.autograd.grad((reference * weights).sum(), [grid, entry])
    for a, b in zip(fast_grads, reference_grads, strict=True):
        torch.testing.assert_close(a, b)


def test_fast_trilinear_sampling_gives_zero_features_for_non_finite_rays():
    model = DeepDDF(SMALL)
    grid = torch.randn(1, model.decoder.channels, 8, 8, 8)
    entry = F.normalize(torch.randn(1, 4, 3), dim=-1)
    entry[0, 1] = float("nan")
    entry[0, 2, 0] = float("inf")
    features = model._ray_features_table(grid, entry, -entry)
    torch.testing.assert_close(features, model._ray_features_grid_sample(grid, entry, -entry))
    assert (features[0, 1:3] == 0).all()
