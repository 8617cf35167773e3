"""Table 5 from benchmark results: hand-computed percentages, and the command end to end on the tmp
fixture."""

import json

import numpy as np
import pytest

from metrics.functional.alignment import SCAN2CAD_CLASS_NAMES, AlignmentThresholds
from metrics.scan2cad_benchmark import BenchmarkResult
from metrics.scan2cad_predictions import AlignmentPrediction, write_prediction_csvs
from metrics.scan2cad_tables import main, table5_markdown
from tests.metrics.test_scan2cad_predictions import write_fixture


def _result(
    counts: dict[str, tuple[int, int]], use_center: bool = True, **thresholds
) -> BenchmarkResult:
    good = {name: counts.get(name, (0, 0))[0] for name in SCAN2CAD_CLASS_NAMES}
    total = {name: counts.get(name, (0, 0))[1] for name in SCAN2CAD_CLASS_NAMES}
    return BenchmarkResult(good, total, use_center, AlignmentThresholds(**thresholds))


WITH_CENTER = {
    "cabinet": (5, 11),
    "chair": (31, 34),
    "display": (9, 20),
    "table": (39, 70),
    "bookshelf": (1, 2),
    "other": (3, 4),
}
NO_CENTER = {**WITH_CENTER, "cabinet": (3, 11), "chair": (30, 34), "display": (0, 20)}

# Worked by hand: 5/11 = 45.45 %, 31/34 = 91.18 %, ...; class average = mean of the six classes with
# ground truth, (5/11 + 31/34 + 9/20 + 39/70 + 1/2 + 3/4) / 6 = 60.39 %; paper class average = mean
# of the first four = 59.34 %; instance average = (5 + 31 + 9 + 39 + 1 + 3) / 141 = 88/141 = 62.41
# %. Without center: (3/11 + 30/34 + 0 + 39/70 + 1/2 + 3/4) / 6 = 49.37 %, first four 42.81 %,
# 76/141 = 53.90 %.
EXPECTED_ROWS = [
    "| class | with center | no center |",
    "|---|---:|---:|",
    "| cabinet | 45.5 | 27.3 |",
    "| chair | 91.2 | 88.2 |",
    "| display | 45.0 | 0.0 |",
    "| table | 55.7 | 55.7 |",
    "| bookshelf | 50.0 | 50.0 |",
    "| other | 75.0 | 75.0 |",
    "| class average | 60.4 | 49.4 |",
    "| paper class average | 59.3 | 42.8 |",
    "| instance average | 62.4 | 53.9 |",
]


def test_table_against_hand_computed_percentages():
    text = table5_markdown(
        {"with center": _result(WITH_CENTER), "no center": _result(NO_CENTER, False)}
    )
    caption, blank, *rows = text.splitlines()
    assert rows == EXPECTED_ROWS and blank == ""
    for phrase in (
        "<= 0.2 m",
        "<= 20.0 deg",
        "<= 20.0 %",
        "classes with ground truth, 'other' included",
        "mean over cabinet, chair, display, table",
    ):
        assert phrase in caption


def test_classes_without_ground_truth_show_a_dash_and_no_paper_average():
    text = table5_markdown(
        {"a": _result({"chair": (1, 2), "sofa": (0, 3)}), "b": _result({"chair": (2, 2)})}
    )
    rows = text.splitlines()[2:]
    assert rows[2:] == [
        "| cabinet | - | - |",
        "| chair | 50.0 | 100.0 |",
        "| display | - | - |",
        "| table | - | - |",
        "| sofa | 0.0 | - |",  # shown: column a has sofas
        "| class average | 25.0 | 100.0 |",
        "| paper class average | - | - |",
        "| instance average | 20.0 | 100.0 |",
    ]


def test_results_with_different_thresholds_are_refused():
    with pytest.raises(ValueError, match="different thresholds"):
        table5_markdown({"a": _result(WITH_CENTER), "b": _result(WITH_CENTER, translation=0.1)})


