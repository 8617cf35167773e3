"""A run folder holds one run: a new ``fit`` into a used ``trainer.default_root_dir`` is refused,
resumes only from its own checkpoints, starts over only when asked (``--overwrite true``), and
``test`` after ``fit`` writes beside it. Real CLI runs of the tiny DeepDDF config, shrunk to one
batch per epoch."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import cli

ROOT = Path(__file__).resolve().parents[1]
TINY = [
    "--config",
    "configs/deepddf_tiny.yaml",
    "--trainer.logger=false",
    "--trainer.enable_progress_bar=false",
    "--trainer.enable_model_summary=false",
    "--trainer.limit_train_batches=1",
    "--trainer.limit_val_batches=1",
    "--trainer.check_val_every_n_epoch=1",
    "--data.init_args.num_procedural=24",
    "--data.init_args.image_size=24",
    "--data.init_args.test_image_size=24",
    "--data.init_args.views_per_instance=6",
    "--data.init_args.val_views_per_instance=1",
    "--data.init_args.batch_size=4",
    "--model.init_args.rays_per_view=64",
    "--model.init_args.normal_rays_per_view=16",
    "--model.init_args.inference_steps=2",
    "--model.init_args.fusion_views_size=16",
    "--model.init_args.chamfer_points=300",
]


def fit(root: Path, epochs: int, *extra: str) -> None:
    cli.main(
        [
            "fit",
            *TINY,
            f"--trainer.default_root_dir={root}",
            f"--trainer.max_epochs={epochs}",
            *extra,
        ]
    )


def history(root: Path) -> list[dict]:
    return [
        json.loads(line)
        for line in (root / "summary" / "val_history.jsonl").read_text().splitlines()
    ]


def snapshot(root: Path) -> dict[str, bytes]:
    return {
        str(path.relative_to(root)): path.read_bytes()
        for path in sorted(root.rglob("*"))
        if path.is_file()
    }


def epoch_of(checkpoint: Path) -> int:
    return torch.load(checkpoint, map_location="cpu", weights_only=False)["epoch"]


def test_a_new_fit_into_a_used_folder_is_refused_and_changes_nothing(tmp_path):
    run, other = tmp_path / "run", tmp_path / "other"
    fit(run, 1)
    before = snapshot(run)
    with pytest.raises(cli.RunFolderInUse) as refused:
        fit(run, 1)
    message = str(refused.value)
    assert (
        f"--ckpt_path {run / 'checkpoints' / 'last.ckpt'}" in message
        and "--overwrite true" in message
    )
    fit(other, 1)
    with pytest.raises(
        cli.RunFolderInUse, match="is not one of its checkpoints"
    ):  # another run's checkpoint
        fit(run, 2, f"--ckpt_path={other / 'checkpoints' / 'last.ckpt'}")
    assert snapshot(run) == before  # no last-v1.ckpt, the same config.yaml and history


def test_ckpt_path_last_without_a_last_checkpoint_is_refused_in_a_used_folder(tmp_path):
    """A run killed between validation and its epoch-end checkpoint: ``--ckpt_path last`` found no
    last.ckpt and Lightning started a fresh run there (best-epoch=0-v1.ckpt beside the old one,
    config.yaml overwritten)."""
    run = tmp_path / "run"
    fit(run, 1)
    (run / "checkpoints" / "last.ckpt").unlink()
    before = snapshot(run)
    with pytest.raises(
        cli.RunFolderInUse, match="--ckpt_path last finds no last.ckpt there"
    ) as refused:
        fit(run, 2, "--ckpt_path=last")
    # the newest checkpoint left to resume
    assert "--ckpt_path " + str(run / "checkpoints") in str(refused.value)
    assert snapshot(run) == before
    # an empty folder: nothing to mix, Lightning starts afresh
    fit(tmp_path / "fresh", 1, "--ckpt_path=last")


def test_the_command_line_prints_the_refusal_without_a_traceback(tmp_path):
    (tmp_path / "checkpoints").mkdir()
    (tmp_path / "checkpoints" / "last.ckpt").write_bytes(b"an earlier run's checkpoint")
    result = subprocess.run(
        [sys.executable, "cli.py", "fit", *TINY, f"--trainer.default_root_dir={tmp_path}"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 1
    assert (
        f"error: {tmp_path} already holds a run" in result.stderr
        and "Traceback" not in result.stderr
    )
    assert f"--ckpt_path {tmp_path / 'checkpoints' / 'last.ckpt'}" in result.stderr
    assert (tmp_path / "checkpoints" / "last.ckpt").read_bytes() == b"an earlier run's checkpoint"


def test_overwrite_starts_over_so_last_ckpt_and_history_are_the_new_runs(tmp_path):
    fit(tmp_path, 2)
    (tmp_path / "predictions").mkdir()
    (tmp_path / "predictions" / "estimates_rank0.jsonl").write_text("{}\n")
    fit(tmp_path, 1, "--overwrite=true")
    # nothing of the 2-epoch run, no last-v1
    assert sorted(path.name for path in (tmp_path / "checkpoints").iterdir()) == [
        "best-epoch=0.ckpt",
        "epoch=0-step=1.ckpt",
        "last.ckpt",
    ]
    assert epoch_of(tmp_path / "checkpoints" / "last.ckpt") == 0
    assert [record["epoch"] for record in history(tmp_path)] == [0]
    assert not (tmp_path / "predictions").exists()
    config = (tmp_path / "config.yaml").read_text()
    # re-running it deletes nothing
    assert "max_epochs: 1" in config and "overwrite: false" in config


def test_resume_continues_its_own_history_and_drops_records_past_its_checkpoint(tmp_path):
    fit(tmp_path, 2)
    last = tmp_path / "checkpoints" / "last.ckpt"
    with pytest.raises(cli.RunFolderInUse, match="would delete the checkpoint"):
        fit(tmp_path, 3, f"--ckpt_path={last}", "--overwrite=true")
    assert last.is_file()
    # a validation whose epoch-end checkpoint was never written (the run was killed in between)
    with (tmp_path / "summary" / "val_history.jsonl").open("a") as stream:
        stream.write(json.dumps({"epoch": 2, "step": 3, "stale": True}) + "\n")
    fit(tmp_path, 3, f"--ckpt_path={last}")
    records = history(tmp_path)
    assert [(record["epoch"], record["step"]) for record in records] == [(0, 1), (1, 2), (2, 3)]
    assert not any("stale" in record for record in records)
    assert epoch_of(last) == 2 and not (tmp_path / "checkpoints" / "last-v1.ckpt").exists()


def test_test_after_fit_writes_beside_it_and_keeps_the_fits_config(tmp_path):
    fit(tmp_path, 1)
    config = (tmp_path / "config.yaml").read_bytes()
    cli.main(
        [
            "test",
            *TINY,
            f"--trainer.default_root_dir={tmp_path}",
            f"--ckpt_path={tmp_path / 'checkpoints' / 'last.ckpt'}",
        ]
    )
    assert json.loads((tmp_path / "summary" / "test_chamfer.json").read_text())["per_instance"]
    assert (tmp_path / "config.yaml").read_bytes() == config
    assert "ckpt_path" in (tmp_path / "config_test.yaml").read_text()
    with pytest.raises(cli.UsageError, match="--overwrite applies to fit only"):
        cli.main(["test", *TINY, f"--trainer.default_root_dir={tmp_path}", "--overwrite=true"])


def test_demo_and_sweep_refuse_used_folders_before_running_anything(tmp_path):
    (tmp_path / "demo" / "transposer_tiny").mkdir(parents=True)
    (tmp_path / "demo" / "transposer_tiny" / "config.yaml").write_text("an earlier run\n")
    with pytest.raises(
        cli.RunFolderInUse, match=r"transposer_tiny already holds a run: pass --overwrite true"
    ):
        cli.demo(out=tmp_path / "demo", instances=1, size=32)
    assert (
        not (tmp_path / "demo" / "contact_sheet.png").exists()
        and not (tmp_path / "demo" / "deepddf_tiny").exists()
    )
    (tmp_path / "sweep" / "no_decoder" / "seed0" / "checkpoints").mkdir(parents=True)
    (tmp_path / "sweep" / "no_decoder" / "seed0" / "checkpoints" / "last.ckpt").write_bytes(b"")
    with pytest.raises(cli.RunFolderInUse, match="seed0 already holds a run"):
        cli.ablation_sweep(out=tmp_path / "sweep", variants=("transposer", "no_decoder"), epochs=1)
    assert not (tmp_path / "sweep" / "transposer").exists()  # refused before the first variant ran


def test_a_resumed_fit_repeats_the_uninterrupted_one(tmp_path):
    """Resumed from the epoch-end last.ckpt, epochs 1 and 2 validate to the uninterrupted run's
    numbers: the random states travel in the checkpoint (they did not: 0.3617 resumed against 0.3900
    at epoch 1)."""
    whole, broken = tmp_path / "whole", tmp_path / "broken"
    fit(whole, 3, "--trainer.limit_train_batches=2")
    fit(broken, 1, "--trainer.limit_train_batches=2")
    fit(
        broken,
        3,
        "--trainer.limit_train_batches=2",
        f"--ckpt_path={broken / 'checkpoints' / 'last.ckpt'}",
    )
    uninterrupted, resumed = history(whole), history(broken)
    assert [r["epoch"] for r in resumed] == [r["epoch"] for r in uninterrupted] == [0, 1, 2]
    for a, b in zip(uninterrupted, resumed, strict=True):
        assert a == b
