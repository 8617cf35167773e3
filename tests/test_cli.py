import json

import pytest
from PIL import Image

import cli
from app.demo_stages import write_contact_sheet
from app.lightning_cli import transposer_cli


def test_demo_writes_a_contact_sheet_and_the_instance_list(tmp_path):
    sheet = write_contact_sheet(tmp_path, instances=2, size=48, seed=0)  # the demo's first stage
    image = Image.open(sheet)
    assert image.format == "PNG" and image.width > 100 and image.height > 200
    pixels = image.convert("RGB").getcolors(1 << 20)
    assert len(pixels) > 50  # rendered content, not a blank figure
    records = json.loads((tmp_path / "instances.json").read_text())
    categories = [r["key"].split("/")[1] for r in records]
    assert categories == [c for c in ("chair", "table", "cabinet", "display") for _ in range(2)]
    assert len({r["key"] for r in records}) == 8
    assert {r["synset_id"] for r in records} == {"03001627", "04379243", "02933112", "03211117"}


def test_main_dispatches_extra_commands(tmp_path):
    with pytest.raises(
        cli.UsageError, match=f"shipped weights in {tmp_path / 'none'} cannot be used"
    ):
        cli.main(
            [
                "demo",
                "--out",
                str(tmp_path / "out"),
                "--weights",
                str(tmp_path / "none"),
                "--instances",
                "1",
            ]
        )
    assert not (tmp_path / "out").exists()  # refused before the contact sheet


@pytest.mark.slow
def test_demo_runs_the_whole_pipeline(tmp_path):
    """One epoch each: DeepDDF fit + test, then TransPoser and the baseline on that DeepDDF, fit +
    test, then the report from those checkpoints (a few minutes)."""
    report = cli.demo(
        out=tmp_path, instances=1, size=32, train=True, deepddf_epochs=1, transposer_epochs=1
    )
    assert (tmp_path / "deepddf_tiny" / "summary" / "test_chamfer.json").is_file()
    for run, mode in (("transposer_tiny", "transposer"), ("baseline_ma_tiny", "baseline_ma")):
        errors = json.loads((tmp_path / run / "summary" / "test_errors.json").read_text())
        assert set(errors["per_iteration"]) == {"T", "R", "S"} and errors["mode"] == mode
        config = (tmp_path / run / "config.yaml").read_text()
        # the DeepDDF it just trained
        assert str(tmp_path / "deepddf_tiny" / "checkpoints") in config
        assert "init_rotation: axis_angle" in config  # fitted with the shipped models' recipe
    assert "Trained from scratch by this run" in report.read_text()
    assert (tmp_path / "figures" / "trajectory_0.png").is_file()


def test_a_batch_count_on_the_command_line_stays_a_count(tmp_path):
    """``--trainer.limit_train_batches=1`` is one batch, not 100 %: without ``rich`` installed, this
    stack parsed it as the float 1.0 (a fresh environment trained whole epochs where a run asked for
    one batch)."""
    built = transposer_cli()(
        args=[
            "--config",
            "configs/deepddf_tiny.yaml",
            "--trainer.logger=false",
            "--trainer.limit_train_batches=1",
            "--trainer.limit_val_batches=0.5",
            f"--trainer.default_root_dir={tmp_path}",
        ],
        run=False,
    )
    assert built.trainer.limit_train_batches == 1 and isinstance(
        built.trainer.limit_train_batches, int
    )
    assert built.trainer.limit_val_batches == 0.5
