"""predict_folder on a folder written from a rendered trajectory: its files against the online API
run directly; multi-start, the up vector and the initial size; a Scan2CAD fine-tuned checkpoint."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from PIL import Image

import cli
from app.folder_prediction import command_line, overlay_size
from estimation.depth_folder import write_depth_folder
from estimation.multi_start import MultiStart
from estimation.online import OnlineEstimator
from estimation.shape_inference import fuse_point_cloud
from estimation.shape_meshing import shape_mesh
from geometry.transforms import sim3_matrix
from lightning_modules.transposer_module import TransPoserModule
from networks.estimate import Estimate
from tests.fixtures.scan2cad_scene import write_scan2cad_fixture
from tests.lightning_modules.test_scan2cad_fine_tuning import data_arguments
from tests.lightning_modules.test_transposer_module import SMALL_RUN

FUSION_SIZE = 16
SHIPPED = "weights/tiny/transposer_tiny.ckpt"
"""The shipped tiny TransPoser: its trained DeepDDF draws chairs, so the yaw hypotheses' scores
differ (the fixtures' untrained DeepDDF draws a round blob that explains nothing: every score 1)."""


@pytest.fixture(scope="module")
def checkpoint(deepddf_checkpoint, tmp_path_factory):
    """A tiny TransPoser checkpoint from one short CLI fit."""
    run = tmp_path_factory.mktemp("transposer")
    cli.main(
        [
            "fit",
            "--config",
            "configs/transposer_tiny.yaml",
            f"--model.init_args.deepddf_checkpoint={deepddf_checkpoint}",
            f"--trainer.default_root_dir={run}",
            "--trainer.max_epochs=1",
            "--trainer.limit_val_batches=0",
            *SMALL_RUN,
        ]
    )
    return run / "checkpoints" / "last.ckpt"


@pytest.fixture(scope="module")
def untrained(untrained_transposer):
    """A TransPoser checkpoint of untrained weights: its update is the identity, so every estimate
    is the start."""
    return untrained_transposer


@pytest.fixture(scope="module")
def frames_folder(small_data, tmp_path_factory):
    """A test trajectory as a depth folder, and its frames as predict_folder reads them back (depth
    in mm); trajectory 1, whose best-scored yaw hypothesis is not the first."""
    data = small_data()
    data.setup("test")
    item = data.test_set[1]
    views = item["depth"].shape[0]
    depth_mm = torch.round(item["depth"] * 1000).to(torch.int32).float() / 1000
    frames = [
        (depth_mm[k], item["mask"][k], item["intrinsics"][k], item["cam_to_world"][k])
        for k in range(views)
    ]
    folder = write_depth_folder(
        tmp_path_factory.mktemp("frames") / "frames",
        [(item["depth"][k], *frame[1:]) for k, frame in enumerate(frames)],
    )
    return folder, frames


def run_predict_folder(checkpoint, folder, out, *options) -> dict:
    cli.main(
        [
            "predict_folder",
            "--checkpoint",
            str(checkpoint),
            "--folder",
            str(folder),
            "--out",
            str(out),
            "--fusion_size",
            str(FUSION_SIZE),
            *options,
        ]
    )
    return json.loads((out / "estimates.json").read_text())


def test_predict_folder_writes_the_online_estimates_the_cloud_and_overlays(
    checkpoint, small_data, tmp_path
):
    data = small_data()
    data.setup("test")
    item = data.test_set[0]
    views = item["depth"].shape[0]
    # what the folder holds
    depth_mm = torch.round(item["depth"] * 1000).to(torch.int32).float() / 1000
    frames = [
        (depth_mm[k], item["mask"][k], item["intrinsics"][k], item["cam_to_world"][k])
        for k in range(views)
    ]
    folder = write_depth_folder(
        tmp_path / "frames", [(item["depth"][k], *frame[1:]) for k, frame in enumerate(frames)]
    )
    out = tmp_path / "out"
    (out / "overlays").mkdir(parents=True)
    (out / "overlays" / "frame_of_an_earlier_run.png").write_bytes(b"stale")
    cli.main(
        [
            "predict_folder",
            "--checkpoint",
            str(checkpoint),
            "--folder",
            str(folder),
            "--out",
            str(out),
            "--fusion_size",
            str(FUSION_SIZE),
        ]
    )

    estimator = TransPoserModule.load_from_checkpoint(
        checkpoint, map_location="cpu"
    ).online_estimator()
    report = json.loads((out / "estimates.json").read_text())
    assert report["iterations_per_frame"] == estimator.iterations_per_frame
    assert (
        "metres" in report["conventions"]["translation"]
        and "x_world" in report["conventions"]["pose"]
    )
    score = report["conventions"]["score"]
    assert "lower is better" in score and "docs/confidence.md" in score
    assert report["multi_start"] == {
        "starts": 1,
        "scored_after": 2,
        "kept": 2,
        "depth_tolerance": 0.05,
        "keep_up": False,
    }
    assert (report["up"], report["initial_size"]) == (None, 1.0)
    records = report["estimates"]
    assert [r["frame"] for r in records] == [f"{k:06d}" for k in range(views)]
    for k, (frame, record) in enumerate(zip(frames, records, strict=True)):
        expected = estimator.add_frame(*frame)
        assert (record["frames"], record["iterations"], record["hypotheses"]) == (
            k + 1,
            expected.iterations,
            1,
        )
        assert 0 <= record["score"] <= 1 and record["score"] == pytest.approx(
            expected.score, rel=1e-5, abs=1e-6
        )
        for field in ("translation", "rotation", "scale", "latent", "silhouette_mismatch"):
            torch.testing.assert_close(
                torch.tensor(record[field]), getattr(expected, field), rtol=1e-5, atol=1e-6
            )

    rotation, scale, translation = expected.rotation, expected.scale, expected.translation
    cloud = fuse_point_cloud(estimator.deepddf, expected.latent[None], FUSION_SIZE)[0]
    world = (rotation @ (scale * cloud).T).T + translation  # x_world = R (s ⊙ x_obj) + p
    points = torch.from_numpy(
        np.asarray(trimesh.load(out / "shape.ply").vertices, dtype=np.float32)
    )
    assert len(points) > 0
    torch.testing.assert_close(points, world, rtol=1e-5, atol=1e-5)
    # the same shape carved into a mesh, world frame
    mesh = trimesh.load(out / "shape_mesh.ply", force="mesh")
    expected_mesh = shape_mesh(estimator.deepddf, expected.latent, FUSION_SIZE)
    expected_mesh.apply_transform(sim3_matrix(rotation, scale, translation).double().numpy())
    # may be 0: a barely trained DeepDDF's views need not agree
    assert len(mesh.faces) == len(expected_mesh.faces)
    np.testing.assert_allclose(
        np.sort(mesh.vertices, axis=0), np.sort(expected_mesh.vertices, axis=0), atol=1e-5
    )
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
        cli.main(
            [
                "predict_folder",
                "--checkpoint",
                str(checkpoint),
                "--folder",
                str(folder),
                "--out",
                str(tmp_path / "other"),
            ]
        )
    assert not (tmp_path / "other").exists()


def test_three_starts_write_the_best_scored_hypothesis_after_every_frame(frames_folder, tmp_path):
    """With --starts 3 each record is the best-scored of the hypotheses still running (each run
    alone by a single-start estimator from the same yaw: the reference); after --scored_after 4
    iterations only the --kept 1 best goes on."""
    folder, frames = frames_folder
    report = run_predict_folder(
        SHIPPED, folder, tmp_path / "out", "--starts", "3", "--scored_after", "4", "--kept", "1"
    )
    assert report["multi_start"] == {
        "starts": 3,
        "scored_after": 4,
        "kept": 1,
        "depth_tolerance": 0.05,
        "keep_up": False,
    }
    module = TransPoserModule.load_from_checkpoint(SHIPPED, map_location="cpu")
    assert module.hparams.views_every == 2  # two iterations per frame: pruned after frame 1
    depth, mask, intrinsics, world_from_camera = frames[0]
    depth, mask = OnlineEstimator.check_frame(depth, mask, intrinsics, world_from_camera, "frame 0")
    start = module.online_estimator(multi_start=MultiStart(3)).initial_estimate(
        depth, mask, intrinsics, world_from_camera
    )
    # the three yaws, in the folder's world frame
    rotation = world_from_camera[:3, :3] @ start.rotation()
    translation = start.p @ world_from_camera[:3, :3].T + world_from_camera[:3, 3]
    starts = Estimate.from_pose(rotation, start.s, translation, start.z)
    alone = [module.online_estimator() for _ in range(3)]
    running, scores = [0, 1, 2], []
    for k, (frame, record) in enumerate(zip(frames, report["estimates"], strict=True)):
        reports = {
            h: alone[h].add_frame(
                *frame, initial=starts.rows(torch.tensor([h])) if k == 0 else None
            )
            for h in running
        }
        scores.append({h: reports[h].score for h in running})
        best = min(running, key=lambda h: reports[h].score)
        # a batch of 3 and a batch of 1 round differently (~3e-5 after frame 1); once a rendered
        # silhouette pixel flips, the trained network amplifies that to ~7e-3 by frame 2, still far
        # below the hypotheses' spread
        assert record["score"] == pytest.approx(reports[best].score, rel=3e-2)
        torch.testing.assert_close(
            torch.tensor(record["rotation"]), reports[best].rotation, rtol=0, atol=2e-2
        )
        torch.testing.assert_close(
            torch.tensor(record["translation"]), reports[best].translation, rtol=0, atol=2e-2
        )
        if reports[best].iterations >= 4:
            running = [best]
        assert record["hypotheses"] == len(running)
    assert [r["hypotheses"] for r in report["estimates"]] == [3, 1, 1]
    # the yaws differ, so keeping another hypothesis fails the record checks above (which start wins
    # depends on the shipped weights; that a later row is picked when it scores best:
    # tests/estimation/test_multi_start.py)
    assert max(scores[0].values()) - min(scores[0].values()) > 1e-2


def test_up_and_initial_size_set_the_first_estimate(untrained, frames_folder, tmp_path):
    """The untrained network's update is the identity, so the first estimate is the start: its +Y
    along --up (default: the first camera's up, -y), its scale --initial_size per axis."""
    folder, frames = frames_folder
    default = run_predict_folder(untrained, folder, tmp_path / "default")
    up = torch.tensor([0.3, -0.2, 0.9])
    report = run_predict_folder(
        untrained, folder, tmp_path / "up", "--up", *map(str, up.tolist()), "--initial_size", "2"
    )
    assert report["up"] == pytest.approx(up.tolist()) and report["initial_size"] == 2.0
    first, first_default = report["estimates"][0], default["estimates"][0]
    torch.testing.assert_close(
        torch.tensor(first["rotation"])[:, 1], up / up.norm(), atol=1e-5, rtol=0
    )
    camera_up = -frames[0][3][:3, 1]
    torch.testing.assert_close(
        torch.tensor(first_default["rotation"])[:, 1], camera_up, atol=1e-5, rtol=0
    )
    # --up changed it
    assert float(torch.tensor(first_default["rotation"])[:, 1] @ up / up.norm()) < 0.99
    torch.testing.assert_close(
        torch.tensor(first["scale"]), 2 * torch.tensor(first_default["scale"])
    )
    torch.testing.assert_close(torch.tensor(first_default["scale"]), torch.ones(3))


def test_keep_up_keeps_every_estimate_of_the_trained_network_upright(frames_folder, tmp_path):
    folder, _ = frames_folder
    up = torch.tensor([0.3, -0.2, 0.9])
    report = run_predict_folder(
        SHIPPED,
        folder,
        tmp_path / "kept",
        "--up",
        *map(str, up.tolist()),
        "--keep_up",
        "true",
        "--starts",
        "2",
    )
    assert report["multi_start"]["keep_up"] is True
    for record in report["estimates"]:
        torch.testing.assert_close(
            torch.tensor(record["rotation"])[:, 1], up / up.norm(), atol=1e-5, rtol=0
        )


def test_the_refined_record_is_the_last_estimate_refined_over_every_frame(frames_folder, tmp_path):
    """--refine_steps 20: the ``refined`` record is the online estimator's last estimate after the
    refinement (the reference: one estimator fed the same frames, then
    :meth:`OnlineEstimator.refined`), with the same latent and another pose; the shape file is
    placed by it."""
    from app.folder_prediction import world_cloud
    from estimation.pose_refinement import PoseRefinement

    folder, frames = frames_folder
    out = tmp_path / "out"
    report = run_predict_folder(SHIPPED, folder, out, "--refine_steps", "20")
    assert report["refinement"]["steps"] == 20
    last, refined = report["estimates"][-1], report["refined"]
    assert refined["latent"] == last["latent"] and refined["frames"] == last["frames"] == len(
        frames
    )
    assert refined["rotation"] != last["rotation"] and 0 <= refined["score"] <= 1
    module = TransPoserModule.load_from_checkpoint(SHIPPED, map_location="cpu")
    estimator = module.online_estimator()
    for frame in frames:
        estimator.add_frame(*frame)
    reference = estimator.refined(PoseRefinement(steps=20))
    torch.testing.assert_close(
        torch.tensor(refined["rotation"]), reference.rotation, rtol=0, atol=1e-4
    )
    torch.testing.assert_close(
        torch.tensor(refined["translation"]), reference.translation, rtol=0, atol=1e-4
    )
    cloud = torch.from_numpy(np.asarray(trimesh.load(out / "shape.ply").vertices, dtype=np.float32))
    torch.testing.assert_close(
        cloud.mean(0),
        world_cloud(module.deepddf, reference, FUSION_SIZE).mean(0),
        rtol=0,
        atol=1e-3,
    )
    assert (
        report["refined"] is not None
        and run_predict_folder(SHIPPED, folder, tmp_path / "plain")["refined"] is None
    )


@pytest.mark.parametrize(
    "options, message",
    [
        (["--iterations_per_frame", "0"], "--iterations_per_frame must be at least 1, got 0"),
        (["--fusion_size", "0"], "--fusion_size must be at least 2"),
        (["--starts", "0"], "--starts must be at least 1"),
        (["--scored_after", "0"], "--scored_after must be at least 1"),
        (["--kept", "0"], "--kept must be at least 1"),
        (["--initial_size", "0"], "--initial_size must be positive"),
        (["--initial_size", "-1"], "--initial_size must be positive"),
        (["--up", "0", "0", "0"], "--up must be three finite numbers"),
        (["--up", "0", "1"], "--up takes three numbers X Y Z"),
        (["--refine_steps", "-1"], "--refine_steps must be at least 0"),
    ],
)
def test_predict_folder_refuses_bad_settings_before_reading_or_writing(options, message, tmp_path):
    """--iterations_per_frame 0 was replaced by 2 silently; --fusion_size 0 failed after the
    estimates were written; every option is checked before the checkpoint or the folder is read."""
    with pytest.raises(ValueError, match=message):
        cli.main(
            [
                "predict_folder",
                "--checkpoint",
                str(tmp_path / "none.ckpt"),
                "--folder",
                str(tmp_path / "none"),
                "--out",
                str(tmp_path / "out"),
                *options,
            ]
        )
    assert not (tmp_path / "out").exists()


def test_up_is_spelled_as_three_numbers():
    assert command_line(["--up", "0", "0", "-1", "--starts", "8"]) == [
        "--up=[0,0,-1]",
        "--starts",
        "8",
    ]
    assert command_line(["--up", "[0,0,1]"]) == ["--up", "[0,0,1]"]
    assert command_line(["--up", "null", "--kept", "1"]) == ["--up", "null", "--kept", "1"]


def test_a_checkpoint_of_another_class_is_refused_naming_it(tmp_path):
    path = tmp_path / "deepddf.ckpt"
    deepddf = "lightning_modules.deepddf_module.DeepDDFModule"
    torch.save({"state_dict": {}, "hyper_parameters": {"_class_path": deepddf}}, path)
    with pytest.raises(
        ValueError,
        match=r"deepddf\.ckpt: a lightning_modules\.deepddf_module\.DeepDDFModule "
        r"checkpoint; predict_folder needs a TransPoser one",
    ):
        cli.main(
            [
                "predict_folder",
                "--checkpoint",
                str(path),
                "--folder",
                str(tmp_path / "none"),
                "--out",
                str(tmp_path / "out"),
            ]
        )
    assert not (tmp_path / "out").exists()


@pytest.fixture(scope="module")
def fine_tuned(untrained_transposer, tmp_path_factory):
    """A Scan2CAD fine-tuned checkpoint, fitted from the command line (one batch of the fixture
    scene, tiny settings) from an untrained synthetic TransPoser over the tiny DeepDDF fixture."""
    root = tmp_path_factory.mktemp("finetune")
    scene = write_scan2cad_fixture(root / "scene")
    start = root / "pretrained.ckpt"
    shutil.copy(untrained_transposer, start)  # the test deletes it
    cli.main(
        [
            "fit",
            "--config",
            "configs/finetune_scan2cad_chair.yaml",
            f"--trainer.default_root_dir={root / 'run'}",
            "--trainer.logger=false",
            "--trainer.enable_progress_bar=false",
            "--trainer.max_epochs=1",
            "--trainer.limit_train_batches=1",
            "--trainer.limit_val_batches=0",
            f"--model.init_args.init_weights={start}",
            f"--data.init_args.cad_latent_dir={root / 'z'}",
            "--data.init_args.cad_fit_steps=2",
            "--model.init_args.iterations=2",
            "--model.init_args.fusion_views_size=16",
            "--model.init_args.chamfer_points=300",
            "--data.init_args.num_workers=0",
            *[
                f"--data.init_args.{k}={v}"
                for k, v in data_arguments(scene, root / "frames").items()
            ],
        ]
    )
    return root / "run" / "checkpoints" / "last.ckpt"


def test_a_scan2cad_fine_tuned_checkpoint_predicts_a_folder(fine_tuned, frames_folder, tmp_path):
    """A fine-tune is a TransPoserModule checkpoint, self-contained: it loads without the
    checkpoint it started from (an earlier Scan2CAD subclass was refused unimported)."""
    saved = torch.load(fine_tuned, map_location="cpu", weights_only=True, mmap=True)[
        "hyper_parameters"
    ]
    assert saved["_class_path"] == "lightning_modules.transposer_module.TransPoserModule"
    Path(saved["init_weights"]).unlink()
    folder, frames = frames_folder
    report = run_predict_folder(fine_tuned, folder, tmp_path / "out", "--initial_size", "2")
    estimator = TransPoserModule.load_from_checkpoint(
        fine_tuned, map_location="cpu"
    ).online_estimator(initial_scale=2.0)
    assert report["iterations_per_frame"] == estimator.iterations_per_frame == 2
    for frame, record in zip(frames, report["estimates"], strict=True):
        expected = estimator.add_frame(*frame)
        for field in ("translation", "rotation", "scale", "latent"):
            torch.testing.assert_close(
                torch.tensor(record[field]), getattr(expected, field), rtol=1e-5, atol=1e-6
            )
        assert record["score"] == pytest.approx(expected.score, rel=1e-5, abs=1e-6)
    assert (tmp_path / "out" / "shape.ply").is_file()


def test_online_estimator_keeps_an_explicit_iteration_count(checkpoint):
    module = TransPoserModule.load_from_checkpoint(checkpoint, map_location="cpu")
    assert module.online_estimator(3).iterations_per_frame == 3
    assert module.online_estimator().iterations_per_frame == module.hparams.views_every
    with pytest.raises(ValueError, match="iterations_per_frame must be at least 1, got 0"):
        module.online_estimator(0)


def test_a_frame_with_an_empty_mask_is_refused_naming_its_file_before_anything_is_written(
    checkpoint, small_data, tmp_path
):
    """Frame 1's empty mask ended in mask_box's error, naming no file, after frame 0's overlay was
    written."""
    data = small_data()
    data.setup("test")
    item = data.test_set[0]
    frames = [
        (
            item["depth"][k],
            item["mask"][k] & (k != 1),
            item["intrinsics"][k],
            item["cam_to_world"][k],
        )
        for k in range(item["depth"].shape[0])
    ]
    folder = write_depth_folder(tmp_path / "frames", frames)
    with pytest.raises(ValueError, match=r"depth/000001\.png', view 0, field 'mask': is empty"):
        cli.main(
            [
                "predict_folder",
                "--checkpoint",
                str(checkpoint),
                "--folder",
                str(folder),
                "--out",
                str(tmp_path / "out"),
                "--fusion_size",
                str(FUSION_SIZE),
            ]
        )
    assert not (tmp_path / "out").exists()
