"""TransPoser's LightningModule and CLI on a tiny (untrained) DeepDDF: mechanics, flags, curriculum,
resume."""

import json
import math
from dataclasses import replace
from types import SimpleNamespace

import lightning
import pytest
import torch
from lightning.pytorch import Trainer, seed_everything
from lightning.pytorch.callbacks import ModelCheckpoint
from torch.utils.data import default_collate

import cli
from app.cli_aliases import ABLATION_SWITCHES, resolve_aliases
from app.lightning_cli import transposer_cli
from datamodules.trajectories import TrajectoryDataModule
from estimation.estimate_score import estimate_score
from estimation.loop import active_views, prepare_step
from estimation.multi_start import repeat_views
from lightning_modules import transposer_module
from lightning_modules.transposer_module import TransPoserModule
from networks import learned_optimisers
from networks.deepddf_config import TINY_DEEPDDF
from networks.estimate import Estimate, apply_update
from networks.transposer_config import TINY_TRANSPOSER, ablation_switches

SINGLE_PROCESS = SimpleNamespace(
    current_epoch=0,
    strategy=SimpleNamespace(reduce_boolean_decision=lambda decision, all=True: decision),
)
"""What training_step reads of a trainer when a test calls it directly: one process."""


def trainer(root, epochs, **kwargs):
    return Trainer(
        max_epochs=epochs,
        default_root_dir=root,
        logger=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        accelerator="cpu",
        limit_train_batches=1,
        limit_val_batches=1,
        limit_test_batches=1,
        **kwargs,
    )


def parameter_names(module) -> set[str]:
    return {name for name, _ in module.net.named_parameters()}


def test_flags_change_what_is_built(deepddf_checkpoint, fast):
    def built(mode="transposer", **switches):
        network = replace(fast["network"], **switches)
        return parameter_names(
            TransPoserModule(deepddf_checkpoint, **{**fast, "network": network}, mode=mode)
        )

    full = built()
    assert any("decoder" in n for n in full) and any("camera_pe" in n for n in full)
    assert any("current_view" in n for n in full)
    assert not any("decoder" in n for n in built(use_decoder=False))
    assert not any("camera_pe" in n for n in built(use_camera_pe=False))
    assert not any("current_view" in n for n in built(use_current_view_token=False))
    assert not any("encoder" in n for n in built(mode="baseline_ma"))
    assert not any("latent_step_gate" in n for n in full)  # the paper's Δz alone by default
    for mode in ("transposer", "baseline_ma"):
        assert "update_heads.latent_step_gate.weight" in built(mode, latent_gradient_step=0.1)
    first_conv = "features.backbone.conv1.weight"
    module = TransPoserModule(
        deepddf_checkpoint, **{**fast, "network": replace(fast["network"], use_nocs=False)}
    )
    # depth + mask instead of surface map + mask
    assert module.net.get_parameter(first_conv).shape[1] == 2
    with pytest.raises(ValueError, match="mode"):
        TransPoserModule(deepddf_checkpoint, mode="ma")


def test_the_network_config_is_the_one_source_of_its_sizes(deepddf_checkpoint, fast):
    """The latent size comes from the DeepDDF (a different explicit one is refused); TransPoser-only
    switches are refused for the baseline instead of being ignored."""
    module = TransPoserModule(deepddf_checkpoint, **fast)
    assert module.config.latent_dim == module.deepddf.config.latent_dim == TINY_DEEPDDF.latent_dim
    with pytest.raises(ValueError, match="network.latent_dim is 7"):
        TransPoserModule(
            deepddf_checkpoint, **{**fast, "network": replace(fast["network"], latent_dim=7)}
        )
    with pytest.raises(ValueError, match="use_decoder=false applies to TransPoser only"):
        TransPoserModule(
            deepddf_checkpoint,
            **{**fast, "network": replace(fast["network"], use_decoder=False)},
            mode="baseline_ma",
        )


