"""The Scan2CAD benchmark command on hand-made fixtures in the real file formats.

The fixture is written by ``_write_fixture``: ground-truth poses are chosen in scan coordinates and
turned into world ``trs`` with numpy/scipy; every prediction row is placed relative to them so that
the expected accuracies can be worked out by hand (written out in ``EXPECTED_*``).
``_reference_benchmark`` is an independent loop over the files (json, csv, numpy, scipy) that the
command is also compared with, on the fixture and on random scenes.
"""

import csv
import json
import math
import subprocess
import sys
import warnings
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from metrics.scan2cad_benchmark import evaluate, main
from metrics.scan2cad_io import load_appearances

ROOT = Path(__file__).resolve().parents[2]
NAMES = {
    "02808440": "bathtub",
    "02871439": "bookshelf",
    "02933112": "cabinet",
    "03001627": "chair",
    "03211117": "display",
    "04256520": "sofa",
    "04379243": "table",
    "02747177": "trashbin",
}
STEPS = {"__SYM_NONE": 1, "__SYM_ROTATE_UP_2": 2, "__SYM_ROTATE_UP_4": 4, "__SYM_ROTATE_UP_INF": 36}

# (good, total) per class, worked out from the rows of _write_fixture (see the comments there).
EXPECTED_WITH_CENTER = {
    "bathtub": (2, 2),
    "bookshelf": (1, 1),
    "cabinet": (1, 2),
    "chair": (2, 4),
    "display": (1, 1),
    "sofa": (0, 1),
    "table": (1, 2),
    "trashbin": (1, 1),
    "other": (1, 2),
}
EXPECTED_WITHOUT_CENTER = {**EXPECTED_WITH_CENTER, "display": (0, 1)}


def _about(axis: str, degrees: float) -> Rotation:
    return Rotation.from_euler(axis, degrees, degrees=True)


def _matrix(t, rotation: Rotation, s) -> np.ndarray:
    """4×4 ``T · R · S``."""
    m = np.eye(4)
    m[:3, :3] = rotation.as_matrix() * np.asarray(s, dtype=float)
    m[:3, 3] = t
    return m


def _translate(v) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = v
    return m


def _trs_json(m: np.ndarray) -> dict:
    s = np.linalg.norm(m[:3, :3], axis=0)
    q = Rotation.from_matrix(m[:3, :3] / s).as_quat(scalar_first=True)
    return {"translation": m[:3, 3].tolist(), "rotation": q.tolist(), "scale": s.tolist()}


class _Scene:
    """Builds one scan's annotation: ground truth given as poses in scan coordinates."""

    def __init__(self, id_scan: str, scan_matrix: np.ndarray):
        self.id_scan, self.scan_matrix = id_scan, scan_matrix
        self.models: list[dict] = []
        self.poses: list[tuple[np.ndarray, Rotation, np.ndarray]] = []

    def add(self, catid, id_cad, sym, t, rotation: Rotation, s, center) -> int:
        """A model whose ground truth (with center) in scan coordinates is (t, rotation, s)."""
        world = self.scan_matrix @ _matrix(t, rotation, s) @ _translate(center)
        self.models.append(
            {
                "catid_cad": catid,
                "id_cad": id_cad,
                "trs": _trs_json(world),
                "sym": sym,
                "bbox": [0.5, 0.5, 0.5],
                "center": list(map(float, center)),
                "keypoints_scan": {"n_keypoints": 0, "position": []},
                "keypoints_cad": {"n_keypoints": 0, "position": []},
            }
        )
        self.poses.append((np.asarray(t, dtype=float), rotation, np.asarray(s, dtype=float)))
        return len(self.poses) - 1

    def json(self) -> dict:
        return {
            "id_scan": self.id_scan,
            "trs": _trs_json(self.scan_matrix),
            "aligned_models": self.models,
            "id_alignment": 0,
            "n_aligned_models": len(self.models),
        }


def _row(catid, id_cad, t, rotation, s) -> list[str]:
    """A CSV row; ``rotation`` is a scipy Rotation or a raw (possibly unnormalised) quaternion."""
    q = (
        rotation.as_quat(scalar_first=True)
        if isinstance(rotation, Rotation)
        else np.asarray(rotation)
    )
    return [catid, id_cad, *(repr(float(x)) for x in (*t, *q, *s))]


