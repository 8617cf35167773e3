"""Estimates → benchmark CSVs, checked by an oracle: the ground truth written as predictions scores
100 %.

``write_fixture`` builds a small Scan2CAD annotation (two scans with rotated, translated ``trs``;
models of four benchmark classes and one "other", anisotropic scales, non-zero centers, symmetric
ones) in the real JSON formats. The ground-truth ``raw_to_scan = inv(M_scan) · M_model`` of every
model is computed here with numpy/scipy, independently of ``metrics.scan2cad_io``, and the CSV
numbers are checked against a numpy decomposition too.
"""

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from metrics.scan2cad_benchmark import evaluate
from metrics.scan2cad_io import read_predictions
from metrics.scan2cad_predictions import (
    AlignmentPrediction,
    prediction_row,
    raw_to_scan_from_canonical,
    write_prediction_csvs,
)

# (id_scan, scan trs, [(catid, id_cad, sym, translation, rotation, scale, center)]) of the fixture.
SCANS = [
    (
        "scene0100_00",
        ([1.2, -0.7, 0.3], Rotation.from_euler("zx", [35.0, -90.0], degrees=True), [1.0, 1.0, 1.0]),
        [
            (
                "02933112",
                "cab_a",
                "__SYM_NONE",
                [3.0, 1.0, 0.5],
                Rotation.from_rotvec([0.3, -1.1, 0.4]),
                [0.9, 1.4, 0.6],
                [0.35, -0.2, 0.3],
            ),  # |s ⊙ center| = 0.46 m: the conventions disagree
            (
                "03001627",
                "chair_a",
                "__SYM_NONE",
                [1.0, 2.0, 0.4],
                Rotation.from_rotvec([-1.4, 0.2, 0.1]),
                [0.5, 0.9, 0.55],
                [0.01, 0.02, -0.01],
            ),  # 0.02 m: they agree
            (
                "04379243",
                "table_a",
                "__SYM_ROTATE_UP_4",
                [-1.0, 0.5, 0.4],
                Rotation.from_rotvec([1.2, 0.5, -0.3]),
                [1.2, 0.75, 1.2],
                [0.0, 0.4, 0.0],
            ),  # 0.3 m: they disagree
        ],
    ),
    (
        "scene0200_01",
        (
            [-2.0, 3.0, 0.5],
            Rotation.from_euler("zx", [-75.0, -90.0], degrees=True),
            [1.0, 1.0, 1.0],
        ),
        [
            (
                "03211117",
                "disp_a",
                "__SYM_ROTATE_UP_2",
                [0.5, -1.0, 1.1],
                Rotation.from_rotvec([0.2, 2.0, -0.6]),
                [0.6, 0.45, 0.1],
                [0.0, 0.05, 0.0],
            ),  # 0.02 m: they agree
            (
                "03337140",
                "file_a",
                "__SYM_NONE",
                [2.0, 0.0, 0.2],
                Rotation.from_rotvec([0.0, 0.7, 0.0]),
                [0.4, 0.7, 0.5],
                [0.0, 0.0, 0.0],
            ),  # no center at all: they agree
        ],
    ),
]
CLASS_OF = {
    "02933112": "cabinet",
    "03001627": "chair",
    "04379243": "table",
    "03211117": "display",
    "03337140": "other",
}
DISAGREE = {"cabinet", "table"}  # the classes whose model has |s ⊙ center| > 0.2 m


def _matrix(translation, rotation: Rotation, scale) -> np.ndarray:
    """4×4 ``T · R · S``."""
    m = np.eye(4)
    m[:3, :3] = rotation.as_matrix() * np.asarray(scale, dtype=float)
    m[:3, 3] = translation
    return m


def _trs_json(translation, rotation: Rotation, scale) -> dict:
    return {
        "translation": list(translation),
        "rotation": rotation.as_quat(scalar_first=True).tolist(),
        "scale": list(scale),
    }


def _translate(v) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = v
    return m


def write_fixture(folder: Path) -> tuple[Path, Path, list[AlignmentPrediction]]:
    """The annotation files of ``SCANS`` and every model's ground-truth ``raw_to_scan`` as a
    prediction.

    Returns ``(full_annotations.json, cad_appearances.json, predictions in annotation order)``.
    """
    scans, appearances, predictions = [], {}, []
    for id_scan, scan_trs, models in SCANS:
        entries = []
        for catid, id_cad, sym, t, rotation, scale, center in models:
            entries.append(
                {
                    "catid_cad": catid,
                    "id_cad": id_cad,
                    "sym": sym,
                    "center": center,
                    "trs": _trs_json(t, rotation, scale),
                    "bbox": [0.5, 0.5, 0.5],
                }
            )
            raw_to_scan = np.linalg.inv(_matrix(*scan_trs)) @ _matrix(t, rotation, scale)
            predictions.append(
                AlignmentPrediction(
                    id_scan,
                    catid,
                    id_cad,
                    torch.from_numpy(raw_to_scan),
                    torch.tensor(center, dtype=torch.float64),
                )
            )
        scans.append({"id_scan": id_scan, "trs": _trs_json(*scan_trs), "aligned_models": entries})
        appearances[id_scan] = {f"{m[0]}_{m[1]}": 1 for m in models}
    annotations, appearance_file = folder / "full_annotations.json", folder / "cad_appearances.json"
    annotations.write_text(json.dumps(scans))
    appearance_file.write_text(json.dumps(appearances))
    return annotations, appearance_file, predictions


