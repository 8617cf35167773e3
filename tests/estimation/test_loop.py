"""The shared estimation loop's frames and guards on real trajectories (procedural chairs)."""

import pytest
import torch
import trimesh
from scipy.spatial import cKDTree
from torch.utils.data import default_collate

from datamodules.trajectories import TrajectoryDataModule
from estimation.loop import SCALE_LIMITS, guarded
from geometry.surface_maps import surface_map
from networks.estimate import Estimate


@pytest.fixture(scope="module")
def batch():
    data = TrajectoryDataModule(num_procedural=12, image_size=48, views_per_trajectory=3,
                                val_trajectories_per_instance=1, batch_size=2)
    data.setup("fit")
    return default_collate([data.val_set[0], data.val_set[1]]), data.val_set.source


def test_observed_surface_maps_at_the_true_pose_lie_on_the_canonical_shape(batch):
    items, source = batch
    for b in range(2):
        mesh = source.mesh(int(items["instance"][b]))
        dense, _ = trimesh.sample.sample_surface(mesh, 200_000, seed=0)
        tree = cKDTree(dense)
        for k in range(3):
            points, valid = surface_map(items["depth"][b, k][None], items["mask"][b, k][None],
                                        items["intrinsics"][b, k][None], items["cam_to_world"][b, k][None],
                                        items["rotation"][b][None], items["scale"][b][None],
                                        items["translation"][b][None])
            on_object = points[valid].double().numpy()
            assert len(on_object) > 20
            distance, _ = tree.query(on_object)
            # canonical units (unit bbox diagonal); the dense samples lie ~2e-3 apart, a wrong frame is off by > 0.1
            assert distance.max() < 1.5e-2 and distance.mean() < 4e-3


def test_guard_clamps_the_scale_and_names_non_finite_parameters():
    estimate = Estimate(p=torch.zeros(2, 3), d_g=torch.tensor([[0.0, 1, 0]] * 2), d_r=torch.tensor([[1.0, 0, 0]] * 2),
                        s=torch.tensor([[1e-4, 1.0, 1e4], [1.0, 1.0, 1.0]]), z=torch.zeros(2, 4))
    clamped = guarded(estimate, 3)
    assert clamped.s[0].tolist() == pytest.approx([SCALE_LIMITS[0], 1.0, SCALE_LIMITS[1]])
    assert clamped.s[1].tolist() == [1.0] * 3
    estimate.z[1, 2] = float("nan")
    with pytest.raises(FloatingPointError, match="iteration 3: the estimate's z"):
        guarded(estimate, 3)