def _upright(yaw: float) -> Rotation:
    """Object +Y (up) onto scan +Z, then a turn about scan +Z."""
    return _about("z", yaw) * _about("x", 90.0)


def _write_csv(path: Path, rows: list[list[str]], blank_line_after: int | None = None) -> None:
    with open(path, "w", newline="") as file:
        writer = csv.writer(file)
        for i, row in enumerate(rows):
            writer.writerow(row)
            if i == blank_line_after:
                file.write("\n")


def _write_fixture(folder: Path) -> tuple[Path, Path, Path]:
    """Four scans (one without CSV) and their prediction CSVs; returns (annotations, appearances,
    csv dir)."""
    small = np.array([0.02, 0.01, -0.02])  # centers whose shift (|s ⊙ c| ≤ 0.03) changes no outcome
    a = _Scene(
        "scene0001_00", _matrix([1.5, -0.5, 0.2], _about("x", -90.0) * _about("y", 30.0), [1, 1, 1])
    )
    s = np.array([0.5, 0.8, 0.6])
    g1 = a.add("03001627", "chair_a", "__SYM_NONE", [0, 1, 0.4], _upright(10), s, small)
    g2 = a.add("03001627", "chair_a", "__SYM_NONE", [2, 1, 0.4], _upright(50), s, small)
    g3 = a.add("03001627", "chair_b", "__SYM_NONE", [4, 1, 0.4], _upright(90), s, small)
    t1 = a.add("04379243", "table_a", "__SYM_ROTATE_UP_4", [6, 1, 0.4], _upright(0), s, small)
    # 0.1 m from T1
    a.add("04379243", "table_a", "__SYM_ROTATE_UP_4", [6.1, 1, 0.4], _upright(0), s, small)
    b = a.add("02747177", "bin_a", "__SYM_ROTATE_UP_INF", [8, 1, 0.4], _upright(20), s, small)
    d = a.add(
        "03211117", "disp_a", "__SYM_NONE", [10, 1, 0.4], _upright(0), [0.5, 0.5, 0.5], [0.6, 0, 0]
    )
    x = a.add("02808440", "tub_x", "__SYM_NONE", [12, 1, 0.4], _upright(0), s, small)
    y = a.add("02808440", "tub_y", "__SYM_ROTATE_UP_2", [14, 1, 0.4], _upright(70), s, small)
    k1 = a.add("02933112", "cab_a", "__SYM_NONE", [16, 1, 0.4], _upright(15), s, small)
    a.add("02933112", "cab_a", "__SYM_NONE", [18, 1, 0.4], _upright(15), s, small)
    p = a.add("03928116", "piano_a", "__SYM_NONE", [20, 1, 0.4], _upright(5), s, small)
    a.add("03337140", "file_a", "__SYM_NONE", [22, 1, 0.4], _upright(5), s, small)

    def at(index, offset=(0, 0, 0), turn: Rotation | None = None, scale=1.0):
        t, rotation, size = a.poses[index]
        return np.asarray(offset) + t, rotation * (turn or Rotation.identity()), size * scale

    quaternion_k1 = a.poses[k1][1].as_quat(scalar_first=True)
    quaternion_k1_60 = (a.poses[k1][1] * _about("x", 60)).as_quat(scalar_first=True)
    rows_a = [
        _row("03001627", "chair_b", *at(g1)),  # fits G1: the class decides, not the CAD id
        _row("03001627", "chair_a", *at(g1, (5, 5, 5))),  # far: no fit, uses chair_a once
        _row(
            "03001627", "chair_a", *at(g2, (0.15, 0, 0), _about("y", 10))
        ),  # fits G2, chair_a used twice
        _row(
            "03001627", "chair_a", *at(g3)
        ),  # would fit G3, but chair_a appears twice only: skipped
        _row(
            "04379243", "table_a", *at(t1, (0.05, 0, 0), _about("y", 90))
        ),  # fits T1 and T2: T1 taken
        _row("04379243", "table_a", *at(t1, (-0.15, 0, 0))),  # fits only T1, taken: none (greedy)
        _row(
            "02747177", "bin_a", *at(b, (0, 0.1, 0), _about("y", 95))
        ),  # 5° to the nearest 10° sample
        _row("03211117", "disp_a", *at(d)),  # with center exact; without, 0.3 m off
        _row(
            "02808440", "tub_y", *at(x, turn=_about("y", 180))
        ),  # tub_y's sym (UP_2) makes 180° fit X
        _row(
            "02808440", "tub_z", *at(y, turn=_about("y", 180))
        ),  # tub_z not annotated: Y's sym (UP_2)
        _row(
            "02933112", "cab_a", at(k1)[0], 0.5 * quaternion_k1, at(k1)[2]
        ),  # |q| = 0.5: 120°, no fit
        _row(
            "02933112", "cab_a", at(k1)[0], 2.0 * quaternion_k1_60, at(k1)[2]
        ),  # dot 1.73 > 1 counts 0°
        _row("03337140", "file_a", *at(p)),  # at the piano, but only compared with file cabinets
        _row("03928116", "piano_a", *at(p, scale=1.15)),  # 15 % scale error fits
    ]

    # no CSV: ignored
    scan_b = _Scene("scene0002_00", _matrix([0, 0, 0], _about("x", -90.0), [1, 1, 1]))
    scan_b.add("03001627", "chair_a", "__SYM_NONE", [0, 0, 0], _upright(0), s, small)
    scan_b.add("04256520", "sofa_a", "__SYM_NONE", [2, 0, 0], _upright(0), s, small)

    c = _Scene(
        "scene0003_00",
        _matrix([-2.0, 3.0, 0.5], _about("x", -90.0) * _about("y", -75.0), [1.2] * 3),
    )
    sofa = c.add(
        "04256520", "sofa_a", "__SYM_NONE", [1, 2, 0.3], _upright(40), [1.2, 0.7, 0.8], small
    )
    shelf = c.add(
        "02871439", "shelf_a", "__SYM_NONE", [3, 2, 0.9], _upright(-20), [0.6, 1.5, 0.3], small
    )

    def at_c(index, scale=1.0):
        t, rotation, size = c.poses[index]
        return t, rotation, size * np.asarray(scale)

    rows_c = [
        _row("04256520", "sofa_z", *at_c(sofa)),  # not in cad_appearances (0 allowed): skipped
        _row("04256520", "sofa_a", *at_c(sofa, 1.25)),  # 25 % scale error: no fit
        _row("02871439", "shelf_a", *at_c(shelf, [1.3, 1.0, 0.8])),  # mean ratio 1.033: 3.3 %, fits
    ]

    scan_d = _Scene("scene0004_00", _matrix([0, 0, 0], _about("x", -90.0), [1, 1, 1]))  # empty CSV
    scan_d.add("03001627", "chair_c", "__SYM_NONE", [0, 0, 0], _upright(0), s, small)

    annotations, appearances = folder / "full_annotations.json", folder / "cad_appearances.json"
    annotations.write_text(json.dumps([scan.json() for scan in (a, scan_b, c, scan_d)]))
    appearances.write_text(
        json.dumps(
            {
                "scene0001_00": {
                    "03001627_chair_a": 2,
                    "03001627_chair_b": 1,
                    "04379243_table_a": 2,
                    "02747177_bin_a": 1,
                    "03211117_disp_a": 1,
                    "02808440_tub_x": 1,
                    "02808440_tub_y": 1,
                    "02808440_tub_z": 1,
                    "02933112_cab_a": 2,
                    "03928116_piano_a": 1,
                    "03337140_file_a": 1,
                },
                "scene0002_00": {"03001627_chair_a": 1, "04256520_sofa_a": 1},
                "scene0003_00": {"04256520_sofa_a": 1, "02871439_shelf_a": 1},
                "scene0004_00": {"03001627_chair_c": 1},
            }
        )
    )
    predictions = folder / "predictions"
    predictions.mkdir()
    _write_csv(predictions / "scene0001_00.csv", rows_a)
    _write_csv(predictions / "scene0003_00.csv", rows_c, blank_line_after=0)
    _write_csv(predictions / "scene0004_00.csv", [])
    return annotations, appearances, predictions


