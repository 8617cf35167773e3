"""benchmarks/convergence_basin.py: the starts turn the truth by exactly the given angle (scipy), an
optimiser that never moves ends where it started (an untrained TransPoser returns the identity
update), and the command end to end on the shipped tiny weights at a tiny budget (4
trajectories)."""

import json
import math
from dataclasses import replace

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from benchmarks import convergence_basin as basin
from benchmarks.time_to_accuracy import load_test_batches
from estimation.pose_refinement import PoseRefinement
from lightning_modules.transposer_module import TransPoserModule
from networks.transposer import TransPoser

CHECKPOINT = "weights/tiny/transposer_tiny.ckpt"
CONFIG = "configs/transposer_tiny.yaml"


@pytest.mark.parametrize("degrees", [0.0, 15.0, 90.0, 135.0])
def test_a_start_turns_each_truth_by_exactly_the_angle_about_an_axis_that_does_not_depend_on_it(
    degrees,
):
    truth = torch.as_tensor(Rotation.random(6, random_state=2).as_matrix(), dtype=torch.float64)
    seeds = list(range(100, 106))
    start = basin.start_rotation(truth, degrees, seeds)
    turn = Rotation.from_matrix((start @ truth.mT).numpy())
    np.testing.assert_allclose(np.degrees(turn.magnitude()), degrees, atol=1e-6)
    if degrees > 0:
        axes = turn.as_rotvec() / np.radians(degrees)
        other = Rotation.from_matrix(
            (basin.start_rotation(truth, 40.0, seeds) @ truth.mT).numpy()
        ).as_rotvec()
        np.testing.assert_allclose(axes, other / np.radians(40.0), atol=1e-6)
        assert len({tuple(np.round(a, 6)) for a in axes}) == 6  # one axis per trajectory


@pytest.fixture(scope="module")
def standing_still():
    """The shipped module with an untrained network (identity updates) and 4 test trajectories."""
    module = TransPoserModule.load_from_checkpoint(CHECKPOINT, map_location="cpu").eval()
    torch.manual_seed(0)
    module.net = TransPoser(module.config).eval()
    module.schedule = replace(module.schedule, iterations=2)
    data, batches = load_test_batches(CONFIG, CHECKPOINT, 4, 4, torch.device("cpu"))
    return module, data, batches


@pytest.mark.parametrize("start", ["0", "30", "135"])
def test_an_optimiser_that_never_moves_ends_at_its_starting_angle(standing_still, start):
    module, data, batches = standing_still
    row = basin.measure_start(module, data, batches, start, with_shape=False)
    labels = {int(code) for batch in batches for code in batch["symmetry"]}
    assert labels == {0}  # no symmetry: the error is the turn itself
    assert row["R_median_deg"] == pytest.approx(float(start), abs=0.05)
    assert row["R_median_deg_per_iteration"] == pytest.approx([float(start)] * 3, abs=0.05)
    assert row["R_within_5deg"] == (1.0 if start == "0" else 0.0)
    assert row["R_within_30deg"] == (0.0 if start == "135" else 1.0)
    # part of the turn (all of it about a level axis)
    assert row["up_tilt_median_deg"] <= row["R_median_deg"] + 1e-3


def test_the_refinement_ends_the_rows_and_turns_towards_the_truth(standing_still):
    """With the pose refinement after the (standing-still) iterations, the per-iteration medians get
    one more entry, the final errors are the refined estimate's, and on the real observations it
    turns a 30° start towards the truth although the latent is the mean one."""
    from estimation.pose_refinement import NO_REFINEMENT, PoseRefinement

    module, data, batches = standing_still
    module.refinement = PoseRefinement(steps=20, rays_per_view=256)
    try:
        row = basin.measure_start(module, data, batches, "30", with_shape=False)
    finally:
        module.refinement = NO_REFINEMENT
    assert row["R_median_deg_per_iteration"][:3] == pytest.approx([30.0] * 3, abs=0.05)
    assert len(row["R_median_deg_per_iteration"]) == 4
    assert row["R_median_deg"] == pytest.approx(row["R_median_deg_per_iteration"][-1], abs=1e-6)
    assert row["R_median_deg"] < 28.0, row  # 26.5: Adam at lr 0.01 turns at most ~0.6° a step


def test_the_up_axis_tilt_is_the_angle_between_the_axes_and_ignores_turns_about_up():
    truth = torch.as_tensor(Rotation.random(5, random_state=3).as_matrix(), dtype=torch.float64)
    about_up = torch.as_tensor(
        Rotation.from_rotvec([[0.0, 1.2, 0.0]] * 5).as_matrix(), dtype=torch.float64
    )
    assert basin.up_axis_tilt_degrees((truth @ about_up)[:, :, 1], truth[:, :, 1]).max() < 1e-5
    tilted = torch.as_tensor(
        Rotation.from_rotvec([[0.4, 0.0, 0.0]] * 5).as_matrix(), dtype=torch.float64
    )
    np.testing.assert_allclose(
        basin.up_axis_tilt_degrees((truth @ tilted)[:, :, 1], truth[:, :, 1]).numpy(),
        np.degrees(0.4),
        atol=1e-6,
    )


