"""The shared estimation loop's frames on real trajectories (procedural chairs)."""

import pytest
import trimesh
from scipy.spatial import cKDTree
from torch.utils.data import default_collate

from datamodules.trajectories import TrajectoryDataModule
from geometry.surface_maps import surface_map


@pytest.fixture(scope="module")
def batch():
    data = TrajectoryDataModule(
        num_procedural=12,
        image_size=48,
        views_per_trajectory=3,
        val_trajectories_per_instance=1,
        batch_size=2,
    )
    data.setup("fit")
    return default_collate([data.val_set[0], data.val_set[1]]), data.val_set.source


def test_observed_surface_maps_at_the_true_pose_lie_on_the_canonical_shape(batch):
    items, source = batch
    for b in range(2):
        mesh = source.mesh(int(items["instance"][b]))
        dense, _ = trimesh.sample.sample_surface(mesh, 200_000, seed=0)
        tree = cKDTree(dense)
        for k in range(3):
            points, valid = surface_map(
                items["depth"][b, k][None],
                items["mask"][b, k][None],
                items["intrinsics"][b, k][None],
                items["cam_to_world"][b, k][None],
                items["rotation"][b][None],
                items["scale"][b][None],
                items["translation"][b][None],
            )
            on_object = points[valid].double().numpy()
            assert len(on_object) > 20
            distance, _ = tree.query(on_object)
            # canonical units (unit bbox diagonal); the dense samples lie ~2e-3 apart, a wrong frame
            # is off by > 0.1
            assert distance.max() < 1.5e-2 and distance.mean() < 4e-3