def _reference_benchmark(
    annotations: Path, appearances: Path, predictions: Path, use_center: bool = True
):
    """The benchmark's rules as a plain loop over the files: {class: (good, total)}."""
    counts = defaultdict(lambda: [0, 0])
    allowed = json.loads(appearances.read_text())
    for scan in json.loads(annotations.read_text()):
        path = predictions / f"{scan['id_scan']}.csv"
        if not path.exists():
            continue

        def matrix(trs):
            return _matrix(
                trs["translation"],
                Rotation.from_quat(trs["rotation"], scalar_first=True),
                trs["scale"],
            )

        ground_truth = []
        for model in scan["aligned_models"]:
            m = np.linalg.inv(matrix(scan["trs"])) @ matrix(model["trs"])
            if use_center:
                m = m @ _translate(-np.asarray(model["center"]))
            size = np.linalg.norm(m[:3, :3], axis=0)
            ground_truth.append((model, m[:3, 3], Rotation.from_matrix(m[:3, :3] / size), size))
            counts[NAMES.get(model["catid_cad"], "other")][1] += 1
        symmetry = {}
        for model in scan["aligned_models"]:
            symmetry.setdefault(f"{model['catid_cad']}_{model['id_cad']}", model["sym"])
        used, taken = defaultdict(int), set()
        with open(path, newline="") as file:
            for row in csv.reader(file):
                if not row:
                    continue
                key = f"{row[0]}_{row[1]}"
                if used[key] >= allowed.get(scan["id_scan"], {}).get(key, 0):
                    continue
                used[key] += 1
                values = np.array([float(v) for v in row[2:]])
                t, q, s = values[:3], values[3:7], values[7:]
                for j, (model, t_gt, r_gt, s_gt) in enumerate(ground_truth):
                    if j in taken or model["catid_cad"] != row[0]:
                        continue
                    m = STEPS[symmetry.get(key, model["sym"])]
                    errors = []
                    for k in range(m):
                        dot = abs(
                            q @ (r_gt * _about("y", 360.0 * k / m)).as_quat(scalar_first=True)
                        )
                        errors.append(0.0 if dot > 1 else math.degrees(2 * math.acos(dot)))
                    scale_error = 100 * abs(np.mean(s / s_gt) - 1)
                    if np.linalg.norm(t - t_gt) <= 0.2 and min(errors) <= 20 and scale_error <= 20:
                        taken.add(j)
                        counts[NAMES.get(model["catid_cad"], "other")][0] += 1
                        break
    return {name: tuple(value) for name, value in counts.items()}


