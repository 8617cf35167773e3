import itertools
import json
import math

import numpy as np
import pytest
import torch
import trimesh
from lightning.fabric.utilities.data import _set_sampler_epoch
from torch.utils.data import DataLoader

from datamodules.deepddf_views import DeepDDFDataModule
from datamodules.trajectories import (
    EpochTrajectorySampler,
    TrajectoryDataModule,
    TrajectoryDataset,
    sample_camera_path,
    transposer_split,
)
from datamodules.trajectory_sampler import hemisphere_grid, projected_box_fraction
from geometry.cameras import intrinsics_from_fov, project
from geometry.rotations import SYMMETRY_LABELS
from shapes.sources import ProceduralSource

K128 = intrinsics_from_fov(50.0, 128, 128, dtype=torch.float64).numpy()


def _random_box(rng):
    half = rng.uniform(0.1, 0.3, 3) * rng.uniform(0.8, 1.2, 3)
    centre = rng.uniform(-0.02, 0.02, 3)
    return centre - half, centre + half


def test_grid_matches_a_naive_enumeration():
    box_min, box_max = np.array([-0.25, -0.35, -0.2]), np.array([0.25, 0.35, 0.2])
    expected = set()
    values = [-1.5, -1.2, -0.9, -0.6, -0.3, 0.0, 0.3, 0.6, 0.9, 1.2, 1.5]
    for x, y, z in itertools.product(values, repeat=3):
        inside_box = abs(x) <= 0.25 + 0.1 and abs(y) <= 0.35 + 0.1 and abs(z) <= 0.2 + 0.1
        if y >= 0 and math.sqrt(x * x + y * y + z * z) <= 1.5 + 1e-9 and not inside_box:
            expected.add((round(x / 0.3), round(y / 0.3), round(z / 0.3)))
    grid = hemisphere_grid(box_min, box_max, 1.5, 0.3, clearance=0.1)
    assert {tuple(g) for g in grid.tolist()} == expected and len(grid) == len(expected)
    assert (
        (0, 0, 0) not in expected
        and (5, 0, 0) in expected
        and (0, 5, 0) in expected
        and (4, 3, 0) in expected
    )


def test_projected_box_fraction_closed_form():
    box_min, box_max = np.array([-0.5, -0.5, -0.1]), np.array([0.5, 0.5, 0.1])
    # OpenCV camera at z = -2 looking along +z: the near face (z = -0.1) is 1.9 away
    pose = np.eye(4)
    pose[2, 3] = -2.0
    side = K128[0, 0] * 1.0 / 1.9
    assert projected_box_fraction(box_min, box_max, pose, K128, 128, 128) == pytest.approx(
        side**2 / 128**2
    )
    pose[0, 3] = (
        0.5  # camera moved right by half the box: the box's right edge lands on the image centre
    )
    left_edge = 63.5 - K128[0, 0] * 1.0 / 1.9
    assert projected_box_fraction(box_min, box_max, pose, K128, 128, 128) == pytest.approx(
        (63.5 - max(left_edge, -0.5)) * side / 128**2
    )
    pose[2, 3] = 0.0  # camera inside the box: no bound
    assert projected_box_fraction(box_min, box_max, pose, K128, 128, 128) == 1.0


def test_sampled_paths_satisfy_the_constraints():
    rng = np.random.default_rng(0)
    chebyshev = set()
    for _ in range(150):
        box_min, box_max = _random_box(rng)
        path = sample_camera_path(rng, box_min, box_max, 5, K128, (128, 128))
        offsets = path.positions - (box_min + box_max) / 2
        # on the 0.3 grid
        np.testing.assert_allclose(offsets / 0.3, np.round(offsets / 0.3), atol=1e-9)
        assert (offsets[:, 1] >= -1e-12).all() and (
            np.linalg.norm(offsets, axis=1) <= 1.5 + 1e-9
        ).all()
        # outside the box
        assert (np.abs(offsets) > (box_max - box_min) / 2 + 0.1 - 1e-9).any(axis=1).all()
        steps = np.abs(np.diff(np.round(offsets / 0.3), axis=0)).max(axis=1)
        assert ((steps >= 1) & (steps <= 2)).all()
        chebyshev.update(steps.tolist())
        assert ((path.targets >= box_min - 1e-12) & (path.targets <= box_max + 1e-12)).all()
        for pose, target, position in zip(
            path.cam_to_objframe, path.targets, path.positions, strict=True
        ):
            rotation = pose[:3, :3]
            np.testing.assert_allclose(rotation.T @ rotation, np.eye(3), atol=1e-12)
            assert np.linalg.det(rotation) == pytest.approx(1.0)
            np.testing.assert_allclose(pose[:3, 3], position)
            target_cam = torch.from_numpy(rotation.T @ (target - position))
            np.testing.assert_allclose(
                project(torch.from_numpy(K128), target_cam).numpy(), [63.5, 63.5], atol=1e-6
            )
            # image x stays near horizontal
            assert math.degrees(math.asin(abs(rotation[1, 0]))) <= 10.0 + 1e-9
            assert projected_box_fraction(box_min, box_max, pose, K128, 128, 128) >= 0.02
    assert chebyshev == {1, 2}


