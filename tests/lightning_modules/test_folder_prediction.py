"""predict_folder on a folder written from a rendered trajectory: its files against the online API run directly."""

import json
import shutil

import numpy as np
import pytest
import torch
import trimesh
from PIL import Image

import cli
from estimation.depth_folder import write_depth_folder
from estimation.shape_inference import fuse_point_cloud
from estimation.shape_meshing import shape_mesh
from geometry.transforms import sim3_matrix
from lightning_modules.folder_prediction import overlay_size
from lightning_modules.transposer_module import TransPoserModule
from tests.lightning_modules.test_transposer_module import SMALL_RUN

FUSION_SIZE = 16


@pytest.fixture(scope="module")
def checkpoint(deepddf_checkpoint, tmp_path_factory):
    """A tiny TransPoser checkpoint from one short CLI fit."""
    run = tmp_path_factory.mktemp("transposer")
    cli.main(["fit", "--config", "configs/transposer_tiny.yaml",
              f"--model.init_args.deepddf_checkpoint={deepddf_checkpoint}", f"--trainer.default_root_dir={run}",
              "--trainer.max_epochs=1", "--trainer.limit_val_batches=0", *SMALL_RUN])
    return run / "checkpoints" / "last.ckpt"


def test_predict_folder_writes_the_online_estimates_the_cloud_and_overlays(checkpoint, small_data, tmp_path):
    data = small_data()
    data.setup("test")
    item = data.test_set[0]
    views = item["depth"].shape[0]
    depth_mm = torch.round(item["depth"] * 1000).to(torch.int32).float() / 1000  # what the folder holds
    frames = [(depth_mm[k], item["mask"][k], item["intrinsics"][k], item["cam_to_world"][k]) for k in range(views)]
    folder = write_depth_folder(tmp_path / "frames", [(item["depth"][k], *frame[1:]) for k, frame in enumerate(frames)])
    out = tmp_path / "out"
    (out / "overlays").mkdir(parents=True)
    (out / "overlays" / "frame_of_an_earlier_run.png").write_bytes(b"stale")
    cli.main(["predict_folder", "--checkpoint", str(checkpoint), "--folder", str(folder), "--out", str(out),
              "--fusion_size", str(FUSION_SIZE)])

    estimator = TransPoserModule.load_from_checkpoint(checkpoint, map_location="cpu").online_estimator()
    report = json.loads((out / "estimates.json").read_text())
    assert report["iterations_per_frame"] == estimator.iterations_per_frame
    assert "metres" in report["conventions"]["translation"] and "x_world" in report["conventions"]["pose"]
    records = report["estimates"]
    assert [r["frame"] for r in records] == [f"{k:06d}" for k in range(views)]
    for k, (frame, record) in enumerate(zip(frames, records, strict=True)):
        expected = estimator.add_frame(*frame)
        assert (record["frames"], record["iterations"]) == (k + 1, expected.iterations)
        for field in ("translation", "rotation", "scale", "latent", "silhouette_mismatch"):
            torch.testing.assert_close(torch.tensor(record[field]), getattr(expected, field), rtol=1e-5, atol=1e-6)

    rotation, scale, translation = expected.rotation, expected.scale, expected.translation
    cloud = fuse_point_cloud(estimator.deepddf, expected.latent[None], FUSION_SIZE)[0]
    world = (rotation @ (scale * cloud).T).T + translation  # x_world = R (s ⊙ x_obj) + p
    points = torch.from_numpy(np.asarray(trimesh.load(out / "shape.ply").vertices, dtype=np.float32))
    assert len(points) > 0
    torch.testing.assert_close(points, world, rtol=1e-5, atol=1e-5)
    mesh = trimesh.load(out / "shape_mesh.ply", force="mesh")  # the same shape carved into a mesh, world frame
    expected_mesh = shape_mesh(estimator.deepddf, expected.latent, FUSION_SIZE)
    expected_mesh.apply_transform(sim3_matrix(rotation, scale, translation).double().numpy())
    assert len(mesh.faces) == len(expected_mesh.faces)  # may be 0: a barely trained DeepDDF's views need not agree
    np.testing.assert_allclose(np.sort(mesh.vertices, axis=0), np.sort(expected_mesh.vertices, axis=0), atol=1e-5)
    assert len(mesh.faces) == 0 or mesh.is_watertight

    overlays = sorted((out / "overlays").iterdir())
    assert [p.name for p in overlays] == [f"{k:06d}.png" for k in range(views)]
    height, width = item["depth"].shape[1:]
    for path in overlays:  # the earlier run's overlay is gone
        with Image.open(path) as image:
            assert image.size[::-1] == overlay_size(height, width)
            assert np.asarray(image.convert("L")).std() > 10  # not blank
    assert not list(out.rglob("*.tmp"))

    shutil.rmtree(folder / "pose")  # a broken folder is refused before anything is written
    with pytest.raises(FileNotFoundError, match="pose"):
        cli.main(["predict_folder", "--checkpoint", str(checkpoint), "--folder", str(folder),
                  "--out", str(tmp_path / "other")])
    assert not (tmp_path / "other").exists()


@pytest.mark.parametrize("argument, value, message", [("--iterations_per_frame", "0", "at least 1, got 0"),
                                                      ("--fusion_size", "0", "at least 2")])
def test_predict_folder_refuses_bad_settings_before_reading_or_writing(argument, value, message, tmp_path):
    """--iterations_per_frame 0 was replaced by 2 silently; --fusion_size 0 failed after the estimates were written."""
    with pytest.raises(ValueError, match=message):
        cli.main(["predict_folder", "--checkpoint", str(tmp_path / "none.ckpt"), "--folder", str(tmp_path / "none"),
                  "--out", str(tmp_path / "out"), argument, value])
    assert not (tmp_path / "out").exists()


def test_online_estimator_keeps_an_explicit_iteration_count(checkpoint):
    module = TransPoserModule.load_from_checkpoint(checkpoint, map_location="cpu")
    assert module.online_estimator(3).iterations_per_frame == 3
    assert module.online_estimator().iterations_per_frame == module.hparams.views_every
    with pytest.raises(ValueError, match="iterations_per_frame must be at least 1, got 0"):
        module.online_estimator(0)


def test_a_frame_with_an_empty_mask_is_refused_naming_its_file_before_anything_is_written(checkpoint, small_data,
                                                                                         tmp_path):
    """Frame 1's empty mask ended in mask_box's error, naming no file, after frame 0's overlay was written."""
    data = small_data()
    data.setup("test")
    item = data.test_set[0]
    frames = [(item["depth"][k], item["mask"][k] & (k != 1), item["intrinsics"][k], item["cam_to_world"][k])
              for k in range(item["depth"].shape[0])]
    folder = write_depth_folder(tmp_path / "frames", frames)
    with pytest.raises(ValueError, match=r"depth/000001\.png', view 0, field 'mask': is empty"):
        cli.main(["predict_folder", "--checkpoint", str(checkpoint), "--folder", str(folder), "--out",
                  str(tmp_path / "out"), "--fusion_size", str(FUSION_SIZE)])
    assert not (tmp_path / "out").exists()
