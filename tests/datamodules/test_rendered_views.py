import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from datamodules.rendered_views import RenderedViewsDataset
from geometry.cameras import project
from shapes.sources import ProceduralSource


@pytest.fixture(scope="module")
def dataset():
    return RenderedViewsDataset(
        ProceduralSource("chair", count=3), views_per_instance=4, height=48, width=48
    )


def test_viewpoints_lie_on_the_sphere_and_look_at_the_origin(dataset):
    for instance in range(3):
        for view in range(4):
            pose = dataset.camera_pose(instance, view).double()
            assert pose[:3, 3].norm().item() == pytest.approx(1.0, abs=1e-6)
            origin_cam = pose[:3, :3].T @ -pose[:3, 3]
            torch.testing.assert_close(
                project(dataset.intrinsics.double(), origin_cam),
                torch.tensor([23.5, 23.5], dtype=torch.float64),
                atol=1e-4,
                rtol=0,
            )
    torch.testing.assert_close(dataset.camera_pose(1, 2), dataset.camera_pose(1, 2))
    assert not torch.equal(dataset.camera_pose(1, 2), dataset.camera_pose(1, 3))


def test_items_are_consistent_views(dataset):
    item = dataset[5]
    assert (item["instance"].item(), item["view"].item()) == (1, 1)
    assert item["depth"].shape == (48, 48) and item["normals"].shape == (48, 48, 3)
    assert item["mask"].any() and torch.equal(item["mask"], item["depth"] > 0)
    # seen from the unit sphere, a unit-diagonal object lies within 1 ± 0.5 of the camera
    depth = item["depth"][item["mask"]]
    assert depth.min() > 0.4 and depth.max() < 1.5
    with pytest.raises(IndexError):
        dataset[12]


def test_spawned_workers_render_what_the_main_process_renders(dataset):
    loader = DataLoader(
        dataset, batch_size=4, num_workers=2, multiprocessing_context="spawn", timeout=120
    )
    batches = list(loader)
    assert sum(len(b["depth"]) for b in batches) == len(dataset)
    for b in batches:
        for depth, instance, view in zip(b["depth"], b["instance"], b["view"], strict=True):
            expected = dataset[int(instance) * 4 + int(view)]["depth"]
            np.testing.assert_array_equal(depth.numpy(), expected.numpy())
