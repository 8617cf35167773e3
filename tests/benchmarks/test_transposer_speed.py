"""Smoke test of benchmarks.transposer_speed on the tiny networks, 32² images, 3 views, 4
iterations."""

import contextlib
import json
import time

import pytest
import torch

from benchmarks import synthetic_scene
from benchmarks import transposer_speed as speed
from estimation import loop as estimation_loop

SIZE, VIEWS, ITERATIONS, CROP = 32, 3, 4, 32


@pytest.fixture(scope="module")
def tiny():
    """The tiny networks and a batch of two copies of the synthetic trajectory."""
    network, deepddf = synthetic_scene.build_networks("tiny", torch.device("cpu"))
    return network, deepddf, synthetic_scene.synthetic_scene(deepddf, VIEWS, SIZE, batch=2)


def measure(tiny, repeats=1):
    network, deepddf, scene = tiny
    return speed.measure("tiny", network, deepddf, scene, ITERATIONS, CROP, repeats, square_gemm=64)


def test_scene_frames_and_masks(tiny):
    _, deepddf, scene = tiny
    views = scene.views
    assert views.depth.shape == views.mask.shape == (2, VIEWS, SIZE, SIZE)
    # world = first camera
    torch.testing.assert_close(views.cam_to_world[:, 0], torch.eye(4).expand(2, 4, 4))
    assert views.mask.flatten(2).any(-1).all()  # mask_box needs every observed mask
    # every camera looks at the object: its centre lies ~1.5 units ahead of the camera's optical
    # axis
    truth_centre = views.cam_to_world[0].inverse() @ torch.cat(
        [scene.initial.p[0] - 0.1, torch.ones(1)]
    )
    assert truth_centre[:, :2].abs().max() < 1e-4
    torch.testing.assert_close(
        truth_centre[:, 2], torch.full((VIEWS,), synthetic_scene.CAMERA_DISTANCE)
    )
    assert scene.initial.z.shape == (2, deepddf.config.latent_dim)


@contextlib.contextmanager
def hooks(*registrations):
    """Forward (pre-)hooks ``(module, "register_forward_pre_hook" | "register_forward_hook",
    hook)``, removed on exit."""
    handles = [getattr(module, register)(hook) for module, register, hook in registrations]
    try:
        yield
    finally:
        for handle in handles:
            handle.remove()


def test_loop_sections_enclose_rendering_and_the_network():
    """The loop's ``sections``: rendering then network, once per iteration (no latent gradient for
    the paper's network), and DeepDDF is queried only inside "rendering", the backbone only inside
    "network" (seen by forward pre-hooks, not by names)."""
    network, deepddf = synthetic_scene.build_networks("tiny", torch.device("cpu"))
    scene = synthetic_scene.synthetic_scene(deepddf, VIEWS, SIZE, batch=1)
    entered, open_sections, deepddf_in, features_in = [], [], [], []

    @contextlib.contextmanager
    def sections(name):
        entered.append(name)
        open_sections.append(name)
        try:
            yield
        finally:
            open_sections.pop()

    with (
        hooks(
            (
                deepddf,
                "register_forward_pre_hook",
                lambda m, i: deepddf_in.append(tuple(open_sections)),
            ),
            (
                network.features,
                "register_forward_pre_hook",
                lambda m, i: features_in.append(tuple(open_sections)),
            ),
        ),
        torch.inference_mode(),
    ):
        estimation_loop.estimate_shape_and_pose(
            network,
            deepddf,
            scene.views,
            scene.initial,
            iterations=ITERATIONS,
            crop_size=CROP,
            sections=sections,
        )
    # the last: not here
    assert set(estimation_loop.SECTIONS) == {
        "rendering",
        "network",
        "latent_gradient",
    }
    assert entered == ["rendering", "network"] * ITERATIONS
    assert deepddf_in and set(deepddf_in) == {("rendering",)}
    assert features_in == [("network",)] * ITERATIONS