def _per_class(result) -> dict[str, tuple[int, int]]:
    return {
        name: (result.good[name], result.total[name]) for name in result.total if result.total[name]
    }


def _numpy_row(prediction: AlignmentPrediction, use_center: bool) -> np.ndarray:
    """``t, q (w ≥ 0), s`` of ``raw_to_scan [· Translate(−center)]`` with numpy and scipy."""
    m = prediction.raw_to_scan.numpy()
    if use_center:
        m = m @ _translate(-prediction.center.numpy())
    s = np.linalg.norm(m[:3, :3], axis=0)
    q = Rotation.from_matrix(m[:3, :3] / s).as_quat(scalar_first=True)
    return np.concatenate([m[:3, 3], q if q[0] >= 0 else -q, s])


@pytest.mark.parametrize("use_center", [True, False])
def test_ground_truth_as_predictions_scores_100_percent_in_its_own_convention(tmp_path, use_center):
    annotations, appearances, predictions = write_fixture(tmp_path)
    paths = write_prediction_csvs(predictions, tmp_path / "csv", use_center)
    assert [path.name for path in paths] == ["scene0100_00.csv", "scene0200_01.csv"]
    result = evaluate(annotations, appearances, tmp_path / "csv", use_center=use_center)
    assert _per_class(result) == {name: (1, 1) for name in CLASS_OF.values()}
    assert float(result.accuracies()["class_average"]) == 1.0


@pytest.mark.parametrize("written, scored", [(True, False), (False, True)])
def test_rows_of_the_other_convention_miss_the_models_with_a_large_center(
    tmp_path, written, scored
):
    annotations, appearances, predictions = write_fixture(tmp_path)
    write_prediction_csvs(predictions, tmp_path / "csv", use_center=written)
    result = evaluate(annotations, appearances, tmp_path / "csv", use_center=scored)
    expected = {name: (0 if name in DISAGREE else 1, 1) for name in CLASS_OF.values()}
    assert _per_class(result) == expected
    cabinet = predictions[0]
    shift = np.asarray(prediction_row(cabinet, True)[2:5]) - np.asarray(
        prediction_row(cabinet, False)[2:5]
    )
    # |A · c| = |s ⊙ c|
    expected_shift = np.linalg.norm(np.array([0.9, 1.4, 0.6]) * np.array([0.35, -0.2, 0.3]))
    assert (
        np.linalg.norm(shift) == pytest.approx(expected_shift, rel=1e-12) and expected_shift > 0.2
    )


def test_a_quarter_turn_of_the_four_fold_symmetric_table_still_fits(tmp_path):
    annotations, appearances, predictions = write_fixture(tmp_path)
    turn = np.eye(4)
    turn[:3, :3] = Rotation.from_euler(
        "y", 90, degrees=True
    ).as_matrix()  # about its up axis, through center
    table = predictions[2]
    turned = AlignmentPrediction(
        table.id_scan,
        table.catid,
        table.id_cad,
        torch.from_numpy(table.raw_to_scan.numpy() @ turn),
        table.center,
    )
    assert not np.allclose(
        prediction_row(turned, True)[5:9], prediction_row(table, True)[5:9], atol=0.1
    )
    write_prediction_csvs(
        [turned if p is table else p for p in predictions], tmp_path / "csv", use_center=True
    )
    result = evaluate(annotations, appearances, tmp_path / "csv", use_center=True)
    assert _per_class(result)["table"] == (1, 1)