def test_cli_flags_reach_the_module(deepddf_checkpoint, tmp_path):
    base = [
        "--config",
        "configs/transposer_tiny.yaml",
        f"--model.init_args.deepddf_checkpoint={deepddf_checkpoint}",
        "--trainer.logger=false",
        f"--trainer.default_root_dir={tmp_path}",
    ]
    full = transposer_cli()(args=base, run=False).model
    ablated = transposer_cli()(
        args=[*base, "--config", "configs/ablations/no_decoder.yaml"], run=False
    ).model
    assert full.net.decoder_layers is not None and ablated.net.decoder_layers is None
    assert ablated.config.d_model == 64  # the tiny sizes survive the ablation config
    flag = transposer_cli()(
        args=[*base, "--model.use_decoder", "false"], run=False
    ).model  # the alias
    network_flag = transposer_cli()(
        args=[*base, "--model.init_args.network.use_decoder=false"], run=False
    ).model
    assert parameter_names(flag) == parameter_names(network_flag) == parameter_names(ablated)
    assert not any("decoder" in name for name in parameter_names(flag))
    assert any("decoder" in name for name in parameter_names(full))
    baseline = transposer_cli()(args=[*base, "--model.init_args.mode=baseline_ma"], run=False).model
    assert type(baseline.net).__name__ == "BaselineMA"
    with pytest.raises(SystemExit):  # a conflicting pair of spellings is refused
        transposer_cli()(
            args=[
                *base,
                "--model.use_decoder=false",
                "--model.init_args.network.use_decoder",
                "true",
            ],
            run=False,
        )
    with pytest.raises(SystemExit):  # the switches no longer exist beside the network config
        transposer_cli()(args=[*base, "--model.init_args.use_decoder_typo=false"], run=False)


