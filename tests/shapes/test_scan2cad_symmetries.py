"""Scan2CAD symmetry labels from a hand-made ``full_annotations.json`` in the real layout
(docs/data_formats.md)."""

import json

import pytest

from shapes.scan2cad_symmetries import load_symmetry_labels

CHAIR, TABLE = "03001627", "04379243"


def aligned(catid, id_cad, sym):
    """One ``aligned_models`` entry with every field the real file has."""
    return {
        "catid_cad": catid,
        "id_cad": id_cad,
        "sym": sym,
        "trs": {
            "translation": [1.0, 0.5, 2.0],
            "rotation": [1.0, 0.0, 0.0, 0.0],
            "scale": [0.4, 0.5, 0.4],
        },
        "bbox": [0.3, 0.5, 0.3],
        "center": [0.0, 0.02, -0.01],
        "keypoints_scan": {"n_keypoints": 1, "position": [1.0, 0.5, 2.0]},
        "keypoints_cad": {"n_keypoints": 1, "position": [0.0, 0.0, 0.0]},
    }


def scan(id_scan, models):
    return {
        "id_scan": id_scan,
        "id_alignment": 0,
        "n_aligned_models": len(models),
        "trs": {
            "translation": [0.0, 0.0, 0.0],
            "rotation": [0.707107, -0.707107, 0.0, 0.0],
            "scale": [1.0, 1.0, 1.0],
        },
        "aligned_models": models,
    }


def write(tmp_path, scans):
    path = tmp_path / "full_annotations.json"
    path.write_text(json.dumps(scans))
    return path


def test_labels_of_one_synset_across_scans(tmp_path):
    path = write(
        tmp_path,
        [
            scan(
                "scene0000_00",
                [aligned(CHAIR, "a1", "__SYM_NONE"), aligned(TABLE, "t1", "__SYM_ROTATE_UP_4")],
            ),
            scan(
                "scene0001_00",
                [aligned(CHAIR, "a2", "__SYM_ROTATE_UP_INF"), aligned(CHAIR, "a1", "__SYM_NONE")],
            ),
            scan("scene0002_00", []),
        ],
    )
    assert load_symmetry_labels(path, CHAIR) == {"a1": "__SYM_NONE", "a2": "__SYM_ROTATE_UP_INF"}
    assert load_symmetry_labels(path, TABLE) == {"t1": "__SYM_ROTATE_UP_4"}
    assert load_symmetry_labels(path, "02933112") == {}


def test_bad_files_name_the_file_scan_and_field(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.json"):
        load_symmetry_labels(tmp_path / "missing.json", CHAIR)
    broken = tmp_path / "broken.json"
    broken.write_text("[{")
    with pytest.raises(ValueError, match="broken.json: not valid JSON"):
        load_symmetry_labels(broken, CHAIR)
    unknown = write(tmp_path, [scan("scene0000_00", [aligned(CHAIR, "a1", "__SYM_ROTATE_UP_3")])])
    with pytest.raises(ValueError, match=r"scene0000_00\), aligned model 0\.sym: unknown symmetry"):
        load_symmetry_labels(unknown, CHAIR)
    model = aligned(CHAIR, "a1", "__SYM_NONE")
    del model["id_cad"]
    with pytest.raises(ValueError, match="'id_cad'"):
        load_symmetry_labels(write(tmp_path, [scan("scene0000_00", [model])]), CHAIR)
    conflict = write(
        tmp_path,
        [
            scan("s0", [aligned(CHAIR, "a1", "__SYM_NONE")]),
            scan("s1", [aligned(CHAIR, "a1", "__SYM_ROTATE_UP_2")]),
        ],
    )
    with pytest.raises(
        ValueError, match=r"scan 1 \(s1\).*model a1, but .*scan 0 \(s0\).*'__SYM_NONE'"
    ):
        load_symmetry_labels(conflict, CHAIR)
    with pytest.raises(ValueError, match="aligned_models"):
        load_symmetry_labels(write(tmp_path, [{"id_scan": "s0"}]), CHAIR)