def _counts(result) -> dict[str, tuple[int, int]]:
    return {
        name: (result.good[name], result.total[name]) for name in result.total if result.total[name]
    }


@pytest.fixture
def fixture_files(tmp_path):
    return _write_fixture(tmp_path)


@pytest.mark.parametrize(
    ("use_center", "expected"), [(True, EXPECTED_WITH_CENTER), (False, EXPECTED_WITHOUT_CENTER)]
)
def test_fixture_gives_the_accuracies_worked_out_by_hand(fixture_files, use_center, expected):
    assert _reference_benchmark(*fixture_files, use_center=use_center) == expected
    result = evaluate(*fixture_files, use_center=use_center)
    assert _counts(result) == expected
    summary = result.to_dict()
    good, total = sum(g for g, _ in expected.values()), sum(n for _, n in expected.values())
    assert summary["instance_average"] == pytest.approx(good / total)
    assert summary["class_average"] == pytest.approx(np.mean([g / n for g, n in expected.values()]))
    assert summary["per_class"]["chair"] == pytest.approx(0.5)


def test_command_prints_a_table_and_writes_json(fixture_files, tmp_path):
    annotations, appearances, predictions = fixture_files
    (predictions / "scene9999_00.csv").write_text("")  # a scene that is not annotated: ignored
    out = tmp_path / "result.json"
    command = [
        sys.executable,
        "-m",
        "metrics.scan2cad_benchmark",
        "--annotations",
        str(annotations),
        "--appearances",
        str(appearances),
        "--predictions",
        str(predictions),
        "--json",
        str(out),
    ]
    completed = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, check=True)
    assert "scene9999_00" in completed.stderr
    lines = completed.stdout.splitlines()
    assert lines[2].split() == ["bathtub", "2", "2", "100.0", "%"]
    assert next(line for line in lines if line.startswith("chair")).split() == [
        "chair",
        "2",
        "4",
        "50.0",
        "%",
    ]
    assert lines[-2].split() == ["class", "average", "66.7", "%"]
    assert lines[-1].split() == ["instance", "average", "10", "16", "62.5", "%"]
    summary = json.loads(out.read_text())
    assert summary["class_average"] == pytest.approx(6 / 9)
    assert summary["instance_average"] == pytest.approx(10 / 16)
    assert summary["per_class"]["display"] == 1.0 and summary["counts"]["sofa"] == {
        "good": 0,
        "total": 1,
    }


