"""The datamodules implement the Protocols the modules consume, and a missing member is named."""

import pytest

from datamodules.contracts import ShapeViewsData, TrajectoryData, check_contract
from datamodules.deepddf_views import DeepDDFDataModule
from datamodules.trajectories import TrajectoryDataModule


def test_the_datamodules_implement_their_contracts():
    check_contract(DeepDDFDataModule(num_procedural=8), ShapeViewsData, "DeepDDFModule")
    trajectories = TrajectoryDataModule(num_procedural=24)
    check_contract(trajectories, TrajectoryData, "TransPoserModule")
    assert trajectories.category == "chair"
    rows, count, keys = (
        trajectories.training_latent_rows,
        trajectories.num_latents,
        trajectories.latent_keys,
    )
    # reading them set nothing up
    assert trajectories.train_set is None and trajectories.test_set is None
    trajectories.setup("fit")
    assert rows == list(trajectories.train_set.instances) and count == len(
        trajectories.train_set.source
    )
    assert keys == list(trajectories.train_set.source.keys)
    views = DeepDDFDataModule(num_procedural=8)
    count, keys = views.num_train_instances, views.train_keys
    assert views.train_views is None
    views.setup("fit")
    assert count == len(views.train_views.source) and keys == list(views.train_views.source.keys)


def test_a_missing_member_is_named():
    class Partial:
        category = "chair"

        @property
        def num_latents(self):
            raise AssertionError("checking must not evaluate properties")

    with pytest.raises(
        TypeError,
        match="TransPoserModule needs .*TrajectoryData; Partial lacks "
        "latent_keys, training_latent_rows, test_mesh$",
    ):
        check_contract(Partial(), TrajectoryData, "TransPoserModule")
    with pytest.raises(
        TypeError,
        match="NoneType lacks category, num_train_instances, train_keys, test_mesh, test_key",
    ):
        check_contract(None, ShapeViewsData, "DeepDDFModule")
