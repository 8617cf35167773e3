"""benchmarks/multi_start.py on the shipped tiny weights at a tiny budget: one start is the test's
own start (the basin benchmark's ``haar`` row, computed independently), and the command writes its
table, JSON and plot."""

import json

import pytest

from benchmarks import convergence_basin as basin
from benchmarks import multi_start

CHECKPOINT = "weights/tiny/transposer_tiny.ckpt"


def test_one_start_is_the_basins_haar_row_and_the_command_writes_its_outputs(tmp_path, capsys):
    result = multi_start.main(
        [
            "--checkpoint",
            CHECKPOINT,
            "--trajectories",
            "3",
            "--starts",
            "1",
            "2",
            "--schedules",
            "1:1",
            "end",
            "--init-rotations",
            "haar",
            "--json",
            str(tmp_path / "new" / "multi.json"),
            "--plot",
            str(tmp_path / "multi.png"),
        ]
    )
    rows = {(row["starts"], row["schedule"]): row for row in result["rows"]}
    assert set(rows) == {(1, "end"), (2, "1:1"), (2, "end")}
    reference = basin.main(
        ["--checkpoint", CHECKPOINT, "--trajectories", "3", "--starts", "haar", "--no-shape"]
    )
    assert rows[1, "end"]["R_median_deg"] == pytest.approx(
        reference["starts"]["haar"]["R_median_deg"], abs=1e-3
    )
    assert rows[1, "end"]["R_within_15deg"] == reference["starts"]["haar"]["R_within_15deg"]
    for row in rows.values():
        assert row["cpu_seconds_per_estimate"] > 0 and row["score_calibration"]["count"] == 3
    written = json.loads((tmp_path / "new" / "multi.json").read_text())
    assert written["trajectories"] == 3 and len(written["rows"]) == 3
    assert (tmp_path / "multi.png").stat().st_size > 10_000
    assert "| haar | 2 | 1:1 |" in capsys.readouterr().out


def test_bad_schedules_are_usage_errors(capsys):
    with pytest.raises(SystemExit):
        multi_start.parse_arguments(["--checkpoint", CHECKPOINT, "--schedules", "0:2"])
    assert "--schedules: '0:2'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        multi_start.parse_arguments(["--checkpoint", CHECKPOINT, "--schedules", "two"])


def test_the_kept_up_mode_runs_yaw_starts_that_keep_their_up_axis():
    module, _, batches = basin.load_module_and_test_batches(
        multi_start.parse_arguments(["--checkpoint", CHECKPOINT, "--trajectories", "2"])
    )
    row = multi_start.measure(module, batches, "yaw" + multi_start.KEPT_UP, 2, "end")
    assert module.initialisation.rotation == "yaw" and module.multi_start.keep_up
    assert row["init_rotation"] == "yaw_kept_up" and 0 <= row["R_median_deg"] <= 180