def test_random_scenes_match_the_reference_loop(tmp_path):
    rng = np.random.default_rng(0)
    catids = ["03001627", "04379243", "02747177", "02808440", "03928116"]
    symmetries = list(STEPS)
    scans, allowed = [], {}
    predictions = tmp_path / "predictions"
    predictions.mkdir()
    for i in range(6):
        scene = _Scene(
            f"scene{i:04d}_00",
            _matrix(rng.normal(size=3), Rotation.random(random_state=i), [1.1] * 3),
        )
        cads = [
            (catids[rng.integers(5)], f"cad{rng.integers(3)}", symmetries[rng.integers(4)])
            for _ in range(8)
        ]
        for j, (catid, id_cad, sym) in enumerate(cads):
            position = [j * 0.15, 0.0, 0.0]  # close together, so matching order matters
            scene.add(
                catid,
                id_cad,
                sym,
                position,
                Rotation.random(random_state=10 * i + j),
                rng.uniform(0.3, 1.0, 3),
                rng.normal(scale=0.1, size=3),
            )
        scans.append(scene.json())
        keys = [f"{catid}_{id_cad}" for catid, id_cad, _ in cads]
        allowed[scene.id_scan] = {key: keys.count(key) for key in keys}
        rows = []
        for _ in range(12):
            t, rotation, size = scene.poses[rng.integers(8)]
            catid, id_cad, _ = cads[rng.integers(8)]
            noise = Rotation.from_rotvec(rng.normal(scale=0.3, size=3))
            quaternion = (rotation * noise).as_quat(scalar_first=True) * rng.choice(
                [1.0, 1.0, 0.95, 1.5]
            )
            offset, resize = rng.normal(scale=0.1, size=3), rng.uniform(0.8, 1.2)
            rows.append(_row(catid, id_cad, t + offset, quaternion, size * resize))
        _write_csv(predictions / f"{scene.id_scan}.csv", rows)
    annotations, appearances = tmp_path / "annotations.json", tmp_path / "appearances.json"
    annotations.write_text(json.dumps(scans))
    appearances.write_text(json.dumps(allowed))
    for use_center in (True, False):
        expected = _reference_benchmark(annotations, appearances, predictions, use_center)
        assert 0 < sum(g for g, _ in expected.values()) < sum(n for _, n in expected.values())
        assert _counts(evaluate(annotations, appearances, predictions, use_center)) == expected


def _replace_line(path: Path, line: int, text: str) -> None:
    lines = path.read_text().splitlines()
    lines[line - 1] = text
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize(
    ("row", "message"),
    [
        ("03001627,chair_a,0,0,0,1,0,0,0,1,1", r"scene0001_00.csv, row 2: expected 12 fields"),
        ("03001627,chair_a,0,0,0,1,abc,0,0,1,1,1", r"row 2: field 'qx' = 'abc' is not a number"),
        (
            "catid,id_cad,tx,ty,tz,qw,qx,qy,qz,sx,sy,sz",
            r"row 2: field 'catid' = 'catid' .*\(the CSVs have no header",
        ),
        (
            "3001627,chair_a,0,0,0,1,0,0,0,1,1,1",
            r"row 2: field 'catid' = '3001627' is not an 8-digit synset id",
        ),
        ("03001627,chair_a,0,0,0,1,0,0,0,1,nan,1", r"row 2: field 'sy' = 'nan' is not finite"),
    ],
)
def test_malformed_csv_rows_are_named(fixture_files, row, message):
    annotations, appearances, predictions = fixture_files
    _replace_line(predictions / "scene0001_00.csv", 2, row)
    with pytest.raises(ValueError, match=message):
        evaluate(annotations, appearances, predictions)


