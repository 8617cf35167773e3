"""The latent-learning diagnostic on a tiny untrained DeepDDF: iteration 0 is the mean latent (closed form),
and training with synthetic shapes runs and writes its report."""

import json

import lightning
import pytest
import torch

from benchmarks import latent_learning
from datamodules.trajectories import TrajectoryDataModule
from lightning_modules.deepddf_module import DeepDDFModule
from networks.deepddf_config import TINY_DEEPDDF


def test_iteration_0_is_the_mean_latent_and_the_report_is_written(tmp_path):
    data = TrajectoryDataModule(category="chair", num_procedural=12, image_size=64, views_per_trajectory=3,
                                val_fraction=0.25, val_trajectories_per_instance=1)
    data.setup("fit")
    deepddf = DeepDDFModule(network=TINY_DEEPDDF, num_instances=data.num_latents)
    checkpoint = tmp_path / "deepddf.ckpt"
    torch.save({"state_dict": deepddf.state_dict(), "hyper_parameters": dict(deepddf.hparams),
                "pytorch-lightning_version": lightning.__version__}, checkpoint)
    report = tmp_path / "latent.json"
    records = latent_learning.main(["--epochs", "1", "--num-procedural", "12", "--synthetic-fraction", "0.5",
                                    "--deepddf-checkpoint", str(checkpoint), "--json", str(report)])
    table = deepddf.latents.weight.detach()
    for split, dataset in (("train", data.train_set), ("val", data.val_set)):
        rows = dataset.instances  # = the latent rows (TransPoser instances are DeepDDF training instances)
        expected = (table.mean(0) - table[rows]).pow(2).mean(-1).mean()
        assert records[0][split][0] == pytest.approx(float(expected), rel=1e-3)
        assert len(records[0][split]) == len(latent_learning.REPORTED_ITERATIONS)
    assert records[0]["val_synthetic"][0] != pytest.approx(records[0]["val"][0], rel=1e-3)  # other targets
    assert json.loads(report.read_text())["records"] == records