def test_paths_are_deterministic_in_the_generator():
    box = (np.full(3, -0.3), np.full(3, 0.3))
    first = sample_camera_path(np.random.default_rng(5), *box, 5, K128, (128, 128))
    again = sample_camera_path(np.random.default_rng(5), *box, 5, K128, (128, 128))
    other = sample_camera_path(np.random.default_rng(6), *box, 5, K128, (128, 128))
    np.testing.assert_array_equal(first.cam_to_objframe, again.cam_to_objframe)
    assert not np.array_equal(first.cam_to_objframe, other.cam_to_objframe)


def test_rejected_views_are_redrawn_and_impossible_constraints_raise():
    box = (np.full(3, -0.3), np.full(3, 0.3))
    calls = []

    def accept(view, pose):
        calls.append((view, pose))
        # reject view 1 15 times: a new move too
        return view != 1 or sum(v == 1 for v, _ in calls) > 15

    path = sample_camera_path(np.random.default_rng(1), *box, 3, K128, (128, 128), accept=accept)
    assert [v for v, _ in calls] == [0] + [1] * 16 + [2]
    np.testing.assert_array_equal(calls[16][1], path.cam_to_objframe[1])
    with pytest.raises(RuntimeError, match="no camera with ≥ 2.0% .* after 200 candidates"):
        sample_camera_path(
            np.random.default_rng(1), *box, 2, K128, (128, 128), accept=lambda view, pose: view == 0
        )
    with pytest.raises(
        RuntimeError, match="view 0: no camera"
    ):  # a speck: the projected-box bound rejects
        sample_camera_path(
            np.random.default_rng(1), np.full(3, -0.01), np.full(3, 0.01), 2, K128, (128, 128)
        )
    with pytest.raises(ValueError, match="no grid point"):
        sample_camera_path(
            np.random.default_rng(1), np.full(3, -2.0), np.full(3, 2.0), 2, K128, (128, 128)
        )


@pytest.fixture(scope="module")
def chairs():
    return ProceduralSource("chair", 12, split="train")


def _object_frame_cameras(item):
    """Camera centres in the object-centred frame (object axes, origin at the bbox centre), from the
    item."""
    rotation, translation = item["rotation"].double(), item["translation"].double()
    centres = item["cam_to_world"][:, :3, 3].double()
    return (centres - translation) @ rotation  # Rᵀ (c − p), the bbox centre is the object origin


def test_items_carry_consistent_ground_truth(chairs):
    dataset = TrajectoryDataset(chairs, trajectories_per_instance=2, fresh_each_epoch=False)
    assert len(dataset) == 2 * len(chairs)
    for index in (0, 5, 13):
        item = dataset[index]
        instance = index // 2
        assert item["instance"].item() == item["latent_index"].item() == instance
        assert item["trajectory"].item() == index % 2 and item["key"] == chairs.keys[instance]
        assert SYMMETRY_LABELS[item["symmetry"]] == chairs.symmetries[instance]
        assert item["depth"].shape == (5, 128, 128) and item["cam_to_world"].shape == (5, 4, 4)
        assert torch.equal(item["cam_to_world"][0], torch.eye(4))
        assert torch.equal(item["mask"], item["depth"] > 0)
        assert (item["mask"].float().mean((1, 2)) >= 0.02).all()
        assert ((item["scale"] >= 0.8) & (item["scale"] <= 1.2)).all()
        rotation = item["rotation"].double()
        torch.testing.assert_close(
            rotation.T @ rotation, torch.eye(3, dtype=torch.float64), atol=1e-6, rtol=0
        )
        torch.testing.assert_close(
            item["intrinsics"][3].double(), torch.from_numpy(K128), atol=1e-5, rtol=0
        )
        for mask, box in zip(item["mask"], item["boxes"], strict=True):
            v, u = torch.nonzero(mask, as_tuple=True)
            # pixel edges
            assert box.tolist() == [
                u.min() - 0.5,
                v.min() - 0.5,
                u.max() + 0.5,
                v.max() + 0.5,
            ]
        # the cameras, seen from the object: the 0.3 grid in the upper hemisphere, moves of 1-2
        # steps per axis
        cameras = _object_frame_cameras(item)
        assert (cameras[:, 1] >= -1e-4).all() and (cameras.norm(dim=1) <= 1.5 + 1e-4).all()
        torch.testing.assert_close(cameras / 0.3, torch.round(cameras / 0.3), atol=1e-4, rtol=0)
        steps = torch.round(cameras / 0.3).diff(dim=0).abs().amax(dim=1)
        assert ((steps >= 1) & (steps <= 2)).all()


