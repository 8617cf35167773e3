"""Real-data fine-tuning end to end on the fixture scene in the real formats: loader, masks,
selection, initialisation, one fine-tuning epoch, test, the benchmark's CSVs, Table 5 and the shape
accuracy, from the CLI; an oracle written through the same conversions scores 100 % in both
conventions."""

import inspect
import json

import lightning
import pytest
import torch

import cli
from datamodules.scan2cad import Scan2CADDataModule
from estimation.initial_estimate import INITIAL_DIAGONAL_METRES
from estimation.starts import ObservedStart
from lightning_modules.transposer_module import TransPoserModule
from metrics.scan2cad_benchmark import evaluate
from metrics.scan2cad_predictions import (
    AlignmentPrediction,
    raw_to_scan_from_canonical,
    write_prediction_csvs,
)
from tests.fixtures.scan2cad_scene import write_scan2cad_fixture


@pytest.fixture(scope="module")
def fixture(tmp_path_factory):
    return write_scan2cad_fixture(tmp_path_factory.mktemp("scan2cad"))


@pytest.fixture(scope="module")
def pretrained(untrained_transposer):
    """A synthetic TransPoser checkpoint (untrained weights) over the tiny DeepDDF fixture."""
    return untrained_transposer


def data_arguments(fixture, cache) -> dict:
    return dict(
        category="chair",
        scannet_root=fixture.scannet_root,
        annotations=fixture.annotations,
        appearances=fixture.appearances,
        shapenet_root=fixture.shapenet_root,
        splits_dir=fixture.splits["train"].parent,
        min_mask_pixels=50,
        cache_dir=cache,
        batch_size=2,
    )


def test_items_hold_the_ground_truth_in_the_first_camera_frame(fixture, tmp_path):
    data = Scan2CADDataModule(**data_arguments(fixture, tmp_path / "frames"))
    data.setup("test")
    item = data.datasets["test"][0]
    truth = fixture.objects[(item["id_scan"], int(item["key"].split("/")[1]))]
    world_to_scan = item["world_to_scan"].double()
    torch.testing.assert_close(
        world_to_scan[:3, :3] @ item["rotation"].double(),
        torch.as_tensor(truth.rotation),
        atol=1e-5,
        rtol=0,
    )
    torch.testing.assert_close(
        world_to_scan[:3, :3] @ item["translation"].double() + world_to_scan[:3, 3],
        torch.as_tensor(truth.translation),
        atol=1e-5,
        rtol=0,
    )
    torch.testing.assert_close(item["cam_to_world"][0], torch.eye(4), atol=1e-5, rtol=0)
    # every real view sees the object
    assert item["mask"][item["view_valid"]].flatten(1).any(1).all()
    # the object stands upright on the floor
    assert abs(float(item["up"] @ item["rotation"][:, 1]) - 1.0) < 1e-4


def test_oracle_predictions_score_every_object_in_both_conventions(fixture, tmp_path):
    data = Scan2CADDataModule(**data_arguments(fixture, tmp_path / "frames"))
    data.setup("test")
    predictions = []
    for item in data.datasets["test"]:
        world_to_scan = item["world_to_scan"].double()
        raw_to_scan = raw_to_scan_from_canonical(
            world_to_scan[:3, :3] @ item["rotation"].double(),
            item["scale"].double(),
            world_to_scan[:3, :3] @ item["translation"].double() + world_to_scan[:3, 3],
            item["center"].double(),
            float(item["scale_factor"]),
        )
        predictions.append(
            AlignmentPrediction(
                item["id_scan"], item["catid"], item["id_cad"], raw_to_scan, item["center"].double()
            )
        )
    for use_center in (True, False):
        folder = tmp_path / f"oracle_{use_center}"
        write_prediction_csvs(predictions, folder, use_center)
        result = evaluate(fixture.annotations, fixture.appearances, folder, use_center=use_center)
        assert result.good["chair"] == result.total["chair"] == len(predictions) > 0


def test_missing_data_paths_are_named_with_their_variables(fixture, tmp_path):
    arguments = {
        **data_arguments(fixture, tmp_path),
        "scannet_root": None,
        "splits_dir": tmp_path / "nowhere",
    }
    with pytest.raises(
        FileNotFoundError,
        match=r"scannet_root is not set \(\$SCANNET_ROOT\).*splits_dir = .*nowhere",
    ):
        Scan2CADDataModule(**arguments).setup("fit")


