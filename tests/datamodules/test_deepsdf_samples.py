"""DeepSDF's data: the same shapes as DeepDDF's data, exact (procedural) or mesh (ShapeNet) SDF
samples, computed lazily, subsets deterministic per epoch, held-out validation samples."""

import numpy as np
import pytest
import torch
import trimesh

from datamodules.deepddf_views import DeepDDFDataModule
from datamodules.deepsdf_samples import SUBSETS_PER_INSTANCE, DeepSDFDataModule
from shapes.furniture import generate
from shapes.primitive_sdf import union_sdf

SMALL = dict(
    num_procedural=24,
    samples_per_instance=1000,
    samples_per_item=200,
    val_samples_per_instance=300,
    batch_size=4,
)


def first_batch(data, epoch=0):
    data.setup("fit")
    loader = data.train_dataloader()
    loader.sampler.set_epoch(epoch)
    return next(iter(loader))


@pytest.mark.parametrize("seed", [0, 3])
def test_the_shapes_are_deepddfs_shapes(seed):
    sdf = DeepSDFDataModule(seed=seed, **SMALL)
    ddf = DeepDDFDataModule(
        num_procedural=24, seed=seed, image_size=16, test_image_size=16, views_per_instance=2
    )
    assert sdf.num_train_instances == ddf.num_train_instances > 0
    assert sdf.train_keys == ddf.train_keys
    ddf.setup("test")
    test_count = len(ddf.test_views.source)
    assert test_count > 0
    assert [sdf.test_key(i) for i in range(test_count)] == [
        ddf.test_key(i) for i in range(test_count)
    ]
    np.testing.assert_array_equal(sdf.test_mesh(0).vertices, ddf.test_mesh(0).vertices)


def test_procedural_items_hold_exact_distances_of_their_instance():
    data = DeepSDFDataModule(**SMALL)
    data.setup("fit")
    batch = first_batch(data)
    assert batch["points"].shape == (4, 200, 3) and batch["sdf"].shape == (4, 200)
    assert batch["points"].dtype == batch["sdf"].dtype == torch.float32
    for row, instance in enumerate(batch["instance"].tolist()):
        # procedural/chair/00042/seed0
        _, category, index, seed = data.train_keys[instance].split("/")
        chair = generate(category, int(index), int(seed.removeprefix("seed")))
        exact = union_sdf(chair.primitives, batch["points"][row].double().numpy())
        np.testing.assert_allclose(batch["sdf"][row].numpy(), exact, atol=1e-6)
        stored = data.train_samples[instance].points
        # drawn without replacement
        assert len(np.unique(batch["points"][row].numpy(), axis=0)) == 200
        assert np.isin(
            batch["points"][row].numpy()[:, 0], stored[:, 0]
        ).all()  # a subset of the stored samples


def test_samples_are_computed_lazily_once_and_subsets_are_deterministic_per_epoch():
    data = DeepSDFDataModule(**SMALL)
    data.setup("fit")
    assert data.train_samples._cache == {}  # nothing before the first item
    batch = first_batch(data)
    assert sorted(data.train_samples._cache) == sorted(batch["instance"].tolist())
    cached = data.train_samples[int(batch["instance"][0])]
    assert data.train_samples[int(batch["instance"][0])] is cached
    again = first_batch(DeepSDFDataModule(**SMALL))
    for key in ("instance", "points", "sdf"):
        torch.testing.assert_close(batch[key], again[key])
    later = first_batch(data, epoch=1)
    assert not torch.equal(batch["instance"], later["instance"])
    sampler = data.train_dataloader().sampler
    assert len(sampler) == data.num_train_instances
    assert sorted(index // SUBSETS_PER_INSTANCE for index in sampler) == list(
        range(data.num_train_instances)
    )


def test_validation_holds_other_samples_of_every_training_instance():
    data = DeepSDFDataModule(**SMALL)
    data.setup("fit")
    items = [item for batch in data.val_dataloader() for item in batch["instance"].tolist()]
    assert items == list(range(data.num_train_instances))
    val, train = data.val_samples[0], data.train_samples[0]
    assert val.points.shape == (300, 3)
    assert not np.isin(val.points[:, 0], train.points[:, 0]).any()


def test_shapenet_meshes_get_mesh_distances_and_the_same_split_as_deepddf(tmp_path):
    sizes = {}
    for number in range(12):
        model_id = f"m{number:02d}"
        extents = np.array([0.4 + 0.05 * number, 0.3, 0.2])
        # model_normalized: a unit bbox diagonal
        sizes[model_id] = extents / np.linalg.norm(extents)
        folder = tmp_path / "03001627" / model_id / "models"
        folder.mkdir(parents=True)
        trimesh.creation.box(extents=sizes[model_id]).export(folder / "model_normalized.obj")
    data = DeepSDFDataModule(
        shapenet_root=tmp_path,
        samples_per_instance=2000,
        samples_per_item=500,
        val_samples_per_instance=100,
        batch_size=2,
        surface_samples=20_000,
    )
    ddf = DeepDDFDataModule(
        shapenet_root=tmp_path, image_size=16, test_image_size=16, views_per_instance=2
    )
    assert (
        data.source == "shapenet" and data.train_keys == ddf.train_keys and len(data.train_keys) > 0
    )
    data.setup("fit")
    samples = data.train_samples[0]
    half = sizes[data.train_keys[0].split("/")[-1]] / 2
    local = np.abs(samples.points.astype(np.float64)) - half
    exact = np.linalg.norm(np.maximum(local, 0), axis=1) + np.minimum(local.max(axis=1), 0)
    assert np.abs(samples.sdf - exact).mean() < 0.003
    assert (np.sign(samples.sdf) == np.sign(exact))[np.abs(exact) > 0.01].all()


def test_bad_settings_are_refused_naming_the_field():
    with pytest.raises(
        ValueError, match="samples_per_item must lie in 1 … samples_per_instance = 1000"
    ):
        DeepSDFDataModule(**{**SMALL, "samples_per_item": 1001}).setup("fit")
    with pytest.raises(ValueError, match="unknown category 'sofa'"):
        DeepSDFDataModule(category="sofa")
    with pytest.raises(ValueError, match="no ShapeNetCore v2 folder"):
        DeepSDFDataModule(source="shapenet")
