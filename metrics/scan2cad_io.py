"""Reading the Scan2CAD benchmark's files, with errors that name the file, the entry and the field.

- ``full_annotations.json``: a list of scans ``{id_scan, trs, aligned_models: [{catid_cad, id_cad,
  trs, sym, center, ...}]}``; ``trs = {translation: [3], rotation: [qw, qx, qy, qz], scale: [3]}``
  and ``M(trs) = T · R · S`` (the quaternion is normalised, as a rotation).
- ``cad_appearances.json``: ``{id_scan: {"<catid>_<id_cad>": count}}``.
- Prediction CSVs ``<id_scan>.csv``: no header, one alignment a row,
  ``catid, id_cad, tx, ty, tz, qw, qx, qy, qz, sx, sy, sz`` in scan coordinates. Blank lines are
  skipped; the quaternion is kept exactly as written (the benchmark does not normalise it).
  Whitespace around a field is stripped. For the numbers that is what the reference script does too
  (numpy reads ``" 0.5"`` as 0.5); for ``catid`` and ``id_cad`` it is not (the reference compares
  them as written, so a padded row matches no CAD model and is skipped): such rows are flagged
  (``PredictedAlignment.ids_padded``) and ``metrics.scan2cad_benchmark.evaluate`` warns about them.

Synset ids are kept as strings; one that is not 8 digits is an error (a lost leading zero would
otherwise silently never match).
"""

from __future__ import annotations

import csv
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from geometry.rotations import SYMMETRY_LABELS, quaternion_to_matrix

CSV_FIELDS = ("catid", "id_cad", "tx", "ty", "tz", "qw", "qx", "qy", "qz", "sx", "sy", "sz")
_SYNSET = re.compile(r"\d{8}")


@dataclass(frozen=True)
class AnnotatedModel:
    """One ground-truth CAD alignment: ``trs`` (10,) ``(t, q, s)`` CAD → world, ``center`` (3,) in
    the CAD frame."""

    catid: str
    id_cad: str
    sym: str
    trs: torch.Tensor
    center: torch.Tensor

    @property
    def key(self) -> str:
        """``"<catid>_<id_cad>"``, the key of ``cad_appearances.json``."""
        return f"{self.catid}_{self.id_cad}"


@dataclass(frozen=True)
class AnnotatedScan:
    """One scan: ``trs`` (10,) ``(t, q, s)`` maps scan coordinates to the annotation world; its
    CADs."""

    id_scan: str
    trs: torch.Tensor
    models: tuple[AnnotatedModel, ...]


@dataclass(frozen=True)
class PredictedAlignment:
    """One prediction row: translation (3,), quaternion (4,) as written, scale (3,); ``row`` is
    1-based.

    ``catid`` and ``id_cad`` are stripped of surrounding whitespace; ``ids_padded`` says whether
    either had some in the file (the reference script would not strip it: module docstring)."""

    catid: str
    id_cad: str
    translation: torch.Tensor
    quaternion: torch.Tensor
    scale: torch.Tensor
    row: int
    ids_padded: bool = False

    @property
    def key(self) -> str:
        """``"<catid>_<id_cad>"``, the key of ``cad_appearances.json``."""
        return f"{self.catid}_{self.id_cad}"


def _load_json(path: Path) -> Any:
    try:
        with open(path) as file:
            return json.load(file)
    except json.JSONDecodeError as error:
        raise ValueError(f"{path}: not valid JSON ({error})") from error


def _field(entry: Any, key: str, where: str) -> Any:
    if not isinstance(entry, dict):
        raise ValueError(f"{where}: expected an object, got {type(entry).__name__}")
    if key not in entry:
        raise ValueError(f"{where}: missing field {key!r}")
    return entry[key]


def _numbers(value: Any, length: int, where: str) -> torch.Tensor:
    """A (length,) float64 tensor of finite numbers, or a ``ValueError`` naming ``where``."""
    if (
        not isinstance(value, list)
        or len(value) != length
        or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value)
    ):
        raise ValueError(f"{where}: expected a list of {length} numbers, got {value!r}")
    if not all(math.isfinite(x) for x in value):
        raise ValueError(f"{where}: contains NaN or inf: {value!r}")
    return torch.tensor(value, dtype=torch.float64)


def _trs_parameters(trs: Any, where: str, positive_scale: bool = False) -> torch.Tensor:
    """A checked Scan2CAD ``trs`` object as (10,) float64 ``(tx, ty, tz, qw, qx, qy, qz, sx, sy,
    sz)``.

    Raises:
        ValueError: naming ``where`` for missing fields, wrong lengths, NaN/inf, a zero quaternion,
            a zero scale, or with ``positive_scale`` a scale that is not positive.
    """
    translation = _numbers(_field(trs, "translation", where), 3, f"{where}.translation")
    quaternion = _numbers(_field(trs, "rotation", where), 4, f"{where}.rotation")
    scale = _numbers(_field(trs, "scale", where), 3, f"{where}.scale")
    if torch.linalg.vector_norm(quaternion) < 1e-8:
        raise ValueError(f"{where}.rotation: zero quaternion")
    if (scale <= 0).any() if positive_scale else (scale == 0).any():
        raise ValueError(
            f"{where}.scale: {'non-positive' if positive_scale else 'zero'} scale {scale.tolist()}"
        )
    return torch.cat([translation, quaternion, scale])