def test_ground_truth_pose_reprojects_onto_the_rendered_views(chairs):
    dataset = TrajectoryDataset(chairs, trajectories_per_instance=1, fresh_each_epoch=True, seed=3)
    for index in (1, 4):
        item = dataset[index]
        points = torch.from_numpy(
            trimesh.sample.sample_surface(chairs.mesh(index), 3000, seed=0)[0]
        )
        world = (points * item["scale"].double()) @ item["rotation"].double().T + item[
            "translation"
        ].double()
        for k in range(5):
            world_to_cam = torch.linalg.inv(item["cam_to_world"][k].double())
            cam = world @ world_to_cam[:3, :3].T + world_to_cam[:3, 3]
            pixels = torch.round(project(item["intrinsics"][k].double(), cam)).long()
            inside = (cam[:, 2] > 0) & (pixels >= 0).all(1) & (pixels < 128).all(1)
            u, v, z = pixels[inside, 0], pixels[inside, 1], cam[inside, 2]
            assert inside.sum() > 100
            # 3x3 neighbourhoods absorb the rounding of points that project near a silhouette
            near_mask = torch.nn.functional.max_pool2d(item["mask"][k][None].float(), 3, 1, 1)[0][
                v, u
            ]
            front = torch.where(item["mask"][k], item["depth"][k].double(), torch.inf)
            nearest = -torch.nn.functional.max_pool2d(-front[None], 3, 1, 1)[0][v, u]
            assert near_mask.mean() > 0.99  # every surface point projects onto the object
            assert (nearest <= z + 0.01).float().mean() > 0.99  # nothing lies behind the surface
            visible = (item["depth"][k].double()[v, u] - z).abs() < 0.005
            assert visible.float().mean() > 0.1  # and the visible ones match the depth


def test_determinism_and_epochs(chairs):
    train = TrajectoryDataset(chairs, 1, fresh_each_epoch=True, seed=1)
    same = TrajectoryDataset(chairs, 1, fresh_each_epoch=True, seed=1)
    val = TrajectoryDataset(chairs, 2, fresh_each_epoch=False, seed=1)
    torch.testing.assert_close(
        train[2]["cam_to_world"], same[(2, 0)]["cam_to_world"], atol=0, rtol=0
    )
    assert torch.equal(train[(2, 3)]["depth"], same[(2, 3)]["depth"])
    assert not torch.equal(train[(2, 0)]["cam_to_world"], train[(2, 1)]["cam_to_world"])
    assert not torch.equal(train[(2, 0)]["scale"], train[(2, 1)]["scale"])
    assert torch.equal(val[(3, 0)]["cam_to_world"], val[(3, 7)]["cam_to_world"])
    # two trajectories of one instance
    assert not torch.equal(val[2]["cam_to_world"], val[3]["cam_to_world"])
    other_seed = TrajectoryDataset(chairs, 2, fresh_each_epoch=False, seed=2)
    assert not torch.equal(val[3]["cam_to_world"], other_seed[3]["cam_to_world"])
    subset = TrajectoryDataset(chairs, 2, fresh_each_epoch=False, seed=1, instances=[1, 7])
    # seeded by the source index, not the position
    assert torch.equal(subset[1]["depth"], val[3]["depth"])
    with pytest.raises(IndexError):
        val[len(val)]
    with pytest.raises(ValueError, match="scale_range"):
        TrajectoryDataset(chairs, 1, scale_range=(1.2, 0.8))


def test_epoch_sampler():
    sampler = EpochTrajectorySampler(9, seed=4)
    first = list(sampler)
    assert (
        sorted(i for i, _ in first) == list(range(9))
        and {e for _, e in first} == {0}
        and len(sampler) == 9
    )
    assert list(sampler) == first
    sampler.set_epoch(1)
    second = list(sampler)
    assert sorted(i for i, _ in second) == list(range(9)) and {e for _, e in second} == {1}
    assert [i for i, _ in second] != [i for i, _ in first]
    assert [i for i, _ in EpochTrajectorySampler(9, shuffle=False)] == list(range(9))