def test_curriculum_resumes_mid_schedule_and_test_writes_reports(
    deepddf_checkpoint, tmp_path, fast, small_data
):
    seed_everything(0)
    checkpoints = tmp_path / "checkpoints"
    module = TransPoserModule(deepddf_checkpoint, **{**fast, "warmup_epochs": 2})
    first = trainer(tmp_path, 1, callbacks=[ModelCheckpoint(dirpath=checkpoints, save_last=True)])
    first.fit(module, datamodule=small_data())
    assert module.iterations_now() == 2  # still in the warm-up after epoch 0
    # no checkpoint choice in the warm-up
    assert first.callback_metrics["val/loss_after_curriculum"] == math.inf
    resumed = TransPoserModule(deepddf_checkpoint, **{**fast, "warmup_epochs": 2})
    seen = []
    original = resumed.run

    def recording_run(batch, fixed, iterations, on_iteration=None, views=None):
        if not fixed:
            seen.append((resumed.current_epoch, iterations))
        return original(batch, fixed, iterations, on_iteration, views)

    resumed.run = recording_run
    again = trainer(tmp_path, 3, callbacks=[ModelCheckpoint(dirpath=checkpoints, save_last=True)])
    again.fit(resumed, datamodule=small_data(), ckpt_path=checkpoints / "last.ckpt")
    assert seen == [(1, 2), (2, 4)]  # epoch 1 still warms up, epoch 2 runs all iterations
    assert again.callback_metrics["val/loss_after_curriculum"] == again.callback_metrics["val/loss"]
    again.test(resumed, datamodule=small_data())
    report = json.loads((tmp_path / "summary" / "test_errors.json").read_text())
    assert set(report["per_iteration"]) == {"T", "R", "S"}
    # what the test started from
    assert report["start"]["init_rotation"] == resumed.hparams.init_rotation
    assert report["start"]["multi_start"]["starts"] == 1
    # initial + 4 iterations
    assert all(len(values) == 5 for values in report["per_iteration"].values())
    assert set(report["median_per_iteration"]) == {"T", "R", "S"}
    assert set(report["success_per_iteration"]) == {
        "R_within_5deg",
        "R_within_15deg",
        "R_within_30deg",
        "t_within_2cm",
        "t_within_5cm",
    }
    assert all(
        len(v) == 5 and all(0 <= x <= 1 for x in v)
        for v in report["success_per_iteration"].values()
    )
    # every tested estimate scored (limit_test_batches=1, batch 2)
    calibration = report["score_calibration"]
    assert calibration["count"] == 2 and calibration["success"] == "R_within_15deg and t_within_5cm"
    assert "score_auroc" in report and sum(row["count"] for row in calibration["reliability"]) == 2
    assert (tmp_path / "summary" / "test_score_reliability.png").stat().st_size > 5_000
    assert (tmp_path / "summary" / "test_convergence.png").is_file()
    assert "| 4 |" in (tmp_path / "summary" / "test_convergence.md").read_text()
    attention = torch.tensor(report["attention_per_iteration"])  # (4 iterations, 2 views used)
    assert attention.shape == (4, 2)
    # one view before t = 2
    torch.testing.assert_close(attention[:2], torch.tensor([[1.0, 0.0], [1.0, 0.0]]))
    torch.testing.assert_close(attention.sum(1), torch.ones(4))
    assert (tmp_path / "summary" / "test_attended_views.png").is_file()
    history = [
        json.loads(line)
        for line in (tmp_path / "summary" / "val_history.jsonl").read_text().splitlines()
    ]
    assert [record["epoch"] for record in history] == [0, 1, 2]
    assert all(len(record["per_iteration"]["T"]) == 5 for record in history)
    validation = small_data()
    validation.setup("fit")
    # = their latent rows; limit_val_batches=1, batch 2
    validated = validation.val_set.instances[:2]
    table = resumed.latent_table
    initial_error = (table.mean(0) - table[validated]).pow(2).mean(-1).mean()
    for record in history:  # iteration 0 is the mean training latent
        assert len(record["latent_mse_per_iteration"]) == 5
        assert record["latent_mse_per_iteration"][0] == pytest.approx(
            float(initial_error), rel=1e-4
        )
    assert (tmp_path / "summary" / "val_inputs_0.png").is_file()
    assert "S_true_latent" not in report  # DeepDDF's test chairs have no latent
    known = small_data(test_instances="val")
    again.test(resumed, datamodule=known)
    assert known.test_set.instances == known.val_set.instances and known.test_set.has_latents
    report = json.loads((tmp_path / "summary" / "test_errors.json").read_text())
    assert math.isfinite(report["S_true_latent"]) and report["S_true_latent"] > 0
    shape = report["per_iteration"]["S"]
    assert report["S_gap_closed_per_iteration"] == pytest.approx(
        [(shape[0] - s) / (shape[0] - report["S_true_latent"]) for s in shape]
    )
    latent_mse = report["latent_mse_per_iteration"]
    assert len(latent_mse) == 5 and all(math.isfinite(v) for v in latent_mse)
    # iteration 0 is the mean training latent: its MSE to each known test instance's row of the
    # table
    table = resumed.latent_table
    # limit_test_batches=1, batch 2
    tested = [int(known.test_set[i]["latent_index"]) for i in range(2)]
    expected = (table.mean(0) - table[tested]).pow(2).mean(-1).mean()
    assert latent_mse[0] == pytest.approx(float(expected), rel=1e-4)


def test_training_step_updates_the_network_once_per_iteration(deepddf_checkpoint, fast, small_data):
    seed_everything(1)
    data = small_data()
    data.setup("fit")
    module = TransPoserModule(deepddf_checkpoint, **fast)
    batch = next(iter(data.train_dataloader()))
    steps = []
    optimizer = torch.optim.Adam(module.net.parameters(), lr=1e-3)
    original_step = optimizer.step
    optimizer.step = lambda *a, **k: (steps.append(1), original_step(*a, **k))[1]
    module.optimizers = lambda: optimizer
    module.manual_backward = lambda loss: loss.backward()
    module.log_dict = module.log = lambda *a, **k: None
    module.trainer = SINGLE_PROCESS
    module.training_step(batch, 0)
    assert len(steps) == module.iterations_now()