def _perturbed(predictions: list[AlignmentPrediction]) -> list[AlignmentPrediction]:
    """The chair 0.3 m away from its ground truth: it fits in neither convention."""
    chair = predictions[1]
    moved = chair.raw_to_scan.clone()
    moved[0, 3] += 0.3
    return [
        AlignmentPrediction(chair.id_scan, chair.catid, chair.id_cad, moved, chair.center)
        if p is chair
        else p
        for p in predictions
    ]


def test_command_end_to_end_on_the_fixture(tmp_path, capsys):
    annotations, appearances, predictions = write_fixture(tmp_path)
    predictions = _perturbed(predictions)
    write_prediction_csvs(predictions, tmp_path / "center", use_center=True)
    write_prediction_csvs(predictions, tmp_path / "no_center", use_center=False)
    common = ["--annotations", str(annotations), "--appearances", str(appearances)]
    out, result_json = tmp_path / "table5.md", tmp_path / "table5.json"
    folders = [
        "--predictions-center",
        str(tmp_path / "center"),
        "--predictions-no-center",
        str(tmp_path / "no_center"),
    ]
    status = main([*common, *folders, "--out", str(out), "--json", str(result_json)])
    assert status == 0 and capsys.readouterr().out == ""
    # cabinet, display, table, other fit, the chair does not: 4 of 5 classes and objects; paper
    # classes 3 of 4.
    assert out.read_text().splitlines()[2:] == [
        "| class | with center | no center |",
        "|---|---:|---:|",
        "| cabinet | 100.0 | 100.0 |",
        "| chair | 0.0 | 0.0 |",
        "| display | 100.0 | 100.0 |",
        "| table | 100.0 | 100.0 |",
        "| other | 100.0 | 100.0 |",
        "| class average | 80.0 | 80.0 |",
        "| paper class average | 75.0 | 75.0 |",
        "| instance average | 80.0 | 80.0 |",
    ]
    saved = json.loads(result_json.read_text())
    assert list(saved) == ["with center", "no center"]
    assert [saved[label]["convention"] for label in saved] == [
        "scan2cad (with center)",
        "no center",
    ]
    assert saved["with center"]["counts"]["chair"] == {"good": 0, "total": 1}
    assert np.isclose(saved["no center"]["class_average"], 0.8)


def test_command_scores_each_folder_in_its_own_convention(tmp_path, capsys):
    annotations, appearances, predictions = write_fixture(tmp_path)
    write_prediction_csvs(_perturbed(predictions), tmp_path / "no_center", use_center=False)
    status = main(
        [
            "--annotations",
            str(annotations),
            "--appearances",
            str(appearances),
            "--predictions-center",
            str(tmp_path / "no_center"),  # the wrong folder on purpose
            "--predictions-no-center",
            str(tmp_path / "no_center"),
        ]
    )
    assert status == 0
    rows = capsys.readouterr().out.splitlines()[4:]
    # With center, the cabinet and table (centers 0.46 m and 0.3 m from their origin) miss as well.
    assert rows[:5] == [
        "| cabinet | 0.0 | 100.0 |",
        "| chair | 0.0 | 0.0 |",
        "| display | 100.0 | 100.0 |",
        "| table | 0.0 | 100.0 |",
        "| other | 100.0 | 100.0 |",
    ]
    assert rows[5:] == [
        "| class average | 40.0 | 80.0 |",
        "| paper class average | 25.0 | 75.0 |",
        "| instance average | 40.0 | 80.0 |",
    ]


def test_command_reports_a_missing_folder_with_exit_status_2(tmp_path, capsys):
    annotations, appearances, _ = write_fixture(tmp_path)
    status = main(
        [
            "--annotations",
            str(annotations),
            "--appearances",
            str(appearances),
            "--predictions-center",
            str(tmp_path / "absent"),
            "--predictions-no-center",
            str(tmp_path),
        ]
    )
    assert status == 2 and "absent" in capsys.readouterr().err
