"""Shipped weights: an exported checkpoint keeps what loading and testing need and nothing to resume
from; a weights folder is checked file by file against its SHA256SUMS, and a missing or changed file
is named."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import cli
from app.shipped_weights import (
    CHECKSUMS,
    KEPT,
    WeightsError,
    export_weights,
    main,
    sha256,
    verify_weights,
    write_checksums,
)
from lightning_modules.deepddf_module import DeepDDFModule

ROOT = Path(__file__).resolve().parents[2]
TINY = [
    "--config",
    "configs/deepddf_tiny.yaml",
    "--trainer.logger=false",
    "--trainer.enable_progress_bar=false",
    "--trainer.enable_model_summary=false",
    "--trainer.limit_train_batches=1",
    "--trainer.limit_val_batches=0",
    "--data.init_args.num_procedural=24",
    "--data.init_args.image_size=24",
    "--data.init_args.test_image_size=24",
    "--data.init_args.views_per_instance=6",
    "--data.init_args.batch_size=4",
    "--model.init_args.rays_per_view=64",
    "--model.init_args.normal_rays_per_view=16",
    "--model.init_args.inference_steps=2",
    "--model.init_args.fusion_views_size=16",
    "--model.init_args.chamfer_points=300",
]


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    """A DeepDDF checkpoint of a one-batch fit through the CLI, with its optimiser state and
    loops."""
    root = tmp_path_factory.mktemp("fit")
    cli.main(["fit", *TINY, f"--trainer.default_root_dir={root}", "--trainer.max_epochs=1"])
    return root / "checkpoints" / "last.ckpt"


def test_an_export_drops_the_training_state_and_still_loads_and_tests(fitted, tmp_path):
    full = torch.load(fitted, map_location="cpu", weights_only=False)
    assert {"optimizer_states", "loops", "callbacks"} <= set(full)
    exported = export_weights(fitted, tmp_path / "weights" / "deepddf.ckpt")
    # as LightningCLI reads --ckpt_path
    reduced = torch.load(exported, map_location="cpu", weights_only=True)
    assert set(reduced) == {key for key in KEPT if key in full}
    assert not {"optimizer_states", "lr_schedulers", "loops", "callbacks"} & set(reduced)
    assert {
        "state_dict",
        "hyper_parameters",
        "datamodule_hyper_parameters",
        "initial_latents",
    } <= set(reduced)
    # Adam's two moments per weight are gone
    assert exported.stat().st_size < 0.5 * fitted.stat().st_size
    assert not list(exported.parent.glob("*.tmp"))
    loaded = DeepDDFModule.load_from_checkpoint(exported, map_location="cpu")
    for name, value in full["state_dict"].items():
        torch.testing.assert_close(loaded.state_dict()[name], value)
    torch.testing.assert_close(loaded.initial_latents, full["initial_latents"])
    results = {}
    for name, checkpoint in (("full", fitted), ("exported", exported)):
        run = tmp_path / name
        cli.main(["test", *TINY, f"--trainer.default_root_dir={run}", f"--ckpt_path={checkpoint}"])
        results[name] = json.loads((run / "summary" / "test_chamfer.json").read_text())[
            "per_instance"
        ]
    assert results["exported"] == results["full"]


def test_an_export_of_a_file_without_hyper_parameters_is_refused(tmp_path):
    torch.save({"state_dict": {}}, tmp_path / "bare.ckpt")
    with pytest.raises(
        ValueError, match=r"bare\.ckpt: not a Lightning checkpoint .*hyper_parameters"
    ):
        export_weights(tmp_path / "bare.ckpt", tmp_path / "out.ckpt")
    assert not (tmp_path / "out.ckpt").exists()


def weights_folder(folder: Path) -> Path:
    folder.mkdir()
    (folder / "a.ckpt").write_bytes(b"first model")
    (folder / "b.ckpt").write_bytes(b"second model")
    (folder / "notes.txt").write_text("not listed")
    return folder


def test_checksums_list_every_checkpoint_in_sha256sum_format(tmp_path):
    folder = weights_folder(tmp_path / "w")
    path = write_checksums(folder)
    assert path == folder / CHECKSUMS
    assert verify_weights(folder) == {
        "a.ckpt": sha256(folder / "a.ckpt"),
        "b.ckpt": sha256(folder / "b.ckpt"),
    }
    assert sha256(folder / "a.ckpt") != sha256(folder / "b.ckpt")
    if shutil.which("sha256sum"):
        checked = subprocess.run(
            ["sha256sum", "-c", CHECKSUMS], cwd=folder, capture_output=True, text=True
        )
        assert checked.returncode == 0 and "a.ckpt: OK" in checked.stdout


def test_a_changed_file_is_named_with_both_hashes(tmp_path):
    folder = weights_folder(tmp_path / "w")
    write_checksums(folder)
    listed = sha256(folder / "b.ckpt")
    (folder / "b.ckpt").write_bytes(b"second model, retrained")
    with pytest.raises(WeightsError) as error:
        verify_weights(folder)
    message = str(error.value)
    assert (
        str(folder / "b.ckpt") in message
        and listed in message
        and sha256(folder / "b.ckpt") in message
    )


def test_a_missing_file_or_checksum_list_is_named(tmp_path):
    folder = weights_folder(tmp_path / "w")
    write_checksums(folder)
    (folder / "a.ckpt").unlink()
    with pytest.raises(
        WeightsError, match=rf"{folder / 'a.ckpt'}: listed in .*{CHECKSUMS} but missing"
    ):
        verify_weights(folder)
    (folder / CHECKSUMS).unlink()
    with pytest.raises(WeightsError, match=rf"{folder / CHECKSUMS}: no such file"):
        verify_weights(folder)
    (folder / CHECKSUMS).write_text("not a checksum line\n")
    with pytest.raises(WeightsError, match=rf"{CHECKSUMS}:1: expected"):
        verify_weights(folder)


def test_the_command_line_exports_lists_and_verifies(fitted, tmp_path, capsys):
    folder = tmp_path / "w"
    main(["export", str(fitted), str(folder / "deepddf.ckpt")])
    main(["checksums", str(folder)])
    main(["verify", str(folder)])
    assert f"deepddf.ckpt: OK ({sha256(folder / 'deepddf.ckpt')})" in capsys.readouterr().out
    (folder / "deepddf.ckpt").write_bytes(b"truncated")
    failed = subprocess.run(
        [sys.executable, "-m", "app.shipped_weights", "verify", str(folder)],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert failed.returncode != 0 and failed.stderr.startswith(
        f"error: {folder / 'deepddf.ckpt'}: sha256"
    )


def test_a_tampered_listed_checkpoint_is_refused_by_predict_folder(tmp_path):
    """predict_folder ran a changed shipped file silently (only the demo checked the checksums)."""
    import shutil

    import cli
    from app.shipped_weights import WeightsError, verify_if_listed

    shipped = Path(__file__).resolve().parents[2] / "weights" / "tiny"
    verify_if_listed(shipped / "transposer_tiny.ckpt")  # the shipped file as listed
    # no SHA256SUMS beside it: a run's checkpoint, not checked
    verify_if_listed(tmp_path / "run.ckpt")
    folder = tmp_path / "weights"
    folder.mkdir()
    shutil.copy(shipped / "SHA256SUMS", folder)
    copy = folder / "transposer_tiny.ckpt"
    data = bytearray((shipped / "transposer_tiny.ckpt").read_bytes())
    data[len(data) // 2] ^= 1  # one bit changed
    copy.write_bytes(bytes(data))
    with pytest.raises(
        WeightsError,
        match=r"transposer_tiny.ckpt: sha256 [0-9a-f]+ differs from [0-9a-f]+ listed in",
    ):
        cli.main(
            [
                "predict_folder",
                "--checkpoint",
                str(copy),
                "--folder",
                str(tmp_path / "frames"),
                "--out",
                str(tmp_path / "out"),
            ]
        )
    assert not (tmp_path / "out").exists()