@pytest.mark.parametrize("mode", ["transposer", "baseline_ma"])
def test_the_latent_update_fits_a_fixed_batch(deepddf_checkpoint, mode, fast, small_data):
    """Gradients reach Δz through the whole network: on inputs that repeat, the latent error falls
    100× (benchmarks/latent_learning.py asks whether it is learned from fresh trajectories)."""
    seed_everything(3)
    data = small_data()
    data.setup("fit")
    module = TransPoserModule(
        deepddf_checkpoint, **{**fast, "network": replace(TINY_TRANSPOSER, dropout=0.0)}, mode=mode
    )
    batch = default_collate([data.train_set[i] for i in range(4)])
    target = module.target(batch)["latent"]
    start = Estimate.from_pose(
        batch["rotation"],
        batch["scale"],
        batch["translation"],
        module.latent_table.mean(0).expand(4, -1),
    )
    active = torch.zeros(4, 3, dtype=torch.bool)
    active[:, 0] = True
    inputs = prepare_step(module.deepddf, start, module.views(batch), active, fast["crop_size"])
    optimizer = torch.optim.Adam(module.net.parameters(), lr=1e-3)
    errors = []
    for _ in range(80):
        output = module.net(
            inputs.observed, inputs.predicted, inputs.difference, inputs.condition, active, start
        )
        loss = (apply_update(start, output.update).z - target).pow(2).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        errors.append(float(loss))
    assert min(errors[-10:]) < errors[0] / 100


def test_training_on_synthetic_shapes_uses_their_views_and_latents(
    deepddf_checkpoint, monkeypatch, fast, small_data
):
    """The views and target latents that synthetic_shape_views returns are the ones the loop and the
    loss see (its own behaviour: tests/estimation/test_synthetic_shapes.py)."""
    seed_everything(2)
    data = small_data()
    data.setup("fit")
    module = TransPoserModule(deepddf_checkpoint, **fast, synthetic_shape_fraction=0.5)
    batch = next(iter(data.train_dataloader()))
    calls, seen_views, seen_latents, logged = [], [], [], {}

    def marked_views(deepddf, views, truth, table, fraction):
        calls.append(fraction)
        torch.testing.assert_close(truth.z, module.latent_table[batch["latent_index"]])
        replaced = torch.tensor([True, False])
        return replace(views, depth=views.depth * 1.1), truth.z + 1.0, replaced

    monkeypatch.setattr(transposer_module, "synthetic_shape_views", marked_views)
    monkeypatch.setattr(
        transposer_module,
        "transposer_loss",
        lambda estimate, target, weights: (
            seen_latents.append(target["latent"]),
            {"loss": estimate.p.sum() + estimate.z.sum()},
        )[1],
    )
    original_run = module.run
    module.run = lambda batch, fixed, iterations, on_iteration=None, views=None: (
        seen_views.append(views),
        original_run(batch, fixed, iterations, on_iteration, views),
    )[1]
    module.optimizers = lambda: torch.optim.Adam(module.net.parameters())
    module.manual_backward = lambda loss: loss.backward()
    module.log_dict = lambda *a, **k: None
    module.log = lambda name, value, **k: logged.__setitem__(name, float(value))
    module.trainer = SINGLE_PROCESS
    module.training_step(batch, 0)
    assert calls == [0.5] and logged["train/synthetic_shapes"] == 0.5
    torch.testing.assert_close(seen_views[0].depth, batch["depth"] * 1.1)
    assert len(seen_latents) == module.iterations_now()
    for latent in seen_latents:
        torch.testing.assert_close(latent, module.latent_table[batch["latent_index"]] + 1.0)
    with pytest.raises(ValueError, match="synthetic_shape_fraction"):
        TransPoserModule(deepddf_checkpoint, **fast, synthetic_shape_fraction=1.5)


def test_synthetic_shapes_mix_only_transposer_training_latents(
    deepddf_checkpoint, fast, small_data
):
    data = small_data()
    data.setup("fit")
    module = TransPoserModule(deepddf_checkpoint, **fast, synthetic_shape_fraction=0.5)
    # not set up: every row
    torch.testing.assert_close(module.mixing_latents(), module.latent_table)
    # what setup reads of the trainer
    module.trainer = SimpleNamespace(datamodule=data, strategy=None)
    module.setup("fit")
    train_rows = {int(data.train_set[i]["latent_index"]) for i in range(len(data.train_set))}
    val_rows = {int(data.val_set[i]["latent_index"]) for i in range(len(data.val_set))}
    table = module.mixing_latents()
    assert len(table) == len(train_rows) and val_rows and not train_rows & val_rows
    for row in range(len(module.latent_table)):
        present = (table == module.latent_table[row]).all(-1).any()
        assert bool(present) == (row in train_rows)


