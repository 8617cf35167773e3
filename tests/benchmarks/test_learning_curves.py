"""benchmarks/learning_curves.py on hand-made validation histories: the curves read back what was
written (last iteration, degrees), older records without distributions are skipped, and the plot and
JSON are written."""

import json
import math

import pytest

from benchmarks import learning_curves


def write_history(run, records):
    (run / "summary").mkdir(parents=True)
    (run / "summary" / "val_history.jsonl").write_text(
        "".join(json.dumps(r) + "\n" for r in records)
    )


def record(epoch, step, median_r, within_15, loss):
    rates = {"R_within_15deg": [0.0, within_15], "R_within_30deg": [0.1, min(1.0, 2 * within_15)]}
    return {
        "epoch": epoch,
        "step": step,
        "loss": loss,
        "median_per_iteration": {"R": [9.0, median_r]},
        "success_per_iteration": rates,
    }


def test_curves_read_the_last_iteration_of_each_validation(tmp_path):
    run = tmp_path / "run"
    write_history(
        run,
        [
            {"epoch": 0, "step": 10, "loss": 9.0},  # before the distributions existed
            record(4, 400, 5.0, 0.2, 7.0),
            record(9, 800, 2.0, 0.5, 6.0),
        ],
    )
    curves = learning_curves.read_curves(run)
    assert curves["step"] == [400, 800] and curves["epoch"] == [4, 9]
    assert curves["R_median_deg"] == pytest.approx([math.degrees(0.5), math.degrees(0.2)])
    assert curves["R_within_15deg"] == [0.2, 0.5] and curves["R_within_30deg"] == [0.4, 1.0]
    assert curves["loss"] == [7.0, 6.0]


def test_the_command_plots_each_run_and_names_a_missing_history(tmp_path, capsys):
    for name in ("a", "b"):
        write_history(tmp_path / name, [record(4, 400, 5.0, 0.2, 7.0)])
    result = learning_curves.main(
        [
            "--runs",
            str(tmp_path / "a"),
            str(tmp_path / "b"),
            "--names",
            "A",
            "B",
            "--plot",
            str(tmp_path / "c.png"),
            "--json",
            str(tmp_path / "c.json"),
        ]
    )
    assert set(result) == {"A", "B"} and (tmp_path / "c.png").stat().st_size > 10_000
    assert json.loads((tmp_path / "c.json").read_text())["A"]["step"] == [400]
    assert "A: 1 validations, last at step 400" in capsys.readouterr().out
    with pytest.raises(FileNotFoundError, match="no validation history"):
        learning_curves.read_curves(tmp_path / "missing")
    with pytest.raises(SystemExit):
        learning_curves.parse_arguments(["--runs", "a", "b", "--names", "A", "--plot", "p.png"])