def test_named_starts_are_the_modules_own_draws(standing_still):
    module, data, batches = standing_still
    row = basin.measure_start(module, data, batches, "haar", with_shape=False)
    batch = batches[0]
    initial = module.initial_estimate(batch, fixed=True, rotation_mode="haar")
    angles = np.degrees(
        Rotation.from_matrix(
            (initial.rotation() @ batch["rotation"].mT).double().numpy()
        ).magnitude()
    )
    assert row["R_median_deg"] == pytest.approx(float(np.median(angles)), abs=0.05)
    yaw = basin.initial_estimates(module, batch, "yaw")
    torch.testing.assert_close(
        yaw.rotation()[:, :, 1], batch["rotation"][:, :, 1], atol=1e-5, rtol=0
    )


def test_the_known_shape_gap_is_taken_from_the_means_over_finite_trajectories():
    nan = math.nan
    initial, last, floor = (
        torch.tensor(v) * 1e-3 for v in ([10.0, 10, 10, nan], [6.0, 10, 8, 1], [2.0, 2, 2, 2])
    )
    row = basin.known_shape_gap(initial, last, floor, torch.tensor([5.0, 20.0, 10.0, 1.0]))
    assert row["S_trajectories"] == 3 and row["S_trajectories_R_within_15deg"] == 2
    assert row["S_gap_closed"] == pytest.approx((10 - 8) / (10 - 2))
    assert row["S_gap_closed_R_within_15deg"] == pytest.approx((10 - 7) / (10 - 2))
    assert row["S_initial"] == pytest.approx(10.0) and row["S_true_latent"] == pytest.approx(2.0)
    none_within = basin.known_shape_gap(initial, last, floor, torch.tensor([50.0, 20.0, 30.0, 1.0]))
    assert (
        none_within["S_gap_closed_R_within_15deg"] is None
        and none_within["S_trajectories_R_within_15deg"] == 0
    )


def test_on_known_shapes_an_optimiser_that_never_moves_closes_none_of_the_gap(standing_still):
    module = standing_still[0]
    data, batches = load_test_batches(CONFIG, CHECKPOINT, 2, 2, torch.device("cpu"), "val")
    assert (batches[0]["latent_index"] >= 0).all()
    row = basin.measure_start(module, data, batches, "0", with_shape=True)
    assert row["S_trajectories"] == 2 and row["S_trajectories_R_within_15deg"] == 2
    assert row["S_gap_closed"] == pytest.approx(0.0, abs=1e-6) and row[
        "S_initial"
    ] == pytest.approx(row["S"])
    assert 0 < row["S_true_latent"] < row["S_initial"]


def test_the_command_writes_the_table_json_and_plot(tmp_path, capsys):
    result = basin.main(
        [
            "--checkpoint",
            CHECKPOINT,
            "--config",
            CONFIG,
            "--trajectories",
            "2",
            "--starts",
            "0",
            "haar",
            "--json",
            str(tmp_path / "new" / "basin.json"),
            "--plot",
            str(tmp_path / "basin.png"),
        ]
    )
    written = json.loads((tmp_path / "new" / "basin.json").read_text())  # the folder was created
    assert written["starts"].keys() == {"0", "haar"} and written["trajectories"] == 2
    for row in written["starts"].values():
        assert (
            0 <= row["R_median_deg"] <= 180
            and math.isfinite(row["S"])
            and len(row["R_median_deg_per_iteration"]) == result["iterations"] + 1
        )
    assert (tmp_path / "basin.png").stat().st_size > 10_000
    assert "| 0° |" in capsys.readouterr().out


def test_the_refinement_options_reach_the_refinement():
    args = basin.parse_arguments(
        [
            "--checkpoint",
            CHECKPOINT,
            "--refine-steps",
            "7",
            "--refine-rays",
            "64",
            "--refine-latent-rounds",
            "2",
            "--refine-latent-steps",
            "9",
            "--refine-latent-lr",
            "0.02",
        ]
    )
    assert basin.refinement_of(args) == PoseRefinement(
        steps=7, rays_per_view=64, latent_rounds=2, latent_steps=9, latent_lr=0.02
    )


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--starts", "200"], "outside"),
        (["--starts", "uniform"], "neither"),
        (["--trajectories", "0"], "at least 1"),
    ],
)
def test_bad_arguments_are_refused(argv, message, capsys):
    with pytest.raises(SystemExit):
        basin.parse_arguments(["--checkpoint", CHECKPOINT, *argv])
    assert message in capsys.readouterr().err


def test_an_exact_start_is_the_truth_but_for_the_turned_rotation(standing_still):
    module = standing_still[0]
    _, batches = load_test_batches(CONFIG, CHECKPOINT, 2, 2, torch.device("cpu"), "val")
    batch = batches[0]
    exact = basin.initial_estimates(module, batch, "30", exact=True)
    noisy = basin.initial_estimates(module, batch, "30")
    torch.testing.assert_close(exact.rotation(), noisy.rotation())
    torch.testing.assert_close(exact.p, batch["translation"])
    torch.testing.assert_close(exact.s, batch["scale"])
    torch.testing.assert_close(exact.z, module.latent_table[batch["latent_index"]])
    assert (noisy.p - batch["translation"]).abs().max() > 1e-3  # the test's start is noisy
    with pytest.raises(SystemExit):
        # unseen chairs have no latent
        basin.parse_arguments(["--checkpoint", CHECKPOINT, "--exact-start"])
