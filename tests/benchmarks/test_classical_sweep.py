"""benchmarks/classical_sweep.py: one setting varied at a time around the config, the ranking, and
the command's errors against a direct run of the optimiser on the same validation trajectories
(scipy's angle of the residual rotation, an independent reference for the rotation error)."""

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from benchmarks import classical_sweep as sweep
from benchmarks.time_to_accuracy import load_test_batches
from estimation.classical import ClassicalSettings, optimise_shape_and_pose
from lightning_modules.transposer_module import TransPoserModule

CHECKPOINT = "weights/tiny/transposer_tiny.ckpt"
CONFIG = "configs/transposer_tiny.yaml"


def test_each_variation_changes_one_setting_and_repeats_no_run():
    base = ClassicalSettings(method="lm", steps_per_iteration=2, damping=1.0)
    runs = sweep.sweep_settings(base, {"steps_per_iteration": [1, 2, 4], "damping": [0.1, 1.0]})
    assert [label for label, _ in runs] == [
        "config",
        "steps_per_iteration=1",
        "steps_per_iteration=4",
        "damping=0.1",
    ]
    for label, settings in runs[1:]:
        name, value = label.split("=")
        changed = [
            f
            for f in ("steps_per_iteration", "damping")
            if getattr(settings, f) != getattr(base, f)
        ]
        assert changed == [name] and math.isclose(getattr(settings, name), float(value))


def test_runs_rank_by_joint_success_then_median_rotation():
    rows = {
        "a": {"success": 0.5, "R_median_deg": 20.0},
        "b": {"success": 0.75, "R_median_deg": 30.0},
        "c": {"success": 0.5, "R_median_deg": 10.0},
    }
    assert sweep.ranked(rows) == ["b", "c", "a"]


@pytest.mark.parametrize(
    "item", ["method=adam", "speed=1,2", "damping=", "steps_per_iteration=one"]
)
def test_bad_variations_are_refused(item):
    with pytest.raises(SystemExit):
        sweep.parse_arguments(["--vary", item])


def test_the_command_reports_the_optimisers_final_errors(tmp_path):
    result = sweep.main(
        [
            "--trajectories",
            "2",
            "--iterations",
            "1",
            "--vary",
            "steps_per_iteration=1",
            "--json",
            str(tmp_path / "sweep.json"),
        ]
    )
    assert (
        list(result["runs"]) == ["config", "steps_per_iteration=1"]
        and result["best"] in result["runs"]
    )
    assert (tmp_path / "sweep.json").is_file()
    module = TransPoserModule.load_from_checkpoint(CHECKPOINT, map_location="cpu").eval()
    _, batches = load_test_batches(CONFIG, CHECKPOINT, 2, None, torch.device("cpu"), "val")
    settings = ClassicalSettings(**{**result["settings"]["steps_per_iteration=1"]})
    angles, distances = [], []
    for batch in batches:
        last = optimise_shape_and_pose(
            module.deepddf,
            module.views(batch),
            module.initial_estimate(batch, True),
            1,
            module.hparams.views_every,
            settings,
        ).estimates[-1]
        residual = (last.rotation().double() @ batch["rotation"].double().mT).numpy()
        angles += list(np.degrees(Rotation.from_matrix(residual).magnitude()))
        distances += list(100 * (last.p - batch["translation"]).norm(dim=-1).numpy())
    row = result["runs"]["steps_per_iteration=1"]
    assert row["R_median_deg"] == pytest.approx(np.median(angles), abs=1e-3)  # chairs: no symmetry
    assert row["t_median_cm"] == pytest.approx(np.median(distances), rel=1e-5)
    assert row["t_within_5cm"] == np.mean(np.array(distances) <= 5)
