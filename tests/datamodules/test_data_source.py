"""Which instances a datamodule reads is named, never guessed: the paper configs read ShapeNet and
stop without ``$SHAPENET_ROOT`` (they used to train on 1,000 procedural chairs at 512² instead); the
tiny configs read the procedural furniture."""

import pytest

import cli
from app.lightning_cli import transposer_cli
from datamodules.deepddf_views import DeepDDFDataModule, data_source
from datamodules.trajectories import TrajectoryDataModule

PAPER_CONFIGS = [
    f"configs/{model}_{category}.yaml"
    for model in ("deepddf", "transposer")
    for category in ("chair", "table", "cabinet", "display")
]


def build(config: str, *extra: str):
    return transposer_cli()(args=["--config", config, "--trainer.logger=false", *extra], run=False)


@pytest.mark.parametrize("config", PAPER_CONFIGS)
def test_a_paper_config_without_shapenet_root_stops_with_both_ways_on(config, monkeypatch):
    monkeypatch.delenv("SHAPENET_ROOT", raising=False)
    with pytest.raises(cli.UsageError) as error:
        build(config)
    message = str(error.value)
    assert (
        "SHAPENET_ROOT=/path/to/ShapeNetCore.v2" in message
        and "--data.init_args.source=procedural" in message
    )
    # set but empty: reaches the config as ".", the working directory
    monkeypatch.setenv("SHAPENET_ROOT", "")
    with pytest.raises(cli.UsageError, match="no ShapeNetCore v2 folder is given"):
        build(config)


def test_the_procedural_data_is_chosen_explicitly_for_a_paper_config(monkeypatch):
    monkeypatch.delenv("SHAPENET_ROOT", raising=False)
    built = build("configs/deepddf_chair.yaml", "--data.init_args.source=procedural")
    assert built.datamodule.source == "procedural" and built.datamodule.hparams.image_size == 512
    # both at once: which one was meant?
    monkeypatch.setenv("SHAPENET_ROOT", "/data/ShapeNetCore.v2")
    with pytest.raises(
        cli.UsageError, match=r"shapenet_root is set \(/data/ShapeNetCore.v2.*shapenet_root=null"
    ):
        build("configs/deepddf_chair.yaml", "--data.init_args.source=procedural")
    built = build(
        "configs/deepddf_chair.yaml",
        "--data.init_args.source=procedural",
        "--data.init_args.shapenet_root=null",
    )
    assert built.datamodule.source == "procedural"


def test_a_paper_config_with_shapenet_root_reads_that_folder(tmp_path, monkeypatch):
    chair = tmp_path / "03001627" / "m1" / "models"
    chair.mkdir(parents=True)
    chair.joinpath("model_normalized.obj").write_text(
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n"
    )
    monkeypatch.setenv("SHAPENET_ROOT", str(tmp_path))
    data = build("configs/deepddf_chair.yaml").datamodule
    assert data.source == "shapenet" and str(data.hparams.shapenet_root) == str(tmp_path)
    assert data._source(None).model_ids == ["m1"]


@pytest.mark.parametrize("config", ["configs/deepddf_tiny.yaml", "configs/transposer_tiny.yaml"])
def test_the_tiny_configs_read_the_procedural_furniture_whatever_shapenet_root_says(
    config, tmp_path, monkeypatch
):
    monkeypatch.setenv("SHAPENET_ROOT", str(tmp_path))
    # only the data is wanted: the datamodule from the parsed config
    if config.startswith("configs/transposer"):
        from omegaconf import OmegaConf

        init_args = OmegaConf.to_container(OmegaConf.load(config).data.init_args, resolve=True)
        data = TrajectoryDataModule(**init_args)
    else:
        data = build(config).datamodule
    assert data.source == "procedural" and data.hparams.shapenet_root is None
    source = data._source("train")
    assert len(source) > 0 and all(key.startswith("procedural/chair/") for key in source.keys)