SMALL_RUN = [
    "--trainer.logger=false",
    "--trainer.limit_train_batches=1",
    "--trainer.enable_progress_bar=false",
    "--model.init_args.iterations=2",
    "--model.init_args.warmup_iterations=2",
    "--model.init_args.crop_size=32",
    "--model.init_args.fusion_views_size=16",
    "--model.init_args.chamfer_points=300",
    "--data.init_args.num_procedural=24",
    "--data.init_args.image_size=32",
    "--data.init_args.batch_size=2",
    "--data.init_args.test_trajectories_per_instance=1",
]


def test_ablation_sweep_writes_the_table_of_its_runs(deepddf_checkpoint, tmp_path):
    table = cli.ablation_sweep(
        out=tmp_path,
        variants=("transposer", "no_decoder"),
        epochs=1,
        overrides=(f"--model.init_args.deepddf_checkpoint={deepddf_checkpoint}", *SMALL_RUN),
    )
    rows = [line.split(" | ") for line in table.read_text().splitlines()[2:5]]
    assert [row[0] for row in rows] == ["| TransPoser", "| w/o Dec.", "| (initial estimate)"]
    for row, variant in zip(rows, ("transposer", "no_decoder"), strict=False):
        report = json.loads(
            (tmp_path / variant / "seed0" / "summary" / "test_errors.json").read_text()
        )
        assert [float(v) for v in row[1:4]] == [
            round(report["per_iteration"][m][-1], 2) for m in ("T", "R", "S")
        ]
    assert "configs/ablations/no_decoder.yaml" in rows[1][5] and "seed 0: last.ckpt" in rows[1][6]
    assert "use_decoder: false" in (tmp_path / "no_decoder" / "seed0" / "config.yaml").read_text()
    assert "use_decoder: true" in (tmp_path / "transposer" / "seed0" / "config.yaml").read_text()


def test_ablations_are_the_yaml_files_named_by_their_first_line(tmp_path):
    names = cli.ablation_names()
    assert set(names) == {"transposer"} | {
        path.stem for path in (cli.CONFIG_DIR / "ablations").glob("*.yaml")
    }
    assert (
        names["no_decoder"] == "w/o Dec." and names["baseline_ma"] == "Baseline based on Ma et al."
    )
    assert cli.ABLATIONS[0] == "transposer"
    (tmp_path / "unnamed.yaml").write_text("model:\n  init_args:\n    mode: baseline_ma\n")
    with pytest.raises(ValueError, match="unnamed.yaml: the first line"):
        cli.ablation_names(tmp_path)


def test_alias_resolution_of_the_ablation_switches():
    assert resolve_aliases(
        ["fit", "--model.use_nocs", "false", "--model.init_args.use_camera_pe=False"]
    ) == [
        "fit",
        "--model.init_args.network.use_nocs=false",
        "--model.init_args.network.use_camera_pe=False",
    ]
    assert resolve_aliases(
        ["--model.use_decoder=false", "--model.init_args.network.use_decoder", "FALSE"]
    ) == [
        "--model.init_args.network.use_decoder=false",
        "--model.init_args.network.use_decoder=FALSE",
    ]
    with pytest.raises(
        ValueError, match="conflicting values for --model.init_args.network.use_decoder"
    ):
        resolve_aliases(["--model.use_decoder=false", "--model.init_args.use_decoder=true"])
    with pytest.raises(ValueError, match="needs a value"):
        resolve_aliases(["--model.use_decoder"])
    assert resolve_aliases(["--model.latent_gradient_step", "0.1"]) == [
        "--model.init_args.network.latent_gradient_step=0.1"
    ]


