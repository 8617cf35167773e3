"""No non-finite step and no non-finite checkpoint (lightning_modules/nonfinite_guard.py), and
DeepDDF checkpoints refused for data of another category or shape set."""

import math
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch

import cli
from app.lightning_cli import transposer_cli
from datamodules.contracts import latent_table_identity
from estimation import transposer_losses
from lightning_modules import transposer_module
from lightning_modules.deepddf_module import DeepDDFModule
from lightning_modules.nonfinite_guard import (
    NonFiniteGuard,
    check_finite_state,
    finite_gradients,
    nonfinite_tensors,
)
from lightning_modules.transposer_module import TransPoserModule

SMALL = [
    "--trainer.logger=false",
    "--trainer.enable_progress_bar=false",
    "--trainer.max_epochs=2",
    "--trainer.limit_val_batches=0",
    "--data.init_args.num_procedural=24",
    "--data.init_args.image_size=32",
    "--data.init_args.batch_size=2",
]
TRANSPOSER = [
    "--config",
    "configs/transposer_tiny.yaml",
    *SMALL,
    "--trainer.limit_train_batches=2",
    "--model.init_args.iterations=2",
    "--model.init_args.warmup_iterations=2",
    "--model.init_args.crop_size=32",
]
DEEPDDF = [
    "--config",
    "configs/deepddf_tiny.yaml",
    *SMALL,
    "--trainer.limit_train_batches=3",
    "--model.init_args.rays_per_view=64",
    "--model.init_args.normal_rays_per_view=16",
]


def checkpoint_files(folder: Path) -> list[Path]:
    return sorted(folder.rglob("*.ckpt"))


def assert_every_checkpoint_is_finite(folder: Path) -> None:
    for path in checkpoint_files(folder):
        checkpoint = torch.load(path, map_location="cpu", weights_only=False)
        assert not nonfinite_tensors(
            {
                "state_dict": checkpoint["state_dict"],
                "optimizer_states": checkpoint["optimizer_states"],
            }
        ), path


def test_a_nan_loss_stops_the_transposer_run_naming_the_batch_and_saves_nothing_non_finite(
    deepddf_checkpoint, tmp_path
):
    with pytest.raises(
        FloatingPointError,
        match=r"non-finite loss at epoch 0, batch \d, iteration \d, instances \["
        r".*stopping after 3 skipped steps in a row",
    ):
        cli.main(
            [
                "fit",
                *TRANSPOSER,
                f"--model.init_args.deepddf_checkpoint={deepddf_checkpoint}",
                "--model.init_args.lambda_z=.nan",
                "--model.init_args.max_nonfinite_steps=3",
                f"--trainer.default_root_dir={tmp_path}",
            ]
        )
    assert_every_checkpoint_is_finite(tmp_path)


def test_a_nan_loss_stops_the_deepddf_run_and_saves_nothing_non_finite(tmp_path):
    with pytest.raises(
        FloatingPointError, match=r"non-finite loss at epoch 0, batch \d, instances \[.*stopping"
    ):
        cli.main(
            [
                "fit",
                *DEEPDDF,
                "--model.init_args.lambda_normal=.nan",
                "--model.init_args.max_nonfinite_steps=2",
                f"--trainer.default_root_dir={tmp_path}",
            ]
        )
    assert_every_checkpoint_is_finite(tmp_path)