def trs_matrices(parameters: torch.Tensor) -> torch.Tensor:
    """``M(trs) = T · R · S`` (K, 4, 4) of (K, 10) ``(t, q, s)`` parameters; the quaternion is
    normalised."""
    matrices = torch.eye(4, dtype=parameters.dtype).repeat(len(parameters), 1, 1)
    matrices[:, :3, :3] = quaternion_to_matrix(parameters[:, 3:7]) * parameters[:, None, 7:]
    matrices[:, :3, 3] = parameters[:, :3]
    return matrices


def _annotated_model(entry: Any, where: str) -> AnnotatedModel:
    catid = _field(entry, "catid_cad", where)
    if not isinstance(catid, str) or not _SYNSET.fullmatch(catid):
        raise ValueError(f"{where}.catid_cad: expected an 8-digit synset id string, got {catid!r}")
    sym = _field(entry, "sym", where)
    if sym not in SYMMETRY_LABELS:
        raise ValueError(
            f"{where}.sym: unknown symmetry {sym!r}; expected one of {SYMMETRY_LABELS}"
        )
    return AnnotatedModel(
        catid=catid,
        id_cad=str(_field(entry, "id_cad", where)),
        sym=sym,
        trs=_trs_parameters(_field(entry, "trs", where), f"{where}.trs", positive_scale=True),
        center=_numbers(_field(entry, "center", where), 3, f"{where}.center"),
    )


def load_annotations(path: str | Path) -> dict[str, AnnotatedScan]:
    """Scans of ``full_annotations.json`` by ``id_scan``, in file order.

    Raises:
        FileNotFoundError: if the file is missing.
        ValueError: naming the file, scan and field of anything malformed, or a repeated
            ``id_scan``.
    """
    path = Path(path)
    data = _load_json(path)
    if not isinstance(data, list):
        raise ValueError(f"{path}: expected a list of scans, got {type(data).__name__}")
    scans: dict[str, AnnotatedScan] = {}
    for i, entry in enumerate(data):
        id_scan = _field(entry, "id_scan", f"{path}: scan {i}")
        where = f"{path}: scan {i} ({id_scan})"
        if id_scan in scans:
            raise ValueError(f"{where}: id_scan appears twice")
        models = _field(entry, "aligned_models", where)
        if not isinstance(models, list):
            raise ValueError(
                f"{where}.aligned_models: expected a list, got {type(models).__name__}"
            )
        scans[id_scan] = AnnotatedScan(
            id_scan=id_scan,
            trs=_trs_parameters(_field(entry, "trs", where), f"{where}.trs"),
            models=tuple(
                _annotated_model(m, f"{where}: aligned model {j}") for j, m in enumerate(models)
            ),
        )
    return scans


def load_appearances(path: str | Path) -> dict[str, dict[str, int]]:
    """``cad_appearances.json``: ``{id_scan: {"<catid>_<id_cad>": count}}``, counts checked ≥ 0."""
    path = Path(path)
    data = _load_json(path)
    if not isinstance(data, dict):
        raise ValueError(
            f"{path}: expected an object {{id_scan: {{key: count}}}}, got {type(data).__name__}"
        )
    for id_scan, counts in data.items():
        if not isinstance(counts, dict):
            raise ValueError(
                f"{path}: scan {id_scan}: expected an object of counts, got {counts!r}"
            )
        for key, count in counts.items():
            if not isinstance(count, int) or isinstance(count, bool) or count < 0:
                raise ValueError(
                    f"{path}: scan {id_scan}, {key}: count must be an integer >= 0, got {count!r}"
                )
    return data


def _parse_row(fields: list[str], path: Path, row: int) -> PredictedAlignment:
    where = f"{path}, row {row}"
    if len(fields) != len(CSV_FIELDS):
        raise ValueError(
            f"{where}: expected {len(CSV_FIELDS)} fields ({', '.join(CSV_FIELDS)}), got "
            f"{len(fields)}"
        )
    ids_padded = any(field != field.strip() for field in fields[:2])
    fields = [field.strip() for field in fields]
    catid, id_cad = fields[0], fields[1]
    if not _SYNSET.fullmatch(catid):
        hint = "a lost leading zero?" if catid.isdigit() else "the CSVs have no header row"
        raise ValueError(f"{where}: field 'catid' = {catid!r} is not an 8-digit synset id ({hint})")
    if not id_cad:
        raise ValueError(f"{where}: field 'id_cad' is empty")
    values = []
    for name, text in zip(CSV_FIELDS[2:], fields[2:], strict=True):
        try:
            value = float(text)
        except ValueError:
            raise ValueError(f"{where}: field {name!r} = {text!r} is not a number") from None
        if not math.isfinite(value):
            raise ValueError(f"{where}: field {name!r} = {text!r} is not finite")
        values.append(value)
    pose = torch.tensor(values, dtype=torch.float64)
    return PredictedAlignment(catid, id_cad, pose[:3], pose[3:7], pose[7:], row, ids_padded)


def read_predictions(path: str | Path) -> list[PredictedAlignment]:
    """The rows of one prediction CSV in file order (blank lines skipped; ``row`` = line number;
    fields stripped, ``ids_padded`` set where ``catid`` or ``id_cad`` had surrounding
    whitespace)."""
    path = Path(path)
    with open(path, newline="") as file:
        reader = csv.reader(file)
        return [_parse_row(fields, path, reader.line_num) for fields in reader if fields]
