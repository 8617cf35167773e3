"""Smoke test of benchmarks.transposer_speed on the tiny networks, 32² images, 3 views, 4 iterations."""

import json
import time

import pytest
import torch

from benchmarks import transposer_speed as speed
from lightning_modules import estimation_loop

SIZE, VIEWS, ITERATIONS, CROP = 32, 3, 4, 32


@pytest.fixture(scope="module")
def tiny():
    """The tiny networks and a batch of two copies of the synthetic trajectory."""
    network, deepddf = speed.build_networks("tiny", torch.device("cpu"))
    return network, deepddf, speed.synthetic_scene(deepddf, VIEWS, SIZE, batch=2)


def measure(tiny, repeats=1):
    network, deepddf, scene = tiny
    return speed.measure("tiny", network, deepddf, scene, ITERATIONS, CROP, repeats, square_gemm=64)


def test_scene_frames_and_masks(tiny):
    _, deepddf, scene = tiny
    views = scene.views
    assert views.depth.shape == views.mask.shape == (2, VIEWS, SIZE, SIZE)
    torch.testing.assert_close(views.cam_to_world[:, 0], torch.eye(4).expand(2, 4, 4))  # world = first camera
    assert views.mask.flatten(2).any(-1).all()  # mask_box needs every observed mask
    # every camera looks at the object: its centre lies ~1.5 units ahead of the camera's optical axis
    truth_centre = views.cam_to_world[0].inverse() @ torch.cat([scene.initial.p[0] - 0.1, torch.ones(1)])
    assert truth_centre[:, :2].abs().max() < 1e-4
    torch.testing.assert_close(truth_centre[:, 2], torch.full((VIEWS,), speed.CAMERA_DISTANCE))
    assert scene.initial.z.shape == (2, deepddf.latent_dim)


def test_split_sums_to_one_and_counts_every_call(tiny, monkeypatch):
    """Independent counts: render_depth's calls and rendered views, and backbone calls and images, seen by
    a wrapper and a forward hook installed outside the benchmark's own timers."""
    network, _, _ = tiny
    rendered, backbone_images = [], []
    original = estimation_loop.render_depth

    def counting_render(model, latent, *args, **kwargs):
        rendered.append(latent.shape[0])
        return original(model, latent, *args, **kwargs)

    monkeypatch.setattr(estimation_loop, "render_depth", counting_render)
    handle = network.features.backbone.register_forward_hook(lambda m, inputs, out: backbone_images.append(
        inputs[0].shape[0]))
    try:
        result = measure(tiny, repeats=2)
    finally:
        handle.remove()
    assert estimation_loop.render_depth is counting_render  # the benchmark restored what it patched
    assert "forward" not in vars(network) and "forward" not in vars(network.features)

    estimates = 1 + 2  # warm-up + repeats
    schedule = [min(1 + t // 2, VIEWS) for t in range(ITERATIONS)]  # the loop's views per iteration
    assert rendered == [2 * k for k in schedule] * estimates  # batch 2: one call per iteration, views batched
    assert backbone_images == [3 * 2 * k for k in schedule] * estimates  # 3 images per active view
    assert result.calls == {"rendering": ITERATIONS, "backbone": ITERATIONS, "network": ITERATIONS}
    assert result.active_views == schedule

    assert set(result.fractions) == set(speed.PARTS)
    assert all(0.0 <= share <= 1.0 for share in result.fractions.values())
    assert sum(result.fractions.values()) == pytest.approx(1.0, abs=1e-6)
    assert result.fractions["rendering"] > 0 and result.fractions["backbone"] > 0
    assert result.seconds_per_estimate == pytest.approx(ITERATIONS * result.seconds_per_iteration)
    assert result.seconds_per_estimate in result.all_seconds and len(result.all_seconds) == 2
    parts = sum(result.seconds_per_iteration_parts.values())
    assert parts == pytest.approx(result.seconds_per_iteration, rel=1e-6)
    assert result.gemm_gflops > 0 and len(result.all_gemm_gflops) == 2


def test_time_is_charged_to_the_part_that_spends_it(tiny, monkeypatch):
    """A sleep added inside rendering and inside the backbone shows up in those parts, not elsewhere."""
    network, _, _ = tiny
    pause = 0.1
    original_render, original_features = estimation_loop.render_depth, network.features.forward

    def slow_render(*args, **kwargs):
        time.sleep(pause)
        return original_render(*args, **kwargs)

    def slow_features(*args, **kwargs):
        time.sleep(pause)
        return original_features(*args, **kwargs)

    monkeypatch.setattr(estimation_loop, "render_depth", slow_render)
    monkeypatch.setattr(network.features, "forward", slow_features)
    per_iteration = measure(tiny).seconds_per_iteration_parts
    assert per_iteration["rendering"] >= pause and per_iteration["backbone"] >= pause
    assert per_iteration["transformer_heads"] < pause and per_iteration["rest"] < pause


def test_main_prints_the_table_and_writes_json(tmp_path, capsys):
    out = tmp_path / "speed.json"
    speed.main(["--networks", "tiny", "--size", str(SIZE), "--views", str(VIEWS), "--iterations", str(ITERATIONS),
                "--repeats", "1", "--crop-size", str(CROP), "--device", "cpu", "--square-gemm", "64",
                "--threads", str(torch.get_num_threads()), "--json", str(out)])
    printed = capsys.readouterr().out
    assert f"| network | size | views | s/iteration | s/estimate ({ITERATIONS} it.) | DeepDDF rendering %" in printed
    assert f"| tiny | {SIZE}² | {VIEWS} |" in printed
    saved = json.loads(out.read_text())
    assert saved["results"][0]["calls"]["rendering"] == ITERATIONS
    assert set(saved["results"][0]["seconds_per_iteration_parts"]) == set(speed.PARTS)
