import pytest

from datamodules.deepddf_views import DeepDDFDataModule, ViewsPerInstanceSampler


def test_sampler_draws_one_view_of_every_instance_per_epoch():
    sampler = ViewsPerInstanceSampler(num_instances=7, views_per_instance=200, seed=3)
    first = list(sampler)
    assert sorted(i // 200 for i in first) == list(range(7))
    assert list(sampler) == first  # deterministic within an epoch
    sampler.set_epoch(1)
    second = list(sampler)
    assert sorted(i // 200 for i in second) == list(range(7)) and second != first
    assert len(sampler) == 7


def test_sampler_draws_several_views_per_instance_in_separate_passes():
    sampler = ViewsPerInstanceSampler(
        num_instances=7, views_per_instance=200, seed=3, views_per_epoch=3
    )
    indices = list(sampler)
    assert len(indices) == len(sampler) == 21
    for start in (0, 7, 14):  # each pass holds every instance once
        assert sorted(i // 200 for i in indices[start : start + 7]) == list(range(7))
    # pass 1 = the one-view epoch
    assert indices[:7] == list(ViewsPerInstanceSampler(7, 200, seed=3))
    assert len(set(indices)) > 14  # the passes draw other views
    with pytest.raises(ValueError, match="views_per_epoch"):
        ViewsPerInstanceSampler(7, 200, views_per_epoch=0)


def test_datamodule_splits_and_views():
    data = DeepDDFDataModule(
        num_procedural=30,
        image_size=24,
        test_image_size=32,
        views_per_instance=5,
        val_views_per_instance=2,
        batch_size=4,
    )
    data.setup("fit")
    data.setup("test")
    train_keys = set(data.train_views.source.keys)
    assert data.num_train_instances == len(train_keys) > 15
    # held-out views, same instances
    assert data.val_views.source.keys == data.train_views.source.keys
    assert train_keys.isdisjoint(data.test_views.source.keys) and len(data.test_views.source) > 0
    assert data.val_views.camera_pose(0, 0).tolist() != data.train_views.camera_pose(0, 0).tolist()
    batch = next(iter(data.train_dataloader()))
    assert batch["depth"].shape == (4, 24, 24)
    assert next(iter(data.test_dataloader()))["depth"].shape[-1] == 32
    with pytest.raises(ValueError, match="unknown category"):
        DeepDDFDataModule(category="sofa")
