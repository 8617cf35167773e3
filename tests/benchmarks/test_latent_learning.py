"""The latent-learning diagnostic on a tiny untrained DeepDDF: iteration 0 is the mean latent
(closed form), and training with synthetic shapes runs and writes its report."""

import json

import lightning
import pytest
import torch

from benchmarks import latent_learning
from datamodules.trajectories import TrajectoryDataModule
from lightning_modules.deepddf_module import DeepDDFModule
from networks.deepddf_config import TINY_DEEPDDF

SMALL_DATA = {
    "category": "chair",
    "num_procedural": 12,
    "image_size": 64,
    "views_per_trajectory": 3,
    "val_fraction": 0.25,
    "val_trajectories_per_instance": 1,
}
"""The small trajectory data's init arguments (as a config's ``data.init_args``)."""


def small_data(num_procedural: int = 12) -> TrajectoryDataModule:
    data = TrajectoryDataModule(**{**SMALL_DATA, "num_procedural": num_procedural})
    data.setup("fit")
    return data


def untrained_deepddf(path, data: TrajectoryDataModule) -> DeepDDFModule:
    deepddf = DeepDDFModule(network=TINY_DEEPDDF, num_instances=data.num_latents)
    torch.save(
        {
            "state_dict": deepddf.state_dict(),
            "hyper_parameters": dict(deepddf.hparams),
            "pytorch-lightning_version": lightning.__version__,
        },
        path,
    )
    return deepddf


def count_adam_steps(monkeypatch) -> list:
    calls = []
    original_step = torch.optim.Adam.step
    monkeypatch.setattr(
        torch.optim.Adam, "step", lambda self, *a, **k: (calls.append(1), original_step(self))[1]
    )
    return calls


@pytest.mark.slow  # the command end to end (15-35 s); the default suite keeps its parts' tests
def test_iteration_0_is_the_mean_latent_and_the_report_is_written(tmp_path, monkeypatch):
    data = small_data()
    checkpoint = tmp_path / "deepddf.ckpt"
    # a seeded init: some random untrained DeepDDFs render every mixed shape below the 2 %
    # object-size rule, and then every trajectory keeps its real views and the synthetic row below
    # equals the real one (failed 1 run in 4)
    torch.manual_seed(0)
    deepddf = untrained_deepddf(checkpoint, data)
    report = tmp_path / "latent.json"
    calls = count_adam_steps(monkeypatch)
    records = latent_learning.main(
        [
            "--epochs",
            "1",
            "--num-procedural",
            "12",
            "--synthetic-fraction",
            "0.5",
            "--deepddf-checkpoint",
            str(checkpoint),
            "--json",
            str(report),
        ]
    )
    # the default: one step after each of the 6 iterations
    assert len(calls) == -(-len(data.train_set) // 4) * 6
    table = deepddf.latents.weight.detach()
    for split, dataset in (
        ("train", data.train_set),
        ("train_batch_statistics", data.train_set),
        ("val", data.val_set),
    ):
        # = the latent rows (TransPoser instances are DeepDDF training instances)
        rows = dataset.instances
        expected = (table.mean(0) - table[rows]).pow(2).mean(-1).mean()
        assert records[0][split][0] == pytest.approx(float(expected), rel=1e-3)
        assert len(records[0][split]) == len(latent_learning.REPORTED_ITERATIONS)
    # other targets
    assert records[0]["val_synthetic"][0] != pytest.approx(records[0]["val"][0], rel=1e-3)
    assert json.loads(report.read_text())["records"] == records


@pytest.mark.slow  # the command end to end (15-35 s); the default suite keeps its parts' tests
def test_per_batch_updates_take_one_step_per_batch_and_frozen_pose_heads_stay_identity(
    tmp_path, monkeypatch
):
    data = small_data(num_procedural=6)
    checkpoint = tmp_path / "deepddf.ckpt"
    untrained_deepddf(checkpoint, data)
    calls, modules = count_adam_steps(monkeypatch), []
    original_freeze = latent_learning.freeze_pose_heads
    monkeypatch.setattr(
        latent_learning, "freeze_pose_heads", lambda m: (modules.append(m), original_freeze(m))[1]
    )
    arguments = [
        "--epochs",
        "1",
        "--num-procedural",
        "6",
        "--deepddf-checkpoint",
        str(checkpoint),
        "--lambda-z",
        "30",
    ]
    batches = -(-len(data.train_set) // 4)
    latent_learning.main(
        arguments + ["--update", "per-batch", "--freeze-pose", "--latent-head-lr", "1e-2"]
    )
    assert batches >= 1 and len(calls) == batches
    heads = modules[0].net.update_heads.mlps
    # still the identity update: zero last layer (Δs: softplus⁻¹(1))
    for name in latent_learning.POSE_HEADS:
        assert not heads[name][-1].weight.any() and not heads[name][-1].weight.requires_grad
    assert heads["z"][-1].weight.abs().sum() > 0  # the Δz head was trained


def test_the_latent_head_gets_its_own_learning_rate():
    network = torch.nn.Module()
    network.update_heads = torch.nn.Module()
    network.update_heads.mlps = torch.nn.ModuleDict(
        {"z": torch.nn.Linear(2, 2), "p": torch.nn.Linear(2, 3)}
    )
    shared, latent = latent_learning.parameter_groups(network, 0.5)
    assert {id(p) for p in latent["params"]} == {
        id(p) for p in network.update_heads.mlps["z"].parameters()
    }
    assert latent["lr"] == 0.5 and "lr" not in shared
    assert len(shared["params"]) + len(latent["params"]) == len(list(network.parameters()))
    assert len(latent_learning.parameter_groups(network, None)[0]["params"]) == 4