def test_every_ablation_switch_has_its_config_and_the_baseline_refuses_the_transposer_only_ones(
    deepddf_checkpoint,
):
    """The switches come from TransPoserConfig's field metadata; each has one file in
    configs/ablations that sets it away from its default, and switching off a TransPoser-only part
    in baseline mode is refused."""
    import yaml

    switched = {}
    for path in (cli.CONFIG_DIR / "ablations").glob("*.yaml"):
        network = yaml.safe_load(path.read_text())["model"]["init_args"].get("network", {})
        switched.update({name: path.name for name in network})
    assert set(switched) == set(ABLATION_SWITCHES) == set(ablation_switches())
    defaults = TINY_TRANSPOSER
    for name in learned_optimisers.TRANSPOSER_ONLY_SWITCHES:
        assert getattr(defaults, name) is True
        with pytest.raises(ValueError, match=f"network.{name}=false applies to TransPoser only"):
            TransPoserModule(
                deepddf_checkpoint, network=replace(defaults, **{name: False}), mode="baseline_ma"
            )
    shared = set(ABLATION_SWITCHES) - set(learned_optimisers.TRANSPOSER_ONLY_SWITCHES)
    assert shared == {"use_nocs", "latent_gradient_step"}  # the baseline has both parts
    for name, value in (("use_nocs", False), ("latent_gradient_step", 0.1)):
        TransPoserModule(
            deepddf_checkpoint, network=replace(defaults, **{name: value}), mode="baseline_ma"
        )


def test_config_checkpoints_every_epoch_for_resuming(deepddf_checkpoint, tmp_path):
    """The tiny config's last.ckpt follows every training epoch, also when no validation ran
    (Lightning copies last.ckpt only when another checkpoint is written, so a monitored checkpoint
    alone would leave a stale last.ckpt behind an interrupted run)."""
    args = [
        "--config",
        "configs/transposer_tiny.yaml",
        f"--model.init_args.deepddf_checkpoint={deepddf_checkpoint}",
        f"--trainer.default_root_dir={tmp_path}",
        "--trainer.max_epochs=2",
        "--trainer.check_val_every_n_epoch=5",
        *SMALL_RUN,
    ]
    built = transposer_cli()(args=args, run=False)
    seen = []

    class LastCheckpointProbe(lightning.pytorch.Callback):
        def on_train_epoch_start(self, trainer, module):
            if trainer.current_epoch == 1:
                seen.append(
                    torch.load(tmp_path / "checkpoints" / "last.ckpt", weights_only=False)["epoch"]
                )

    built.trainer.callbacks.append(LastCheckpointProbe())
    built.trainer.fit(built.model, datamodule=built.datamodule)
    assert seen == [0]  # written at the end of epoch 0, before any validation
    assert torch.load(tmp_path / "checkpoints" / "last.ckpt", weights_only=False)["epoch"] == 1


def test_predict_writes_every_trajectorys_estimates(deepddf_checkpoint, tmp_path):
    """``predict`` through the CLI with the tiny config's writer; an untrained network returns the
    identity update, so every iteration's estimate is the fixed initial one, checked with scipy's
    quaternions."""
    from scipy.spatial.transform import Rotation

    args = [
        "predict",
        "--config",
        "configs/transposer_tiny.yaml",
        f"--trainer.default_root_dir={tmp_path}",
        f"--model.init_args.deepddf_checkpoint={deepddf_checkpoint}",
        *SMALL_RUN,
    ]
    cli.main(args)
    lines = (tmp_path / "predictions" / "estimates_rank0.jsonl").read_text().splitlines()
    records = [json.loads(line) for line in lines]
    built = transposer_cli()(args=args[1:], run=False)
    built.datamodule.setup("predict")
    dataset = built.datamodule.test_set
    assert len(records) == len(dataset) > 0
    for index, record in enumerate(records):  # the predict loader keeps the dataset's order
        item = dataset[index]
        assert (record["key"], record["instance"], record["trajectory"]) == (
            item["key"],
            int(item["instance"]),
            int(item["trajectory"]),
        )
        assert len(record["per_iteration"]) == 3  # the initial estimate + 2 iterations
        first = record["per_iteration"][0]
        assert all(step == first for step in record["per_iteration"])
        assert len(record["latent"]) == built.model.latent_table.shape[1]
        batch = {k: (v[None] if isinstance(v, torch.Tensor) else [v]) for k, v in item.items()}
        initial = built.model.initial_estimate(batch, fixed=True)
        w, x, y, z = first["quaternion"]
        rotation = torch.tensor(Rotation.from_quat([x, y, z, w]).as_matrix(), dtype=torch.float32)
        torch.testing.assert_close(rotation, initial.rotation()[0], atol=1e-5, rtol=0)
        torch.testing.assert_close(torch.tensor(first["translation"]), initial.p[0])
        torch.testing.assert_close(torch.tensor(first["scale"]), initial.s[0])
        assert record["start"] == 0 and 0 < record["score"] <= 1