def test_one_bad_iteration_is_skipped_and_undone_and_training_goes_on(
    deepddf_checkpoint, fast, small_data, monkeypatch
):
    """The network's parameters and BatchNorm statistics after a skipped iteration are those before
    it; the next iteration steps again."""
    data = small_data()
    data.setup("fit")
    module = TransPoserModule(deepddf_checkpoint, **{**fast, "warmup_iterations": 3})
    batch = next(iter(data.train_dataloader()))
    calls, snapshots = [], []
    real_loss = transposer_losses.transposer_loss

    def flaky_loss(*args, **kwargs):
        terms = real_loss(*args, **kwargs)
        calls.append(len(calls))
        snapshots.append({k: v.detach().clone() for k, v in module.net.state_dict().items()})
        return {**terms, "loss": terms["loss"] * math.nan} if len(calls) == 2 else terms

    monkeypatch.setattr(transposer_module, "transposer_loss", flaky_loss)
    optimizer = torch.optim.Adam(module.net.parameters(), lr=1e-3)
    module.optimizers = lambda: optimizer
    module.manual_backward = lambda loss: loss.backward()
    module.log_dict = module.log = lambda *a, **k: None
    module.trainer = SimpleNamespace(
        current_epoch=0, strategy=SimpleNamespace(reduce_boolean_decision=lambda d, all=True: d)
    )
    at_skip = []
    real_skip = module.nonfinite.skip
    module.nonfinite.skip = lambda *args: (
        at_skip.append({k: b.clone() for k, b in module.net.named_buffers()}),
        real_skip(*args),
    )[1]
    before = {k: v.detach().clone() for k, v in module.net.state_dict().items()}
    module.training_step(batch, 0)
    after = module.net.state_dict()
    assert len(calls) == 3 and module.nonfinite.skipped == 1 and module.nonfinite.consecutive == 0
    parameters = [name for name, _ in module.net.named_parameters()]
    # iteration 1 (the NaN) took no step: iteration 2 starts from iteration 1's weights
    for name in parameters:
        torch.testing.assert_close(snapshots[2][name], snapshots[1][name], rtol=0, atol=0)
    for name, buffer in at_skip[0].items():  # and its forward's BatchNorm statistics were undone
        torch.testing.assert_close(buffer, snapshots[0][name], rtol=0, atol=0)
    # iteration 0 stepped
    assert any(not torch.equal(before[k], snapshots[1][k]) for k in parameters)
    assert any(not torch.equal(snapshots[2][k], after[k]) for k in parameters)  # and iteration 2
    assert all(torch.isfinite(v).all() for v in after.values() if v.is_floating_point())


def test_a_checkpoint_with_a_non_finite_tensor_is_refused():
    good = {
        "state_dict": {"a": torch.ones(2)},
        "optimizer_states": [{"state": {0: {"exp_avg": torch.zeros(2)}}}],
    }
    check_finite_state(good)
    bad = {
        "state_dict": {"a": torch.ones(2)},
        "optimizer_states": [{"state": {0: {"exp_avg": torch.tensor([0.0, math.inf])}}}],
    }
    with pytest.raises(FloatingPointError, match=r"optimizer_states\[0\].state.0.exp_avg"):
        check_finite_state(bad)
    assert nonfinite_tensors(
        {"x": torch.tensor([math.nan]), "n": torch.tensor([1]), "y": [torch.ones(1)]}
    ) == ["x"]


def test_the_guard_counts_and_stops_after_the_limit():
    guard = NonFiniteGuard(max_consecutive=2)
    guard.skip("loss", "here")
    guard.step_taken()
    guard.skip("gradient", "there")
    with pytest.raises(
        FloatingPointError, match="non-finite loss at again: step skipped .2 in a row, 3 in all"
    ):
        guard.skip("loss", "again")
    with pytest.raises(ValueError, match="at least 1"):
        NonFiniteGuard(0)


def deepddf_checkpoint_of(path: Path, source: Path, identity: dict) -> Path:
    checkpoint = torch.load(source, map_location="cpu", weights_only=False)
    checkpoint["hyper_parameters"]["data_identity"] = identity
    torch.save(checkpoint, path)
    return path


def test_a_deepddf_of_another_category_or_shape_set_is_refused(
    deepddf_checkpoint, fast, small_data, tmp_path
):
    data = small_data()
    truth = {
        "category": "chair",
        "instances": data.num_latents,
        "keys_sha256": latent_table_identity("chair", data.latent_keys)["keys_sha256"],
    }
    trainer = SimpleNamespace(datamodule=data, strategy=None)
    matching = TransPoserModule(
        deepddf_checkpoint_of(tmp_path / "same.ckpt", deepddf_checkpoint, truth), **fast
    )
    matching.trainer = trainer
    matching.setup("test")  # accepted
    for field, wrong in (("category", "table"), ("keys_sha256", "0123456789abcdef")):
        path = deepddf_checkpoint_of(
            tmp_path / f"{field}.ckpt", deepddf_checkpoint, {**truth, field: wrong}
        )
        module = TransPoserModule(path, **fast)
        assert module.hparams.deepddf_data[field] == wrong
        module.trainer = trainer
        with pytest.raises(
            ValueError,
            match=rf"trained on {field} '{wrong}', the data's latent rows are {field} "
            rf"'{truth[field]}'",
        ):
            module.setup("test")