def test_a_fine_tuning_config_without_its_variables_is_refused_before_anything_is_built(
    tmp_path, monkeypatch
):
    """Was a jsonargparse traceback about the pretrained path, and the data paths were checked only
    after the trainer and wandb were built."""
    for variable in (
        "SCANNET_ROOT",
        "SCAN2CAD_ANNOTATIONS",
        "SCAN2CAD_APPEARANCES",
        "SHAPENET_ROOT",
    ):
        monkeypatch.delenv(variable, raising=False)
    monkeypatch.setenv("SCANNET_SPLITS", str(tmp_path / "splits"))
    monkeypatch.setenv("TRANSPOSER_CHECKPOINT", str(tmp_path / "pretrained.ckpt"))
    root = tmp_path / "run"
    with pytest.raises(cli.UsageError) as refused:
        cli.main(
            [
                "fit",
                "--config",
                "configs/finetune_scan2cad_chair.yaml",
                f"--trainer.default_root_dir={root}",
            ]
        )
    message = str(refused.value)
    assert (
        f"model.init_args.init_weights = {tmp_path / 'pretrained.ckpt'} does not exist "
        "($TRANSPOSER_CHECKPOINT" in message
    )
    for field, variable in (
        ("scannet_root", "SCANNET_ROOT"),
        ("annotations", "SCAN2CAD_ANNOTATIONS"),
        ("appearances", "SCAN2CAD_APPEARANCES"),
        ("shapenet_root", "SHAPENET_ROOT"),
    ):
        assert f"data.init_args.{field} is not set (${variable})" in message
    assert (
        f"data.init_args.splits_dir = {tmp_path / 'splits'} does not exist ($SCANNET_SPLITS)"
        in message
    )
    assert not root.exists()  # no trainer, no wandb folder


def test_fine_tune_and_test_from_the_cli_write_the_benchmark_tables(fixture, pretrained, tmp_path):
    root, start = tmp_path / "run", tmp_path / "pretrained.ckpt"
    start.write_bytes(pretrained.read_bytes())
    common = [
        "--config",
        "configs/finetune_scan2cad_chair.yaml",
        f"--trainer.default_root_dir={root}",
        "--trainer.logger=false",
        "--trainer.enable_progress_bar=false",
        f"--model.init_args.init_weights={start}",
        f"--data.init_args.cad_latent_dir={tmp_path}/z",
        "--data.init_args.cad_fit_steps=2",
        "--model.init_args.iterations=2",
        "--model.init_args.fusion_views_size=16",
        "--model.init_args.chamfer_points=300",
        *[
            f"--data.init_args.{k}={v}"
            for k, v in data_arguments(fixture, tmp_path / "frames").items()
        ],
        "--data.init_args.num_workers=0",
    ]
    cli.main(["fit", *common, "--trainer.max_epochs=1"])
    checkpoint = root / "checkpoints" / "last.ckpt"
    # the CAD latents were cached
    assert checkpoint.is_file() and list((tmp_path / "z").rglob("*.pt"))
    recorded = torch.load(checkpoint, map_location="cpu", weights_only=False)["hyper_parameters"]
    own = set(inspect.signature(TransPoserModule.__init__).parameters) - {"self"}
    assert {
        name for name in recorded if not name.startswith("_")
    } <= own  # test --ckpt_path hands them back
    # from the pretrained file
    assert recorded["deepddf_network"] is not None and recorded["network"] is not None
    start.unlink()  # the fine-tuned checkpoint is self-contained
    cli.main(["test", *common, f"--ckpt_path={checkpoint}"])
    summary = root / "summary" / "scan2cad"
    # the configs test on the annotated validation scans (scannetv2_val.txt): Scan2CAD's test scans
    # are hidden
    assert sorted(p.name for p in (summary / "predictions_center").glob("*.csv")) == [
        "scene0001_00.csv"
    ]
    table = (summary / "table5.md").read_text()
    assert "with center" in table and "no center" in table and "chair" in table
    scores = json.loads((summary / "table5.json").read_text())
    again = evaluate(
        fixture.annotations,
        fixture.appearances,
        summary / "predictions_no_center",
        use_center=False,
    )
    assert scores["no center"]["counts"]["chair"] == {
        "good": again.good["chair"],
        "total": again.total["chair"],
    }
    shape = json.loads((summary / "shape_accuracy.json").read_text())
    assert 0.0 <= shape["instance_average"] <= 1.0 and "stand-in" in shape["definition"]
    assert json.loads((summary / "timing.json").read_text())["seconds_per_iteration_per_object"] > 0
    errors = json.loads((root / "summary" / "test_errors.json").read_text())
    assert len(errors["per_iteration"]["T"]) == 3  # initial estimate + 2 iterations
    # the scores' side file: one row per estimate
    rows = (summary / "scores.csv").read_text().splitlines()
    predicted = (
        (summary / "predictions_center" / "scene0001_00.csv").read_text().strip().splitlines()
    )
    assert rows[0] == "id_scan,catid,id_cad,score" and len(rows) - 1 == len(predicted)
    assert all(
        row.startswith("scene0001_00,") and 0 < float(row.split(",")[-1]) <= 1 for row in rows[1:]
    )
    cli.main(
        ["test", *common, f"--ckpt_path={checkpoint}", "--model.init_args.multi_start.starts=3"]
    )
    assert errors["score_calibration"]["count"] == len(rows) - 1
    several = json.loads((root / "summary" / "test_errors.json").read_text())
    assert several["score_calibration"]["count"] == len(rows) - 1
    # the option
    cli.main(["predict", *common, f"--ckpt_path={checkpoint}", "--data.init_args.test_split=test"])
    lines = [
        json.loads(line)
        for path in (root / "predictions").glob("*.jsonl")
        for line in path.read_text().splitlines()
    ]
    assert [line["key"] for line in lines] == ["scene0002_00/0"] and len(
        lines[0]["per_iteration"]
    ) == 3