def test_predict_with_multi_start_keeps_the_best_scored_start(deepddf_checkpoint, tmp_path):
    """``--model.init_args.multi_start.starts=3`` through the CLI: with identity updates every start
    stays where it began, so each record is the start whose own score (recomputed here) is the
    lowest of the three."""
    from scipy.spatial.transform import Rotation

    args = [
        "predict",
        "--config",
        "configs/transposer_tiny.yaml",
        f"--trainer.default_root_dir={tmp_path}",
        f"--model.init_args.deepddf_checkpoint={deepddf_checkpoint}",
        *SMALL_RUN,
        "--model.init_args.multi_start.starts=3",
        "--model.init_args.multi_start.scored_after=1",
        "--model.init_args.multi_start.kept=2",
    ]
    cli.main(args)
    records = [
        json.loads(line)
        for line in (tmp_path / "predictions" / "estimates_rank0.jsonl").read_text().splitlines()
    ]
    built = transposer_cli()(args=args[1:], run=False)
    assert built.model.multi_start.starts == 3 and built.model.multi_start.kept == 2
    built.datamodule.setup("predict")
    model = built.model
    for index, record in enumerate(records):
        item = built.datamodule.test_set[index]
        batch = {k: (v[None] if isinstance(v, torch.Tensor) else [v]) for k, v in item.items()}
        starts = model.initial_estimate(batch, fixed=True, starts=3)
        views = repeat_views(model.views(batch), 3)
        with torch.inference_mode():
            scores = estimate_score(
                model.deepddf, starts, views, active_views(views, 1, model.hparams.views_every)
            )
        assert record["start"] == int(scores.argmin())
        assert record["score"] == pytest.approx(float(scores.min()), rel=1e-4)
        w, x, y, z = record["per_iteration"][-1]["quaternion"]
        rotation = torch.tensor(Rotation.from_quat([x, y, z, w]).as_matrix(), dtype=torch.float32)
        torch.testing.assert_close(rotation, starts.rotation()[record["start"]], atol=1e-5, rtol=0)


def test_the_pose_refinement_follows_the_last_iteration_in_test_and_predict(
    deepddf_checkpoint, tmp_path
):
    """``--model.init_args.refinement.steps=3``: the refined estimate is one more entry after the
    last iteration's (the untrained network's identity updates keep the initial one until then),
    with its own score; the test's per-iteration errors get the same extra entry and record the
    setting."""
    from scipy.spatial.transform import Rotation

    from estimation.pose_refinement import PoseRefinement, refine_pose

    common = [
        "--config",
        "configs/transposer_tiny.yaml",
        f"--trainer.default_root_dir={tmp_path}",
        f"--model.init_args.deepddf_checkpoint={deepddf_checkpoint}",
        *SMALL_RUN,
        "--model.init_args.refinement.steps=3",
        "--model.init_args.refinement.rays_per_view=64",
    ]
    cli.main(["predict", *common])
    records = [
        json.loads(line)
        for line in (tmp_path / "predictions" / "estimates_rank0.jsonl").read_text().splitlines()
    ]
    built = transposer_cli()(args=common, run=False)
    assert built.model.refinement == PoseRefinement(steps=3, rays_per_view=64)
    built.datamodule.setup("predict")
    model = built.model
    for index, record in enumerate(records):
        item = built.datamodule.test_set[index]
        batch = {k: (v[None] if isinstance(v, torch.Tensor) else [v]) for k, v in item.items()}
        # the initial estimate, 2 iterations, the refined estimate
        assert len(record["per_iteration"]) == 4
        assert (
            record["per_iteration"][2] == record["per_iteration"][0] != record["per_iteration"][3]
        )
        views = model.views(batch)
        with torch.inference_mode():
            refined = refine_pose(
                model.deepddf, views, model.initial_estimate(batch, fixed=True), model.refinement
            )
            score = estimate_score(
                model.deepddf, refined, views, active_views(views, 1, model.hparams.views_every)
            )
        w, x, y, z = record["per_iteration"][-1]["quaternion"]
        rotation = torch.tensor(Rotation.from_quat([x, y, z, w]).as_matrix(), dtype=torch.float32)
        torch.testing.assert_close(rotation, refined.rotation()[0], atol=1e-5, rtol=0)
        torch.testing.assert_close(
            torch.tensor(record["per_iteration"][-1]["translation"]), refined.p[0]
        )
        assert record["score"] == pytest.approx(float(score), rel=1e-4)
    cli.main(["test", *common])
    report = json.loads((tmp_path / "summary" / "test_errors.json").read_text())
    assert report["start"]["refinement"]["steps"] == 3
    assert all(len(values) == 4 for values in report["per_iteration"].values())
    assert all(len(values) == 4 for values in report["success_per_iteration"].values())