def test_the_python_default_follows_shapenet_root_and_bad_values_are_refused(tmp_path):
    assert DeepDDFDataModule().source == TrajectoryDataModule().source == "procedural"
    assert DeepDDFDataModule(shapenet_root=tmp_path).source == "shapenet"
    assert data_source(None, "") == "procedural"  # SHAPENET_ROOT= (set but empty) is no folder
    with pytest.raises(
        ValueError, match="source must be 'shapenet' or 'procedural', got 'shapnet'"
    ):
        TrajectoryDataModule(source="shapnet")
    with pytest.raises(ValueError, match="source is 'shapenet' but no ShapeNetCore v2 folder"):
        TrajectoryDataModule(source="shapenet")


@pytest.mark.parametrize(
    "config, setting, value, minimum",
    [
        ("configs/transposer_tiny.yaml", "batch_size", 0, 1),
        ("configs/transposer_tiny.yaml", "image_size", 0, 1),
        ("configs/transposer_tiny.yaml", "views_per_trajectory", 0, 1),
        ("configs/transposer_tiny.yaml", "num_workers", -1, 0),
        ("configs/deepddf_tiny.yaml", "batch_size", 0, 1),
        ("configs/deepddf_tiny.yaml", "image_size", 0, 1),
        ("configs/deepddf_tiny.yaml", "views_per_instance", 0, 1),
    ],
)
def test_a_count_below_its_minimum_is_refused_naming_the_setting(
    config, setting, value, minimum, tmp_path
):
    """batch_size=0 and image_size=0 ended in tracebacks deep in the DataLoader or the renderer."""

    args = [
        "--config",
        config,
        f"--trainer.default_root_dir={tmp_path}",
        "--trainer.logger=false",
        f"--data.init_args.{setting}={value}",
        "--model.init_args.deepddf_checkpoint=weights/tiny/deepddf_tiny.ckpt"
        if "transposer" in config
        else "--trainer.max_epochs=1",
    ]
    with pytest.raises(
        ValueError, match=rf"data.init_args.{setting} must be at least {minimum}, got {value}"
    ):
        transposer_cli()(args=args, run=False)


def test_a_category_without_training_instances_is_refused_saying_why_test_needs_them(monkeypatch):
    """A ShapeNet copy whose tables all hash to val/test (stood in for by an empty training source):
    the refusal names the category, where the shapes came from, and why even test needs training
    instances."""
    from datamodules import deepddf_views

    monkeypatch.setattr(deepddf_views, "category_source", lambda *args: [])
    with pytest.raises(
        ValueError,
        match=r"no training instances of 'table' in shapenet_root=/data/ShapeNet: the "
        r"DeepDDF latent table .* test included",
    ):
        deepddf_views.training_source("DeepDDF", "table", "shapenet", "/data/ShapeNet", 0, 0)


def test_testing_an_empty_test_split_is_refused_naming_the_split(tmp_path):
    """Four procedural chairs all hash to the training split: DeepDDF's test tested nothing and
    exited 0 (the same with a ShapeNet copy whose chairs all fall in train)."""
    args = [
        "test",
        "--config",
        "configs/deepddf_tiny.yaml",
        "--ckpt_path=weights/tiny/deepddf_tiny.ckpt",
        f"--trainer.default_root_dir={tmp_path}",
        "--trainer.logger=false",
        "--data.init_args.num_procedural=4",
    ]
    with pytest.raises(
        ValueError, match=r"no test instances of 'chair' in the 4 procedural instances"
    ):
        cli.main(args)
    assert not (tmp_path / "summary").exists()
    trajectories = TrajectoryDataModule(num_procedural=4, image_size=16, source="procedural")
    with pytest.raises(ValueError, match=r"no test instances of 'chair'.*shapes.splits"):
        trajectories.setup("test")
    # fit does not need one
    DeepDDFDataModule(num_procedural=4, image_size=16, source="procedural").setup("fit")