def test_malformed_annotations_are_named(fixture_files, tmp_path):
    annotations, appearances, predictions = fixture_files
    data = json.loads(annotations.read_text())
    del data[0]["aligned_models"][3]["sym"]
    annotations.write_text(json.dumps(data))
    with pytest.raises(
        ValueError, match=r"scan 0 \(scene0001_00\): aligned model 3: missing field 'sym'"
    ):
        evaluate(annotations, appearances, predictions)
    data[0]["aligned_models"][3]["sym"] = "__SYM_ROTATE_UP_INF"
    data[2]["aligned_models"][1]["trs"]["rotation"] = [1.0, 0.0, 0.0]
    annotations.write_text(json.dumps(data))
    where = r"scan 2 \(scene0003_00\): aligned model 1.trs.rotation"
    with pytest.raises(ValueError, match=where + ": expected a list of 4 numbers"):
        evaluate(annotations, appearances, predictions)
    annotations.write_text(json.dumps(data)[:-20])
    with pytest.raises(ValueError, match=r"full_annotations.json: not valid JSON"):
        evaluate(annotations, appearances, predictions)

    appearances.write_text(json.dumps({"scene0001_00": {"03001627_chair_a": -1}}))
    with pytest.raises(
        ValueError, match=r"cad_appearances.json: scan scene0001_00, 03001627_chair_a: count must"
    ):
        load_appearances(appearances)
    with pytest.raises(FileNotFoundError, match="missing.json"):
        load_appearances(tmp_path / "missing.json")


def test_command_reports_errors_with_exit_status_2(fixture_files, tmp_path, capsys):
    annotations, appearances, _ = fixture_files
    status = main(
        [
            "--annotations",
            str(annotations),
            "--appearances",
            str(appearances),
            "--predictions",
            str(tmp_path / "nowhere"),
        ]
    )
    assert status == 2
    assert "error: prediction folder" in capsys.readouterr().err


# --- Files the reference script crashes on or scores 0 (decisions in the module docstring of
# metrics/scan2cad_benchmark.py and in docs/reliability.md).


def _arguments(annotations: Path, appearances: Path, predictions: Path) -> list[str]:
    return [
        "--annotations",
        str(annotations),
        "--appearances",
        str(appearances),
        "--predictions",
        str(predictions),
    ]


def test_a_scene_with_rows_but_no_appearances_entry_is_refused(fixture_files, tmp_path, capsys):
    """The reference stops with a KeyError on such a scene; before, it was scored 0 without a
    word."""
    annotations, appearances, predictions = fixture_files
    allowed = json.loads(appearances.read_text())
    del allowed["scene0003_00"]  # its CSV has rows
    appearances.write_text(json.dumps(allowed))
    with pytest.raises(
        ValueError,
        match=r"cad_appearances.json: no entry for 1 scenes that have prediction rows: "
        r"\['scene0003_00'\]",
    ):
        evaluate(annotations, appearances, predictions)
    out = tmp_path / "result.json"
    assert main([*_arguments(annotations, appearances, predictions), "--json", str(out)]) == 2
    captured = capsys.readouterr()
    assert "error:" in captured.err and "scene0003_00" in captured.err and captured.out == ""
    assert not out.exists()


def test_a_scene_with_an_empty_csv_needs_no_appearances_entry(fixture_files):
    """scene0004_00's CSV is empty: no row depends on the appearances; its chair counts as
    unmatched."""
    annotations, appearances, predictions = fixture_files
    allowed = json.loads(appearances.read_text())
    del allowed["scene0004_00"]
    appearances.write_text(json.dumps(allowed))
    assert _counts(evaluate(annotations, appearances, predictions)) == EXPECTED_WITH_CENTER


def test_nothing_to_evaluate_exits_non_zero(fixture_files, tmp_path, capsys):
    """An empty folder (or one with CSVs of unknown scenes only) used to exit 0 with null
    averages."""
    annotations, appearances, _ = fixture_files
    empty = tmp_path / "empty"
    empty.mkdir()
    out = tmp_path / "result.json"
    assert main([*_arguments(annotations, appearances, empty), "--json", str(out)]) == 2
    captured = capsys.readouterr()
    assert (
        "error: nothing to evaluate: no CSV in" in captured.err and "(0 .csv files" in captured.err
    )
    assert captured.out == "" and not out.exists()

    (empty / "scene9999_00.csv").write_text("03001627,chair_a,0,0,0,1,0,0,0,1,1,1\n")
    with (
        pytest.warns(UserWarning, match="scene9999_00"),
        pytest.raises(
            ValueError, match=r"nothing to evaluate: .*\(1 .csv files, 1 of them of scenes not in"
        ),
    ):
        evaluate(annotations, appearances, empty)

    bare = tmp_path / "bare.json"  # one annotated scene, with a CSV, but no ground truth
    scene = _Scene("scene0100_00", _matrix([0, 0, 0], _about("x", -90.0), [1, 1, 1]))
    bare.write_text(json.dumps([scene.json()]))
    (empty / "scene0100_00.csv").write_text("")
    with (
        pytest.warns(UserWarning),
        pytest.raises(ValueError, match="have no ground-truth alignments"),
    ):
        evaluate(bare, appearances, empty)


