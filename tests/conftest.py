"""Shared fixtures of the module and application tests: a tiny untrained DeepDDF checkpoint and
small data. The per-iteration value checks are on in every test (networks/value_checks.py; spawned
processes inherit it)."""

import os

import pytest
import torch

from datamodules.trajectories import TrajectoryDataModule
from lightning_modules.deepddf_module import DeepDDFModule
from lightning_modules.transposer_module import TransPoserModule
from networks.deepddf_config import TINY_DEEPDDF
from networks.transposer_config import TINY_TRANSPOSER
from networks.value_checks import VARIABLE
from tests.fixtures.checkpoints import save_checkpoint

os.environ.setdefault(VARIABLE, "1")

FAST = dict(
    network=TINY_TRANSPOSER,
    iterations=4,
    warmup_iterations=2,
    warmup_epochs=1,
    crop_size=32,
    fusion_views_size=16,
    chamfer_points=300,
)


def small_data(**kwargs):
    return TrajectoryDataModule(
        num_procedural=24,
        image_size=32,
        views_per_trajectory=3,
        val_trajectories_per_instance=1,
        test_trajectories_per_instance=1,
        batch_size=2,
        **kwargs,
    )


@pytest.fixture(scope="session")
def deepddf_checkpoint(tmp_path_factory):
    """A tiny DeepDDF checkpoint with one latent per DeepDDF training instance (weights untrained,
    seeded: unseeded, they depended on the tests run before, and some draws render nothing for the
    latents a test reaches)."""
    data = small_data()
    data.setup("fit")
    torch.manual_seed(0)
    module = DeepDDFModule(network=TINY_DEEPDDF, num_instances=data.num_latents)
    return save_checkpoint(module, tmp_path_factory.mktemp("deepddf") / "tiny.ckpt")


@pytest.fixture(scope="session")
def untrained_transposer(deepddf_checkpoint, tmp_path_factory):
    """A TransPoser checkpoint of untrained tiny weights over :func:`deepddf_checkpoint` (2
    iterations, 32² crops): its update is the identity, so every estimate is the start. Copy it
    before changing or deleting it: the session shares it."""
    module = TransPoserModule(
        deepddf_checkpoint, network=TINY_TRANSPOSER, crop_size=32, iterations=2
    )
    return save_checkpoint(module, tmp_path_factory.mktemp("untrained") / "transposer.ckpt")


@pytest.fixture(scope="session")
def fast():
    """TransPoserModule arguments for quick runs (tiny network, 4 iterations, small crops and shape
    evaluation)."""
    return dict(FAST)


@pytest.fixture(name="small_data", scope="session")
def small_data_factory():
    """:func:`small_data`: the trajectory datamodule matching the ``deepddf_checkpoint`` fixture's
    latents."""
    return small_data
