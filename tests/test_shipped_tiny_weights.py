"""The tiny weights shipped in weights/tiny/: their checksums, that each loads as its model, and
(slow) that testing them reproduces their committed test reports (docs/results/, the tables of
docs/benchmarks.md)."""

import json
from pathlib import Path

import pytest
import torch

import cli
from app.demo_stages import data_overrides
from app.shipped_weights import verify_weights
from lightning_modules.deepddf_module import DeepDDFModule
from lightning_modules.deepsdf_module import load_deepsdf
from lightning_modules.transposer_module import TransPoserModule

WEIGHTS = Path(__file__).resolve().parents[1] / "weights" / "tiny"
RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results"
DOCUMENTED = {
    "transposer": "test_shipped_transposer.json",
    "baseline": "test_shipped_baseline.json",
}
"""The shipped models' committed test reports, which docs/benchmarks.md's tables render."""


def test_the_shipped_weights_match_their_checksums_and_load():
    assert set(verify_weights(WEIGHTS)) == {
        "deepddf_tiny.ckpt",
        "transposer_tiny.ckpt",
        "baseline_ma_tiny.ckpt",
        "deepsdf_tiny.ckpt",
    }
    deepddf = DeepDDFModule.load_from_checkpoint(WEIGHTS / "deepddf_tiny.ckpt", map_location="cpu")
    assert deepddf.latents.num_embeddings == 106 and deepddf.initial_latents is not None
    for name, mode in (
        ("transposer_tiny.ckpt", "transposer"),
        ("baseline_ma_tiny.ckpt", "baseline_ma"),
    ):
        module = TransPoserModule.load_from_checkpoint(WEIGHTS / name, map_location="cpu")
        assert module.hparams.mode == mode
        assert module.deepddf.state_dict().keys() == deepddf.network.state_dict().keys()
        # the latent table is stored under its old name in the shipped files, and loads as
        # latent_table
        stored = torch.load(WEIGHTS / name, map_location="cpu", weights_only=True)["state_dict"][
            "gt_latents"
        ]
        assert torch.equal(module.latent_table, stored) and torch.equal(
            stored, deepddf.latents.weight
        )
    # the DIST baseline's, on the same shapes
    _, latents, identity = load_deepsdf(WEIGHTS / "deepsdf_tiny.ckpt")
    assert len(latents) == 106 and identity == deepddf.hparams.data_identity


STAYS_AT_THE_TRUTH_DEG = 20.0
"""The most the shipped TransPoser's median final rotation error may be when it starts at the true
pose (11.1° on 30 trajectories, docs/benchmarks.md; the aim is a few degrees)."""


REFINED_NEAR_THE_TRUTH_DEG = 10.0
"""The most that median may be after the pose refinement's 60 steps (7.0° on these 10 trajectories
and on 30, 10.8° without it; docs/benchmarks.md)."""


def test_the_shipped_transposer_stays_near_the_truth_when_it_starts_there():
    """Started at the true rotation (the test's translation noise, scale and mean latent otherwise),
    an optimiser must stay close; the weights shipped before the bounded-starts recipe walked 70°
    away."""
    from benchmarks.convergence_basin import measure_start
    from benchmarks.time_to_accuracy import load_test_batches
    from estimation.pose_refinement import PoseRefinement

    checkpoint = WEIGHTS / cli.SHIPPED_WEIGHTS["transposer"]
    module = TransPoserModule.load_from_checkpoint(checkpoint, map_location="cpu").eval()
    data, batches = load_test_batches(cli.TRANSPOSER_DEMO_CONFIG, checkpoint, 10, 10, module.device)
    row = measure_start(module, data, batches, "0", with_shape=False)
    assert row["R_median_deg"] < STAYS_AT_THE_TRUTH_DEG, row
    assert row["R_median_deg_per_iteration"][0] == pytest.approx(0.0, abs=1e-3)
    module.refinement = PoseRefinement(steps=60)  # the recommended refinement brings it nearer
    refined = measure_start(module, data, batches, "0", with_shape=False)
    assert refined["R_median_deg"] < REFINED_NEAR_THE_TRUTH_DEG, refined
    assert refined["R_median_deg_per_iteration"][:-1] == row["R_median_deg_per_iteration"]


@pytest.mark.slow
@pytest.mark.parametrize("model", ["transposer", "baseline"])
def test_testing_the_shipped_weights_reproduces_the_documented_table(model, tmp_path):
    configs = [a for c in cli.DEMO_CONFIGS[model] for a in ("--config", str(c))]
    checkpoint = WEIGHTS / cli.SHIPPED_WEIGHTS[model]
    cli.main(
        [
            "test",
            *configs,
            f"--ckpt_path={checkpoint}",
            f"--trainer.default_root_dir={tmp_path}",
            "--trainer.logger=false",
            "--trainer.enable_progress_bar=false",
            *data_overrides(checkpoint),
        ]
    )
    errors = json.loads((tmp_path / "summary" / "test_errors.json").read_text())["per_iteration"]
    documented = json.loads((RESULTS / DOCUMENTED[model]).read_text())["per_iteration"]
    for metric in ("T", "R", "S"):  # every iteration; 2 %: another CPU's rounding moves S by 0.3 %
        assert errors[metric] == pytest.approx(documented[metric], rel=0.02), metric