def test_on_scans_the_module_starts_from_the_first_frame_and_targets_each_cads_fitted_latent(
    fixture, pretrained, tmp_path
):
    """No subclass: a TransPoserModule started from the pretrained file alone, on Scan2CAD data,
    takes the observed start of the data's category and the CAD-fitted target latents."""
    module = TransPoserModule(init_weights=str(pretrained), iterations=2, fusion_views_size=16)
    saved = torch.load(pretrained, map_location="cpu", weights_only=False)
    assert module.config == saved["hyper_parameters"]["network"]  # sizes from the file
    assert module.crop_size == 32 and module.mode == "transposer"
    torch.testing.assert_close(module.latent_table, saved["state_dict"]["latent_table"])
    torch.testing.assert_close(
        module.net.state_dict(),
        {k[len("net.") :]: v for k, v in saved["state_dict"].items() if k.startswith("net.")},
    )
    data = Scan2CADDataModule(
        **data_arguments(fixture, tmp_path / "frames"),
        cad_latent_dir=tmp_path / "z",
        cad_fit_steps=2,
    )
    seen = {}

    class Look(lightning.Callback):
        def on_test_batch_start(self, trainer, pl_module, batch, batch_idx, dataloader_idx=0):
            seen["start"] = pl_module.initialisation
            seen["initial"] = pl_module.initial_estimate(batch, fixed=True)
            seen["expected"] = ObservedStart(INITIAL_DIAGONAL_METRES["chair"], 0)(
                batch, pl_module.latent_table.mean(0), True
            )
            seen["target"] = pl_module.target(batch)["latent"]
            seen["cad"] = pl_module.cad_latents[batch["cad_index"]]

    trainer = lightning.Trainer(
        logger=False,
        enable_progress_bar=False,
        default_root_dir=tmp_path,
        limit_test_batches=1,
        callbacks=[Look()],
    )
    trainer.test(module, datamodule=data)
    assert isinstance(seen["start"], ObservedStart) and seen["start"].diagonal_metres == 1.0
    for field in ("p", "s", "z"):
        torch.testing.assert_close(
            getattr(seen["initial"], field), getattr(seen["expected"], field)
        )
    torch.testing.assert_close(seen["target"], seen["cad"])
    assert len(list((tmp_path / "z").rglob("*.pt"))) == len(data.cad_keys)  # fitted and cached
    assert not torch.equal(seen["target"][0], module.latent_table.mean(0))  # fitted, not the mean


def test_synthetic_shapes_are_refused_on_scans(fixture, pretrained, tmp_path):
    module = TransPoserModule(init_weights=str(pretrained), synthetic_shape_fraction=0.5)
    data = Scan2CADDataModule(**data_arguments(fixture, tmp_path / "frames"))
    trainer = lightning.Trainer(logger=False, enable_progress_bar=False, default_root_dir=tmp_path)
    with pytest.raises(ValueError, match="synthetic_shape_fraction 0.5: synthetic shapes are a"):
        trainer.fit(module, datamodule=data)
