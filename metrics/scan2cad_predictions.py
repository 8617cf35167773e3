"""Estimates as the Scan2CAD benchmark's prediction CSVs (read by ``metrics.scan2cad_benchmark``).

An estimate is one :class:`AlignmentPrediction`: the 4×4 affine ``raw_to_scan`` that carries the raw
ShapeNet ``model_normalized.obj`` vertices into ScanNet scan coordinates (metres). The benchmark
compares a row with the decomposition of one of two ground truths
(``metrics.scan2cad_benchmark.ground_truth_poses``):

- with ``center`` (the reference script's convention): ``inv(M_scan) · M_model ·
  Translate(−center)``;
- without (``--no-center``): ``inv(M_scan) · M_model``, which *is* the ground-truth ``raw_to_scan``.

So a row is the decomposition of ``raw_to_scan · Translate(−center)`` or of ``raw_to_scan`` itself:
translation = last column, scale = column norms of the linear part ``A``, rotation = ``A`` with its
columns divided by their norms, as a unit quaternion ``(w, x, y, z)`` with ``w ≥ 0``
(``geometry.rotations.matrix_to_quaternion``, as the ground truth). The linear part is the same in
both conventions; the translations differ by ``A · center``, which is why a file written for one
convention scores differently in the other.

The estimator's poses are of the framework's canonical mesh ``x_canonical = (x_raw − center) ·
scale_factor`` (``shapes/shapenet.py``); :func:`raw_to_scan_from_canonical` turns one into
``raw_to_scan``.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import torch

from geometry.rotations import matrix_to_quaternion
from geometry.transforms import decompose_sim3, sim3_matrix
from metrics.scan2cad_io import _SYNSET

ORTHONORMAL_TOLERANCE = 1e-4
"""Largest ``|Rᵀ R − I|`` entry accepted for the rotation of a linear part ``R · diag(s)``: loose
enough for poses estimated in float32, tight enough to refuse a shear."""


@dataclass(frozen=True)
class AlignmentPrediction:
    """One estimated CAD alignment of scene ``id_scan``.

    Attributes:
        id_scan: the ScanNet scene, e.g. ``"scene0011_00"`` (the CSV's name).
        catid: 8-digit ShapeNet synset id, leading zero kept (``"02933112"``).
        id_cad: the ShapeNet model id.
        raw_to_scan: (4, 4) float64 affine map of raw ``model_normalized`` vertices to scan
            coordinates, linear part ``R · diag(s)`` (R a rotation, s > 0).
        center: (3,) the CAD model's Scan2CAD ``center`` (raw ``model_normalized`` coordinates).
    """

    id_scan: str
    catid: str
    id_cad: str
    raw_to_scan: torch.Tensor
    center: torch.Tensor


def _where(prediction: AlignmentPrediction, row: int | None) -> str:
    at = f", row {row}" if row is not None else ""
    return f"scene {prediction.id_scan}{at} ({prediction.catid}_{prediction.id_cad})"


def _checked_matrix(prediction: AlignmentPrediction, where: str) -> torch.Tensor:
    """``raw_to_scan`` as float64 after checking ids, shapes, finiteness and the ``R · diag(s)``
    form."""
    if not _SYNSET.fullmatch(prediction.catid):
        raise ValueError(f"{where}: catid {prediction.catid!r} is not an 8-digit synset id string")
    id_cad = prediction.id_cad
    if not id_cad or id_cad != id_cad.strip() or any(character in id_cad for character in ',"\n\r'):
        raise ValueError(
            f"{where}: id_cad {id_cad!r} is empty, padded with spaces, or has a comma, quote or "
            "newline"
        )
    matrix = torch.as_tensor(prediction.raw_to_scan, dtype=torch.float64)
    center = torch.as_tensor(prediction.center, dtype=torch.float64)
    if matrix.shape != (4, 4) or center.shape != (3,):
        raise ValueError(
            f"{where}: raw_to_scan must be (4, 4) and center (3,), got {tuple(matrix.shape)} and "
            f"{tuple(center.shape)}"
        )
    if not (torch.isfinite(matrix).all() and torch.isfinite(center).all()):
        raise ValueError(f"{where}: raw_to_scan or center contains NaN or inf")
    if not torch.equal(matrix[3], torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=torch.float64)):
        raise ValueError(
            f"{where}: raw_to_scan's last row must be [0, 0, 0, 1], got {matrix[3].tolist()}"
        )
    rotation, scale, _ = decompose_sim3(matrix)
    if (scale <= 0).any():
        raise ValueError(
            f"{where}: raw_to_scan has a zero column in its linear part (scale {scale.tolist()})"
        )
    error = (rotation.T @ rotation - torch.eye(3, dtype=torch.float64)).abs().max()
    if error > ORTHONORMAL_TOLERANCE or torch.linalg.det(rotation) < 0:
        raise ValueError(
            f"{where}: raw_to_scan's linear part is not a rotation times a positive diagonal scale "
            f"(|RᵀR − I| = {float(error):.2g}, det R = {float(torch.linalg.det(rotation)):.3g})"
        )
    return matrix


def prediction_row(
    prediction: AlignmentPrediction, use_center: bool, row: int | None = None
) -> tuple:
    """The CSV row ``(catid, id_cad, tx, ty, tz, qw, qx, qy, qz, sx, sy, sz)`` of one prediction.

    Decomposes ``raw_to_scan · Translate(−center)`` (``use_center``) or ``raw_to_scan`` (module
    docstring); ids as strings, numbers as Python floats, in ``metrics.scan2cad_io.CSV_FIELDS``
    order.

    Raises:
        ValueError: naming the scene (and ``row`` when given) for a malformed catid / id_cad, a
            non-finite or non-affine matrix, or a linear part that is not ``R · diag(s)`` with s >
            0.
    """
    matrix = _checked_matrix(prediction, _where(prediction, row))
    if use_center:
        center = torch.as_tensor(prediction.center, dtype=torch.float64)
        matrix = matrix.clone()
        matrix[:3, 3] -= matrix[:3, :3] @ center
    rotation, scale, translation = decompose_sim3(matrix)
    quaternion = matrix_to_quaternion(rotation)
    values = (*translation.tolist(), *quaternion.tolist(), *scale.tolist())
    return (prediction.catid, prediction.id_cad, *values)


def _csv_line(fields: tuple) -> str:
    return ",".join([fields[0], fields[1], *(repr(float(value)) for value in fields[2:])]) + "\n"


def write_prediction_csvs(
    predictions: Iterable[AlignmentPrediction], out_dir: str | Path, use_center: bool
) -> list[Path]:
    """Write ``out_dir/<id_scan>.csv`` for every scene of ``predictions``; returns the paths
    written.

    No header; one row per prediction, in the given order within each scene; numbers as ``repr`` of
    float64 (shortest text that reads back exactly). All rows are checked before any file is
    written, and each file is written to ``<id_scan>.csv.tmp`` and renamed over ``<id_scan>.csv``
    (the benchmark reads ``*.csv`` only): a refused row writes nothing, and an interrupted write
    leaves each file either as it was or complete, never half-written. Files of other scenes already
    in ``out_dir`` are left alone: use an empty folder per run, since the benchmark scores every CSV
    in it.

    Raises:
        ValueError: naming the scene and its 1-based row, from :func:`prediction_row`.
    """
    out_dir = Path(out_dir)
    scenes: dict[str, list[str]] = {}
    for prediction in predictions:
        if not prediction.id_scan or Path(prediction.id_scan).name != prediction.id_scan:
            raise ValueError(f"id_scan {prediction.id_scan!r} is not a plain file name")
        lines = scenes.setdefault(prediction.id_scan, [])
        lines.append(_csv_line(prediction_row(prediction, use_center, row=len(lines) + 1)))
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for id_scan, lines in scenes.items():
        path = out_dir / f"{id_scan}.csv"
        temporary = path.with_name(path.name + ".tmp")
        try:
            with open(temporary, "w", newline="") as file:
                file.write("".join(lines))
                file.flush()
                os.fsync(file.fileno())
            os.replace(temporary, path)
        except BaseException:
            temporary.unlink(missing_ok=True)
            raise
        paths.append(path)
    return paths


def raw_to_scan_from_canonical(
    rotation: torch.Tensor,
    scale: torch.Tensor,
    translation: torch.Tensor,
    center: torch.Tensor,
    scale_factor: float,
) -> torch.Tensor:
    """``raw_to_scan`` of a pose of the framework's canonical mesh.

    The canonical mesh is ``x_canonical = (x_raw − center) · scale_factor``
    (``ShapeNetModel.center`` and ``.scale_factor`` of ``shapes/shapenet.py``) and the pose maps it
    by ``x_scan = R (s ⊙ x_canonical) + t``, so ``raw_to_scan = [R·diag(s) | t] · diag(scale_factor,
    scale_factor, scale_factor, 1) · Translate(−center)``.

    Args:
        rotation: (3, 3) R, object to scan. scale: (3,) s > 0. translation: (3,) t in metres.
        center: (3,) bbox centre of the raw mesh. scale_factor: the canonical mesh's factor (≈ 1).

    Returns:
        (4, 4) float64.

    Example:
        >>> center = torch.tensor([0.0, 0.5, 0])
        >>> m = raw_to_scan_from_canonical(torch.eye(3), torch.full((3,), 2.0),
        ...                                torch.tensor([1.0, 0, 0]), center, 1.0)
        >>> (m[:3, :3] @ center.double() + m[:3, 3]).tolist()  # center → t
        [1.0, 0.0, 0.0]
    """
    if not scale_factor > 0:
        raise ValueError(f"scale_factor must be positive, got {scale_factor}")
    rotation, scale, translation, center = (
        torch.as_tensor(x, dtype=torch.float64) for x in (rotation, scale, translation, center)
    )
    shapes = [tuple(x.shape) for x in (rotation, scale, translation, center)]
    if shapes != [(3, 3), (3,), (3,), (3,)]:
        raise ValueError(
            f"expected rotation (3, 3), scale, translation and center (3,), got {shapes}"
        )
    pose = sim3_matrix(rotation, scale * scale_factor, translation)
    pose[:3, 3] -= pose[:3, :3] @ center
    return pose
