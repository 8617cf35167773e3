"""Subcommands a module cannot run are refused before anything is built, naming the module and what
it supports."""

import pytest

import cli
from app.run_folders import UsageError
from app.subcommand_checks import check_subcommand, supported_subcommands
from lightning_modules.classical_module import ClassicalModule
from lightning_modules.deepsdf_module import DeepSDFModule
from lightning_modules.transposer_module import TransPoserModule


def test_supported_subcommands_follow_the_steps_each_module_defines():
    assert supported_subcommands(TransPoserModule) == ["fit", "validate", "test", "predict"]
    assert supported_subcommands(DeepSDFModule) == ["fit", "validate"]
    assert supported_subcommands(ClassicalModule) == ["test", "predict"]  # nothing to train


@pytest.mark.parametrize("subcommand", ["fit", "validate", None])
def test_what_a_module_supports_passes(subcommand):
    check_subcommand("lightning_modules.deepsdf_module.DeepSDFModule", subcommand)


def test_a_deepsdf_test_is_refused_from_the_command_line_before_the_run_folder_is_made(tmp_path):
    root = tmp_path / "run"
    for subcommand, step in (("test", "test_step"), ("predict", "predict_step")):
        with pytest.raises(
            UsageError,
            match=rf"^DeepSDFModule defines no {step}\(\), so `{subcommand}` cannot run "
            r"it; it supports fit, validate \(model.class_path lightning_modules",
        ):
            cli.main(
                [
                    subcommand,
                    "--config",
                    "configs/deepsdf_tiny.yaml",
                    "--trainer.logger=false",
                    f"--trainer.default_root_dir={root}",
                ]
            )
    assert not root.exists()