def test_persistent_spawned_workers_follow_the_sampler_epoch(chairs):
    dataset = TrajectoryDataset(
        chairs, 1, image_size=32, fresh_each_epoch=True, instances=[0, 1, 2]
    )
    sampler = EpochTrajectorySampler(len(dataset), seed=0)
    loader = DataLoader(
        dataset,
        batch_size=3,
        sampler=sampler,
        num_workers=1,
        multiprocessing_context="spawn",
        persistent_workers=True,
        timeout=120,
    )
    poses = []
    for epoch in (0, 1):
        _set_sampler_epoch(loader, epoch)  # what Lightning's fit loop calls before every epoch
        (batch,) = list(loader)
        for position, instance in enumerate(batch["instance"].tolist()):
            expected = dataset[(instance, epoch)]
            assert torch.equal(batch["depth"][position], expected["depth"])
        poses.append(
            {i: p for i, p in zip(batch["instance"].tolist(), batch["cam_to_world"], strict=True)}
        )
    assert all(not torch.equal(poses[0][i], poses[1][i]) for i in range(3))


def test_datamodule_splits_follow_deepddf():
    data = TrajectoryDataModule(num_procedural=40, batch_size=2)
    data.setup("fit")
    data.setup("test")
    deepddf = DeepDDFDataModule(num_procedural=40)
    deepddf.setup(None)
    latent_keys = deepddf.train_views.source.keys
    assert data.train_set.source.keys == latent_keys and data.num_latents == len(latent_keys)
    assert data.test_set.source.keys == deepddf.test_views.source.keys
    train, val = set(data.train_set.instances), set(data.val_set.instances)
    assert train and val and train.isdisjoint(val) and train | val == set(range(len(latent_keys)))
    assert len(data.val_set) == 8 * len(val) and len(data.test_set) == 16 * len(
        data.test_set.source
    )
    assert (
        data.train_set.fresh_each_epoch
        and not data.val_set.fresh_each_epoch
        and not data.test_set.fresh_each_epoch
    )
    item = data.val_set[9]
    assert (
        latent_keys[item["latent_index"]] == item["key"]
        and item["instance"] == item["latent_index"]
    )
    test_item = data.test_set[17]
    assert test_item["latent_index"] == -1 and test_item["key"] == data.test_set.source.keys[1]
    assert test_item["key"] not in latent_keys
    # the TransPoser split depends on each key alone
    keys = list(latent_keys)
    _, val_of_reversed = transposer_split(keys[::-1])
    assert sorted(keys[::-1][i] for i in val_of_reversed) == sorted(keys[i] for i in val)
    batch = next(iter(data.train_dataloader()))
    assert batch["depth"].shape == (2, 5, 128, 128) and batch["cam_to_world"].shape == (2, 5, 4, 4)
    assert batch["latent_index"].tolist() == batch["instance"].tolist()
    with pytest.raises(ValueError, match="unknown category"):
        TrajectoryDataModule(category="sofa")


@pytest.mark.parametrize("known", ["val", "train"])
def test_known_shape_test_sets_are_fixed_trajectories_of_instances_with_latents(known):
    data = TrajectoryDataModule(
        num_procedural=40, test_trajectories_per_instance=2, test_instances=known
    )
    data.setup("fit")
    data.setup("test")
    split = data.val_set if known == "val" else data.train_set
    assert data.test_set.instances == split.instances and data.test_set.source is split.source
    assert data.test_set.has_latents and not data.test_set.fresh_each_epoch
    assert len(data.test_set) == 2 * len(split.instances)
    with pytest.raises(ValueError, match="test_instances"):
        TrajectoryDataModule(test_instances="all")


def test_shapenet_trajectories_carry_scan2cad_symmetry_labels(tmp_path):
    chair = "03001627"
    for model_id in ("m_round", "m_plain"):
        folder = tmp_path / "shapenet" / chair / model_id / "models"
        folder.mkdir(parents=True)
        trimesh.creation.box(extents=(0.5, 0.6, 0.5)).export(folder / "model_normalized.obj")
    annotations = tmp_path / "full_annotations.json"
    # another synset
    annotations.write_text(
        json.dumps(
            [
                {
                    "id_scan": "scene0000_00",
                    "trs": {},
                    "aligned_models": [
                        {"catid_cad": chair, "id_cad": "m_round", "sym": "__SYM_ROTATE_UP_INF"},
                        {"catid_cad": "04379243", "id_cad": "m_plain", "sym": "__SYM_ROTATE_UP_2"},
                    ],
                }
            ]
        )
    )
    data = TrajectoryDataModule(
        category="chair",
        shapenet_root=tmp_path / "shapenet",
        scan2cad_annotations=annotations,
        image_size=32,
        views_per_trajectory=2,
    )
    source = data._source(None)
    labels = dict(zip(source.model_ids, source.symmetries, strict=True))
    assert labels == {"m_round": "__SYM_ROTATE_UP_INF", "m_plain": "__SYM_NONE"}
    dataset = TrajectoryDataset(source, 1, 2, 32, 50.0, seed=0, has_latents=False)
    codes = {
        source.model_ids[int(item["instance"])]: SYMMETRY_LABELS[int(item["symmetry"])]
        for item in (dataset[0], dataset[1])
    }
    assert codes == labels