def _rewrite_with_spaces(path: Path, ids: bool, numbers: bool) -> int:
    """Rewrite a prediction CSV with a space after the commas before ids and/or numbers; returns the
    rows."""
    with open(path, newline="") as file:
        rows = [row for row in csv.reader(file) if row]
    lines = []
    for row in rows:
        catid, id_cad = (f" {row[0]} ", f" {row[1]}") if ids else (row[0], row[1])
        values = [f" {value}" if numbers else value for value in row[2:]]
        lines.append(",".join([catid, id_cad, *values]))
    path.write_text("\n".join(lines) + "\n")
    return len(rows)


def test_padded_ids_are_evaluated_stripped_with_a_warning_that_the_reference_skips_them(
    fixture_files,
):
    annotations, appearances, predictions = fixture_files
    padded_rows = sum(
        _rewrite_with_spaces(path, ids=True, numbers=True) for path in predictions.glob("*.csv")
    )
    assert padded_rows == 17
    # what the reference does with these files: the padded ids match no CAD model, every row is
    # skipped
    as_written = _reference_benchmark(annotations, appearances, predictions)
    assert sum(good for good, _ in as_written.values()) == 0
    with pytest.warns(
        UserWarning,
        match=r"17 prediction rows in 2 CSV files have whitespace around catid or "
        r"id_cad \(first: .*scene0001_00.csv, row 1\).*reference script",
    ):
        result = evaluate(annotations, appearances, predictions)
    assert _counts(result) == EXPECTED_WITH_CENTER


def test_padded_numbers_alone_are_read_as_the_reference_reads_them(fixture_files):
    annotations, appearances, predictions = fixture_files
    for path in predictions.glob("*.csv"):
        _rewrite_with_spaces(path, ids=False, numbers=True)
    assert _reference_benchmark(annotations, appearances, predictions) == EXPECTED_WITH_CENTER
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # the fixture's half quaternions
        warnings.filterwarnings("ignore", message=r"2 prediction rows have a pose")
        assert _counts(evaluate(annotations, appearances, predictions)) == EXPECTED_WITH_CENTER


def _scaled_pose_fields(
    path: Path, line: int, quaternion_factor: float = 1.0, scale_factor: float = 1.0
) -> None:
    fields = path.read_text().splitlines()[line - 1].split(",")
    fields[5:9] = [repr(float(v) * quaternion_factor) for v in fields[5:9]]
    fields[9:12] = [repr(float(v) * scale_factor) for v in fields[9:12]]
    _replace_line(path, line, ",".join(fields))


@pytest.mark.parametrize(
    ("quaternion_factor", "scale_factor", "problem"),
    [
        (2.0, 1.0, r"field 'rw, rx, ry, rz': quaternion of norm 2, not 1"),
        (0.0, 1.0, r"field 'rw, rx, ry, rz': zero quaternion"),
        (1.0, -1.0, r"field 'sx, sy, sz': scale .* has a component <= 0"),
    ],
)
def test_a_non_pose_is_scored_as_the_reference_does_with_a_warning_or_refused_when_strict(
    fixture_files, capsys, quaternion_factor, scale_factor, problem
):
    annotations, appearances, predictions = fixture_files
    _scaled_pose_fields(predictions / "scene0001_00.csv", 2, quaternion_factor, scale_factor)
    # the fixture holds 2 rows with a half-length quaternion already (the reference does not
    # normalise them)
    with pytest.warns(
        UserWarning,
        match=r"3 prediction rows have a pose the reference script scores as written "
        r"\(first: .*scene0001_00.csv, row 2: " + problem,
    ):
        result = evaluate(annotations, appearances, predictions)
    # the numbers stay
    assert _counts(result) == _reference_benchmark(annotations, appearances, predictions)
    with pytest.raises(
        ValueError, match=r"scene0001_00.csv, row 2: " + problem + r" \(--strict refuses"
    ):
        evaluate(annotations, appearances, predictions, strict=True)
    assert main([*_arguments(annotations, appearances, predictions), "--strict"]) == 2
    assert "--strict refuses such rows" in capsys.readouterr().err