def test_a_deepddf_of_other_instances_is_refused_with_both_counts(
    deepddf_checkpoint, tmp_path, fast
):
    module = TransPoserModule(deepddf_checkpoint, **fast)
    other = TrajectoryDataModule(
        num_procedural=30, image_size=32, views_per_trajectory=3, batch_size=2
    )
    with pytest.raises(
        ValueError,
        match=rf"holds {len(module.latent_table)} latents.*has {other.num_latents} DeepDDF",
    ):
        trainer(tmp_path, 1).fit(module, other)


def test_a_checkpoint_tests_and_predicts_without_its_deepddf_file(
    deepddf_checkpoint, tmp_path, small_data, fast
):
    """The frozen DeepDDF and its latents travel in the TransPoser checkpoint: once fit has started,
    the DeepDDF run folder may go (the config still names the missing file)."""
    import shutil

    copy = tmp_path / "deepddf_run" / "last.ckpt"
    copy.parent.mkdir()
    shutil.copy(deepddf_checkpoint, copy)
    original = TransPoserModule(copy, **fast)
    run = tmp_path / "run"
    args = [
        "--config",
        "configs/transposer_tiny.yaml",
        f"--model.init_args.deepddf_checkpoint={copy}",
        f"--trainer.default_root_dir={run}",
        "--trainer.max_epochs=1",
        "--trainer.limit_val_batches=0",
        *SMALL_RUN,
    ]
    cli.main(["fit", *args])
    shutil.rmtree(copy.parent)
    last = run / "checkpoints" / "last.ckpt"
    loaded = TransPoserModule.load_from_checkpoint(last)
    for name, value in original.deepddf.state_dict().items():
        torch.testing.assert_close(loaded.deepddf.state_dict()[name], value)
    torch.testing.assert_close(loaded.latent_table, original.latent_table)
    estimator = loaded.online_estimator()  # the online API from the checkpoint alone
    data = small_data()
    data.setup("test")
    item = data.test_set[0]
    for k in range(2):
        result = estimator.add_frame(
            item["depth"][k], item["mask"][k], item["intrinsics"][k], item["cam_to_world"][k]
        )
    assert (result.frames, result.iterations) == (2, 2 * loaded.hparams.views_every)
    assert result.latent.shape == (TINY_DEEPDDF.latent_dim,) and bool(
        torch.isfinite(result.translation).all()
    )
    cli.main(["test", *args, f"--ckpt_path={last}"])
    assert json.loads((run / "summary" / "test_errors.json").read_text())["per_iteration"]["T"]
    cli.main(["predict", *args, f"--ckpt_path={last}"])
    assert (run / "predictions" / "estimates_rank0.jsonl").read_text().strip()
    with pytest.raises(
        FileNotFoundError, match="deepddf_checkpoint .*no such file"
    ):  # a new fit needs it
        TransPoserModule(copy, **fast)
