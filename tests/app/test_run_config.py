"""A fit refused in its module's setup leaves no ``config.yaml`` behind (app/run_config.py):
LightningCLI wrote it first, and the corrected rerun into the same folder was refused as a used run
folder."""

from pathlib import Path
from types import SimpleNamespace

import pytest

import cli
from app.run_config import RunConfigCallback

TRANSPOSER = [
    "--config",
    "configs/transposer_tiny.yaml",
    "--trainer.logger=false",
    "--trainer.enable_progress_bar=false",
    "--trainer.enable_model_summary=false",
    "--trainer.max_epochs=1",
    "--trainer.limit_train_batches=1",
    "--trainer.limit_val_batches=0",
    "--data.init_args.image_size=32",
    "--data.init_args.batch_size=2",
    "--model.init_args.iterations=2",
    "--model.init_args.warmup_iterations=2",
    "--model.init_args.crop_size=32",
]


def test_a_setup_refusal_leaves_the_folder_free_for_the_corrected_fit(deepddf_checkpoint, tmp_path):
    run = tmp_path / "run"
    fit = [
        "fit",
        *TRANSPOSER,
        f"--model.init_args.deepddf_checkpoint={deepddf_checkpoint}",
        f"--trainer.default_root_dir={run}",
    ]
    with pytest.raises(
        ValueError, match=r"holds \d+ latents, but the data has \d+ DeepDDF training instances"
    ):
        # not the DeepDDF's chairs: refused in setup
        cli.main([*fit, "--data.init_args.num_procedural=40"])
    assert not (run / "config.yaml").exists()
    cli.main([*fit, "--data.init_args.num_procedural=24"])  # corrected: the DeepDDF's chairs
    assert (run / "checkpoints" / "last.ckpt").is_file()
    assert "num_procedural: 24" in (run / "config.yaml").read_text()


def test_a_failed_fit_keeps_the_config_of_a_folder_that_holds_its_checkpoints(tmp_path):
    config, checkpoints = tmp_path / "config.yaml", tmp_path / "checkpoints"
    checkpoints.mkdir()
    config.write_text("")
    trainer = SimpleNamespace(checkpoint_callbacks=[SimpleNamespace(dirpath=str(checkpoints))])
    for left, kept in (([], False), (["last.ckpt"], True)):
        for name in left:
            (checkpoints / name).write_bytes(b"")
        callback = RunConfigCallback.__new__(RunConfigCallback)
        callback.written = config
        callback.on_exception(trainer, None, RuntimeError("a step failed"))
        assert config.is_file() == kept
        config.write_text("")
    assert Path(checkpoints / "last.ckpt").is_file()