@pytest.mark.parametrize("use_center", [True, False])
def test_rows_match_a_numpy_decomposition_and_read_back_exactly(tmp_path, use_center):
    _, _, predictions = write_fixture(tmp_path)
    paths = write_prediction_csvs(predictions, tmp_path / "csv", use_center)
    text = paths[0].read_text()
    # no header, leading zero kept
    assert text.startswith("02933112,cab_a,") and text.count("\n") == 3
    rows = [row for path in paths for row in read_predictions(path)]
    assert [(row.catid, row.id_cad, row.row) for row in rows] == [
        ("02933112", "cab_a", 1),
        ("03001627", "chair_a", 2),
        ("04379243", "table_a", 3),
        ("03211117", "disp_a", 1),
        ("03337140", "file_a", 2),
    ]
    for prediction, row in zip(predictions, rows, strict=True):
        written = torch.cat([row.translation, row.quaternion, row.scale]).numpy()
        # repr: exact round trip
        assert written.tolist() == list(prediction_row(prediction, use_center)[2:])
        np.testing.assert_allclose(written, _numpy_row(prediction, use_center), rtol=0, atol=1e-12)
        assert math.isclose(np.linalg.norm(written[3:7]), 1.0, abs_tol=1e-12)
    assert not list((tmp_path / "csv").glob("*.tmp"))


def test_rows_keep_the_given_order_within_a_scene(tmp_path):
    _, _, predictions = write_fixture(tmp_path)
    shuffled = [predictions[2], predictions[3], predictions[0]]
    write_prediction_csvs(shuffled, tmp_path / "csv", use_center=True)
    ids = [row.id_cad for row in read_predictions(tmp_path / "csv" / "scene0100_00.csv")]
    assert ids == ["table_a", "cab_a"]


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda m: m.__setitem__((1, 2), float("nan")), "NaN or inf"),
        (
            lambda m: m.__setitem__((0, 1), m[0, 1] + 0.3),
            "not a rotation times a positive diagonal scale",
        ),
        (lambda m: m.__setitem__((3, 0), 0.5), "last row"),
        (lambda m: m[:3, 0].mul_(-1.0), "det R"),
    ],
)
def test_bad_matrices_are_refused_naming_scene_and_row_and_nothing_is_written(
    tmp_path, change, message
):
    _, _, predictions = write_fixture(tmp_path)
    out = tmp_path / "csv"
    out.mkdir()
    (out / "scene0100_00.csv").write_text("previous\n")
    bad = predictions[4]
    matrix = bad.raw_to_scan.clone()
    change(matrix)
    predictions[4] = AlignmentPrediction(bad.id_scan, bad.catid, bad.id_cad, matrix, bad.center)
    with pytest.raises(
        ValueError, match=f"scene scene0200_01, row 2 \\(03337140_file_a\\).*{message}"
    ):
        write_prediction_csvs(predictions, out, use_center=True)
    assert (out / "scene0100_00.csv").read_text() == "previous\n"
    assert sorted(path.name for path in out.iterdir()) == ["scene0100_00.csv"]


def test_a_catid_without_its_leading_zero_is_refused(tmp_path):
    _, _, predictions = write_fixture(tmp_path)
    cabinet = predictions[0]
    lost = AlignmentPrediction(
        cabinet.id_scan, "2933112", cabinet.id_cad, cabinet.raw_to_scan, cabinet.center
    )
    with pytest.raises(ValueError, match="scene scene0100_00.*catid '2933112'"):
        prediction_row(lost, use_center=True)


def test_raw_to_scan_from_canonical_inverts_the_canonical_mapping():
    generator = np.random.default_rng(0)
    rotation = Rotation.random(random_state=1).as_matrix()
    scale, translation = generator.uniform(0.4, 1.8, 3), generator.normal(size=3)
    center, scale_factor = generator.normal(scale=0.2, size=3), 1.0 / 1.013
    raw = generator.normal(scale=0.5, size=(50, 3))
    canonical = (raw - center) * scale_factor  # shapes/shapenet.py's canonical mesh
    expected = canonical * scale @ rotation.T + translation  # x_scan = R (s ⊙ x_canonical) + t
    m = raw_to_scan_from_canonical(
        *(torch.from_numpy(x) for x in (rotation, scale, translation, center)), scale_factor
    ).numpy()
    np.testing.assert_allclose(raw @ m[:3, :3].T + m[:3, 3], expected, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(m[3], [0.0, 0.0, 0.0, 1.0])


def test_the_canonical_pose_of_the_ground_truth_gives_back_its_raw_to_scan(tmp_path):
    _, _, predictions = write_fixture(tmp_path)
    cabinet = predictions[0]
    m, center, scale_factor = cabinet.raw_to_scan.numpy(), cabinet.center.numpy(), 0.97
    raw_scale = np.linalg.norm(m[:3, :3], axis=0)
    # x_raw = x_canonical / f + c, so x_scan = R diag(s_raw / f) x_canonical + (A c + b)
    pose = (m[:3, :3] / raw_scale, raw_scale / scale_factor, m[:3, :3] @ center + m[:3, 3], center)
    result = raw_to_scan_from_canonical(*(torch.from_numpy(x) for x in pose), scale_factor)
    np.testing.assert_allclose(result.numpy(), m, rtol=0, atol=1e-12)