def test_split_sums_to_one_and_counts_every_call(tiny):
    """Independent counts of rendered views and backbone images, seen by forward pre-hooks on
    DeepDDF and on the ResNet (registered outside the benchmark's own timers), against the
    benchmark's sections."""
    network, deepddf, _ = tiny
    rendered, backbone_images = [], []
    with hooks(
        (
            deepddf,
            "register_forward_pre_hook",
            lambda m, inputs: rendered.append(inputs[0].shape[0]),
        ),
        (
            network.features.backbone,
            "register_forward_pre_hook",
            lambda m, inputs: backbone_images.append(inputs[0].shape[0]),
        ),
    ):
        result = measure(tiny, repeats=2)
    # removed
    assert not network.features._forward_pre_hooks and not network.features._forward_hooks

    estimates = 1 + 2  # warm-up + repeats
    schedule = [min(1 + t // 2, VIEWS) for t in range(ITERATIONS)]  # the loop's views per iteration
    # batch 2, 32² pixels: one DeepDDF call (one chunk) per iteration, the active views batched
    assert rendered == [2 * k for k in schedule] * estimates
    assert backbone_images == [3 * 2 * k for k in schedule] * estimates  # 3 images per active view
    # the sections: one rendering and one network section per iteration, one backbone call in each
    # the paper's network takes no gradient step
    assert result.calls == {
        "rendering": ITERATIONS,
        "backbone": ITERATIONS,
        "network": ITERATIONS,
        "latent_gradient": 0,
    }
    assert all(seconds > 0 for calls in result.call_seconds.values() for seconds in calls)
    assert result.active_views == schedule

    assert set(result.fractions) == set(speed.PARTS)
    assert all(0.0 <= share <= 1.0 for share in result.fractions.values())
    assert sum(result.fractions.values()) == pytest.approx(1.0, abs=1e-6)
    assert result.fractions["rendering"] > 0 and result.fractions["backbone"] > 0
    assert result.seconds_per_iteration_parts["rendering"] > 0
    assert result.seconds_per_estimate == pytest.approx(ITERATIONS * result.seconds_per_iteration)
    assert result.seconds_per_estimate in result.all_seconds and len(result.all_seconds) == 2
    parts = sum(result.seconds_per_iteration_parts.values())
    assert parts == pytest.approx(result.seconds_per_iteration, rel=1e-6)
    # the timed calls are disjoint and inside the estimate: nothing is counted twice or clamped away
    rendering, backbone, whole_network = (
        sum(result.call_seconds[k]) for k in ("rendering", "backbone", "network")
    )
    assert backbone < whole_network and rendering + whole_network < result.seconds_per_estimate
    assert result.gemm_gflops > 0 and len(result.all_gemm_gflops) == 2


def test_a_part_the_loop_no_longer_times_is_an_error(tiny):
    """Without the loop's sections (as if it stopped entering them) the check fails instead of
    reading 0 s."""
    network, deepddf, scene = tiny
    timers = speed.PartTimers(network, torch.device("cpu"))
    with timers.active():
        speed.run_estimate(network, deepddf, scene, ITERATIONS, CROP)  # sections not passed
    assert timers.seconds["rendering"] == [] and len(timers.seconds["backbone"]) == ITERATIONS
    with pytest.raises(RuntimeError, match="'rendering': 0.*expected.*'rendering': 4"):
        timers.check(ITERATIONS)


def test_the_latent_gradient_is_its_own_part():
    """With the gradient-informed latent step, DeepDDF also runs (with a gradient) once per
    iteration inside the "latent_gradient" section, which the split charges to its own part."""
    network, deepddf = synthetic_scene.build_networks(
        "tiny", torch.device("cpu"), latent_gradient_step=0.1
    )
    scene = synthetic_scene.synthetic_scene(deepddf, VIEWS, SIZE, batch=2)
    inside = []
    timers = speed.PartTimers(network, torch.device("cpu"))
    with hooks(
        (
            deepddf,
            "register_forward_pre_hook",
            lambda m, inputs: inside.append(torch.is_grad_enabled()),
        )
    ):
        result = speed.measure("tiny", network, deepddf, scene, ITERATIONS, CROP, 1, square_gemm=64)
    # rendering, then the direction; warm-up + 1 repeat
    assert inside == [False, True] * ITERATIONS * 2
    assert result.calls["latent_gradient"] == ITERATIONS and result.fractions["latent_gradient"] > 0
    assert sum(result.fractions.values()) == pytest.approx(1.0, abs=1e-6)
    with timers.active():
        speed.run_estimate(network, deepddf, scene, ITERATIONS, CROP, timers.section)
    timers.seconds["latent_gradient"].pop()
    with pytest.raises(RuntimeError, match="'latent_gradient': 3"):
        timers.check(ITERATIONS)


def test_time_is_charged_to_the_part_that_spends_it(tiny):
    """A sleep added inside rendering (a pre-hook on DeepDDF, called once per render at 32²) and
    inside the backbone (a pre-hook on the ResNet) shows up in those parts, not elsewhere."""
    network, deepddf, _ = tiny
    # well above the other parts' time per iteration on a loaded 2-core machine (rest ~0.04-0.09 s)
    pause = 0.2

    def sleep(module, inputs):
        time.sleep(pause)

    with hooks(
        (deepddf, "register_forward_pre_hook", sleep),
        (network.features.backbone, "register_forward_pre_hook", sleep),
    ):
        per_iteration = measure(tiny).seconds_per_iteration_parts
    assert per_iteration["rendering"] >= pause and per_iteration["backbone"] >= pause
    assert per_iteration["transformer_heads"] < pause and per_iteration["rest"] < pause


def test_main_prints_the_table_and_writes_json(tmp_path, capsys):
    out = tmp_path / "speed.json"
    speed.main(
        [
            "--networks",
            "tiny",
            "--size",
            str(SIZE),
            "--views",
            str(VIEWS),
            "--iterations",
            str(ITERATIONS),
            "--repeats",
            "1",
            "--crop-size",
            str(CROP),
            "--device",
            "cpu",
            "--square-gemm",
            "64",
            "--threads",
            str(torch.get_num_threads()),
            "--json",
            str(out),
        ]
    )
    printed = capsys.readouterr().out
    assert (
        f"| network | size | views | s/iteration | s/estimate ({ITERATIONS} it.) | DeepDDF "
        "rendering %" in printed
    )
    assert f"| tiny | {SIZE}² | {VIEWS} |" in printed
    saved = json.loads(out.read_text())
    assert saved["results"][0]["calls"]["rendering"] == ITERATIONS
    assert set(saved["results"][0]["seconds_per_iteration_parts"]) == set(speed.PARTS)
