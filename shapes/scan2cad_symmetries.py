"""Scan2CAD's symmetry labels of ShapeNet models, read from ``full_annotations.json``
(docs/data_formats.md).

Each aligned model of each scan carries ``catid_cad`` (8-digit synset string), ``id_cad`` (the
ShapeNet model id) and ``sym`` (one of :data:`geometry.rotations.SYMMETRY_LABELS`). The label
belongs to the CAD model, so every appearance of a model must agree. Only these three fields are
read; the benchmark's full reader is :mod:`metrics.scan2cad_io`.
"""

from __future__ import annotations

import json
from pathlib import Path

from geometry.rotations import SYMMETRY_LABELS


def load_symmetry_labels(path: str | Path, synset_id: str) -> dict[str, str]:
    """``{id_cad: sym}`` of the models of ``synset_id`` that Scan2CAD aligns anywhere.

    Raises:
        FileNotFoundError: naming the file if it is missing.
        ValueError: naming the file, scan, model and field of anything malformed, an unknown label,
            or a model labelled differently in two places.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"Scan2CAD annotations not found: {path}")
    try:
        scans = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise ValueError(f"{path}: not valid JSON ({error})") from error
    if not isinstance(scans, list):
        raise ValueError(f"{path}: expected a list of scans, got {type(scans).__name__}")
    labels: dict[str, tuple[str, str]] = {}  # id_cad -> (sym, where it was first seen)
    for i, scan in enumerate(scans):
        models = scan.get("aligned_models") if isinstance(scan, dict) else None
        if not isinstance(models, list):
            raise ValueError(f"{path}: scan {i}: missing or malformed field 'aligned_models'")
        for j, model in enumerate(models):
            where = f"{path}: scan {i} ({scan.get('id_scan', '?')}), aligned model {j}"
            fields = {
                name: model.get(name) if isinstance(model, dict) else None
                for name in ("catid_cad", "id_cad", "sym")
            }
            for name, value in fields.items():
                if not isinstance(value, str):
                    raise ValueError(f"{where}: missing or non-string field {name!r} ({value!r})")
            if fields["catid_cad"] != synset_id:
                continue
            if fields["sym"] not in SYMMETRY_LABELS:
                raise ValueError(
                    f"{where}.sym: unknown symmetry {fields['sym']!r}; expected one of "
                    f"{SYMMETRY_LABELS}"
                )
            seen = labels.setdefault(fields["id_cad"], (fields["sym"], where))
            if seen[0] != fields["sym"]:
                raise ValueError(
                    f"{where}.sym: {fields['sym']!r} for model {fields['id_cad']}, but {seen[1]} "
                    f"labels it {seen[0]!r}"
                )
    return {id_cad: sym for id_cad, (sym, _) in labels.items()}