def test_a_deepddf_checkpoint_records_its_shapes_and_refuses_to_fit_others(tmp_path):
    cli.main(
        [
            "fit",
            *DEEPDDF,
            "--trainer.max_epochs=1",
            f"--trainer.default_root_dir={tmp_path / 'run'}",
        ]
    )
    last = tmp_path / "run" / "checkpoints" / "last.ckpt"
    identity = DeepDDFModule.load_from_checkpoint(last).hparams.data_identity
    assert (
        identity["category"] == "chair"
        and identity["instances"] == 19
        and len(identity["keys_sha256"]) == 16
    )
    with pytest.raises(
        ValueError, match="this DeepDDFModule's latents belong to"
    ):  # resumed on other shapes
        cli.main(
            [
                "fit",
                *DEEPDDF,
                "--data.init_args.seed=5",
                f"--ckpt_path={last}",
                f"--trainer.default_root_dir={tmp_path / 'other'}",
            ]
        )
    # its own shapes: validated
    cli.main(
        [
            "validate",
            *DEEPDDF,
            f"--ckpt_path={last}",
            f"--trainer.default_root_dir={tmp_path / 'run'}",
            "--trainer.limit_val_batches=1",
        ]
    )
    # validated on other shapes (its own latents scored against other chairs, silently)
    with pytest.raises(
        ValueError, match="latents belong to .* validate it on the data it was trained on"
    ):
        cli.main(
            [
                "validate",
                *DEEPDDF,
                "--data.init_args.seed=5",
                f"--ckpt_path={last}",
                f"--trainer.default_root_dir={tmp_path / 'validated'}",
            ]
        )
    # a TransPoser built by the CLI records the DeepDDF's key hash (the nested checkpoint load
    # inside LightningCLI's instantiation saw the TransPoser's hyper-parameters, so only category
    # and count were recorded and compared)
    transposer = [*TRANSPOSER, f"--model.init_args.deepddf_checkpoint={last}"]
    built = transposer_cli()(
        args=[*transposer, f"--trainer.default_root_dir={tmp_path / 'tp'}"], run=False
    )
    assert built.model.hparams.deepddf_data == identity
    with pytest.raises(
        ValueError,
        match=rf"trained on keys_sha256 '{identity['keys_sha256']}', the data's latent "
        rf"rows are keys_sha256 '[0-9a-f]{{16}}'",
    ):  # other chairs, same count
        cli.main(
            [
                "fit",
                *transposer,
                "--data.init_args.seed=9",
                "--model.init_args.seed=9",  # 19 chairs too
                f"--trainer.default_root_dir={tmp_path / 'tp_other'}",
            ]
        )


@pytest.mark.parametrize("bad", [None, math.nan, math.inf, -math.inf])
def test_finite_gradients_agrees_with_a_check_of_every_entry(bad):
    parameters = [torch.nn.Parameter(torch.randn(shape)) for shape in [(3, 4), (5,), (2, 2, 2)]]
    parameters.append(torch.nn.Parameter(torch.ones(2)))  # no gradient: not checked
    for parameter in parameters[:3]:
        parameter.grad = torch.randn_like(parameter) * 1e3
    if bad is not None:
        parameters[1].grad[3] = bad
    expected = all(bool(torch.isfinite(p.grad).all()) for p in parameters if p.grad is not None)
    assert finite_gradients(parameters) is expected is (bad is None)
    assert finite_gradients([torch.nn.Parameter(torch.ones(1))])  # nothing to check
