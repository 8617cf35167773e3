"""ClassicalModule from the CLI: TransPoser's test outputs for a classical optimiser through the
tiny (untrained) DeepDDF; a DeepDDF from a TransPoser checkpoint; fit refused."""

import inspect
import json

import pytest
import torch

import cli
from app.run_folders import UsageError
from lightning_modules.classical_module import ClassicalModule
from lightning_modules.transposer_module import TransPoserModule
from networks.transposer_config import TINY_TRANSPOSER
from tests.fixtures.checkpoints import save_checkpoint

SMALL_RUN = [
    "--trainer.logger=false",
    "--trainer.enable_progress_bar=false",
    "--trainer.limit_test_batches=1",
    "--model.init_args.iterations=2",
    "--model.init_args.fusion_views_size=16",
    "--model.init_args.chamfer_points=300",
    "--model.init_args.settings.steps_per_iteration=1",
    "--model.init_args.settings.pixels_per_view=32",
    "--data.init_args.num_procedural=24",
    "--data.init_args.image_size=32",
    "--data.init_args.batch_size=2",
    "--data.init_args.test_trajectories_per_instance=1",
]
"""Overrides of the tiny configs for a quick run (the data match the ``deepddf_checkpoint``
fixture's latents)."""


@pytest.mark.parametrize("method", ["adam", "lm"])
def test_cli_test_writes_the_per_iteration_errors_and_timing(deepddf_checkpoint, tmp_path, method):
    cli.main(
        [
            "test",
            "--config",
            f"configs/classical_{method}_tiny.yaml",
            f"--trainer.default_root_dir={tmp_path}",
            f"--model.init_args.deepddf_checkpoint={deepddf_checkpoint}",
            *SMALL_RUN,
        ]
    )
    report = json.loads((tmp_path / "summary" / "test_errors.json").read_text())
    assert set(report["per_iteration"]) == {"T", "R", "S"}
    # initial + 2 iterations
    assert all(len(values) == 3 for values in report["per_iteration"].values())
    assert report["mode"] == f"classical_{method}" and report["network"]["method"] == method
    # the optimiser moved the estimates
    assert report["per_iteration"]["T"][1] != report["per_iteration"]["T"][0]
    assert (tmp_path / "summary" / "test_convergence.png").is_file()
    timing = json.loads((tmp_path / "summary" / "test_timing.json").read_text())
    assert timing["method"] == method and len(timing["seconds_per_iteration_per_trajectory"]) == 2
    assert all(seconds > 0 for seconds in timing["seconds_per_iteration_per_trajectory"])


def test_the_initial_estimates_are_transposers(deepddf_checkpoint, small_data, fast):
    """Iteration 0 of both modules is the same fixed initial estimate (B.4), so their curves start
    together."""
    data = small_data()
    data.setup("test")
    batch = torch.utils.data.default_collate([data.test_set[0], data.test_set[1]])
    classical, transposer = (
        ClassicalModule(deepddf_checkpoint),
        TransPoserModule(deepddf_checkpoint, **fast),
    )
    for mine, theirs in zip(
        classical.initial_estimate(batch, fixed=True).as_tuple(),
        transposer.initial_estimate(batch, fixed=True).as_tuple(),
        strict=True,
    ):
        torch.testing.assert_close(mine, theirs)


def test_the_deepddf_of_a_transposer_checkpoint_is_used(deepddf_checkpoint, tmp_path):
    transposer = TransPoserModule(
        deepddf_checkpoint, network=TINY_TRANSPOSER, crop_size=32, iterations=2
    )
    with torch.no_grad():
        transposer.latent_table.add_(1.0)  # unlike the DeepDDF checkpoint's
        next(transposer.deepddf.parameters()).mul_(2.0)
    path = tmp_path / "transposer.ckpt"
    module = ClassicalModule(str(save_checkpoint(transposer, path)))
    torch.testing.assert_close(module.latent_table, transposer.latent_table)
    for name, value in transposer.deepddf.state_dict().items():
        torch.testing.assert_close(module.deepddf.state_dict()[name], value)
    # nothing to train
    assert not hasattr(module, "net") and not any(p.requires_grad for p in module.parameters())


def test_its_settings_are_its_own_arguments(deepddf_checkpoint):
    """The parent reads typed settings, not hparams: the classical module records only its own
    arguments."""
    module = ClassicalModule(deepddf_checkpoint, iterations=3, views_every=1, seed=5)
    assert (
        module.schedule.iterations,
        module.schedule.views_every,
        module.initialisation.seed,
    ) == (3, 1, 5)
    assert module.mode == "classical_adam"
    own = set(inspect.signature(ClassicalModule.__init__).parameters) - {"self"}
    assert set(module.hparams) == own and module.hparams.iterations == 3
    assert module.hparams.deepddf_network is not None and module.hparams.num_latents == len(
        module.latent_table
    )


def test_fit_is_refused(deepddf_checkpoint, tmp_path):
    with pytest.raises(
        UsageError, match=r"ClassicalModule defines no training_step\(\), so `fit` cannot run it"
    ):
        cli.main(
            [
                "fit",
                "--config",
                "configs/classical_adam_tiny.yaml",
                f"--trainer.default_root_dir={tmp_path}",
                f"--model.init_args.deepddf_checkpoint={deepddf_checkpoint}",
                *SMALL_RUN,
            ]
        )
