"""benchmarks/refinement_floor.py: the starts are the truth with the named latent, the fitted latent
explains the views better than the mean one (A.4's objective), Adam's step bound holds for the pose
(each step moves each increment entry by about ``lr`` at most), and the command end to end on 2
known chairs."""

import json
import math

import pytest
import torch

from benchmarks import refinement_floor as floor
from benchmarks.convergence_basin import load_module_and_test_batches
from estimation.classical import DEFAULT_SETTINGS, objective, sample_pixels
from lightning_modules.deepddf_module import DeepDDFModule

CHECKPOINT = "weights/tiny/transposer_tiny.ckpt"
DEEPDDF = "weights/tiny/deepddf_tiny.ckpt"


@pytest.fixture(scope="module")
def known_chairs():
    args = floor.parse_arguments(
        ["--checkpoint", CHECKPOINT, "--trajectories", "2", "--test-instances", "val"]
    )
    module, data, batches = load_module_and_test_batches(args)
    return module, data, batches


@pytest.mark.parametrize("latent", ["mean", "true"])
def test_the_start_is_the_true_pose_with_the_named_latent(known_chairs, latent):
    module, _, batches = known_chairs
    batch = batches[0]
    start, _ = floor.start_at_truth(module, batch, latent, 0, 0.003, 64, 0)
    torch.testing.assert_close(start.rotation(), batch["rotation"], atol=1e-5, rtol=0)
    torch.testing.assert_close(start.p, batch["translation"], atol=1e-6, rtol=0)
    torch.testing.assert_close(start.s, batch["scale"], atol=1e-6, rtol=0)
    expected = (
        module.target(batch)["latent"]
        if latent == "true"
        else module.latent_table.mean(0).expand_as(start.z)
    )
    torch.testing.assert_close(start.z, expected)


def test_the_fitted_latent_explains_the_views_better_than_the_mean_one(known_chairs):
    module, _, batches = known_chairs
    batch = batches[0]
    with torch.inference_mode(False), torch.enable_grad():
        mean, views = floor.start_at_truth(module, batch, "mean", 0, 0.003, 64, 0)
        fitted, _ = floor.start_at_truth(module, batch, "fitted", 20, 0.003, 64, 0)
        # the fit's own rays (seed + 1)
        sample = sample_pixels(views, 64, 1, per_view_position=True)
        values = [
            objective(module.deepddf, e, views, sample, views.valid, DEFAULT_SETTINGS).detach()
            for e in (mean, fitted)
        ]
    # only the latent moved
    torch.testing.assert_close(fitted.rotation(), mean.rotation(), atol=1e-6, rtol=0)
    assert (values[1] < values[0]).all(), values


def test_the_command_writes_its_rows_within_adams_step_bound(tmp_path):
    out = tmp_path / "floor.json"
    steps, lr = 3, 0.01
    result = floor.main(
        [
            "--checkpoint",
            CHECKPOINT,
            "--trajectories",
            "2",
            "--test-instances",
            "val",
            "--latents",
            "true",
            "mean",
            "--steps",
            str(steps),
            "--lr",
            str(lr),
            "--rays",
            "64",
            "--no-shape",
            "--json",
            str(out),
        ]
    )
    assert json.loads(out.read_text()) == result
    assert result["trajectories"] == 2 and set(result["latents"]) == {"true", "mean"}
    bound = math.degrees(steps * lr * math.sqrt(3)) * 1.05  # δω moves by ≲ lr per entry per step
    for row in result["latents"].values():
        assert 0.0 < row["R_median_deg"] <= bound
        assert 0.0 <= row["R_within_5deg"] <= 1.0 and "S" not in row


@pytest.mark.parametrize(
    "arguments, message",
    [
        (["--latents", "true"], "--latents true needs"),
        (["--rays", "some"], "--rays must be"),
        (["--steps", "0"], "--steps must be"),
    ],
)
def test_usage_errors_name_the_option(arguments, message, capsys):
    with pytest.raises(SystemExit):
        floor.parse_arguments(["--checkpoint", CHECKPOINT, *arguments])
    assert message in capsys.readouterr().err


def test_another_deepddf_of_the_same_shapes_takes_the_place_of_the_checkpoints(known_chairs):
    module, _, _ = known_chairs
    shipped = DeepDDFModule.load_from_checkpoint(DEEPDDF, map_location="cpu")
    before = module.deepddf, module.latent_table
    try:
        floor.use_deepddf(module, DEEPDDF)
        assert module.deepddf is not before[0] and not any(
            p.requires_grad for p in module.deepddf.parameters()
        )
        torch.testing.assert_close(module.latent_table, shipped.latents.weight.detach())
        module.deepddf_data = {**module.deepddf_data, "category": "table"}
        with pytest.raises(ValueError, match="trained on category 'table'"):
            floor.use_deepddf(module, DEEPDDF)
    finally:
        module.deepddf, module.latent_table = before
        module.deepddf_data = {**module.deepddf_data, "category": "chair"}
