"""The official Scan2CAD benchmark evaluation, as a command and a function.

    python -m metrics.scan2cad_benchmark --annotations full_annotations.json \\
        --appearances cad_appearances.json --predictions DIR [--json OUT.json] [--no-center]

What it computes (the reference script's behaviour, docs/data_formats.md):

- Only scenes of the annotations with a ``DIR/<id_scan>.csv`` count (all their ground-truth models);
  the others are ignored. CSVs of scenes not in the annotations are ignored with a warning. Where
  this departs from the reference (files it crashes on or scores 0), see the end of this docstring.
- Rows are taken in file order. A row whose ``<catid>_<id_cad>`` has already been used as often as
  the scene's ``cad_appearances`` allow (0 if absent) is skipped; every row not skipped uses one
  appearance, whether it fits or not.
- A row is compared with the scene's remaining ground-truth models of the **same catid** (the CAD id
  need not match), in annotation order; the first that fits is counted and removed (greedy first
  fit).
- Ground truth in scan coordinates: ``decompose(inv(M_scan) · T · R · S · Translate(−center))``,
  translation = last column, scale = column norms, rotation = columns / norms. ``--no-center``
  (``use_center=False``) drops ``Translate(−center)``, the convention of most later papers; the two
  give different numbers on the same predictions.
- Fits when ``‖t − t_gt‖ ≤ 0.2`` m, the rotation error of
  :func:`~metrics.functional.alignment.scan2cad_rotation_error` ≤ 20° (unnormalised quaternions, an
  acos domain error counts as 0°, 36 samples for ``__SYM_ROTATE_UP_INF``) and
  ``100 · |mean(s / s_gt) − 1| ≤ 20``.
- The symmetry is the **predicted** CAD model's: the ``sym`` of the first ground-truth model in the
  scene with the row's ``(catid, id_cad)``. Such a model always exists for a consistent pair of
  files (a row is only evaluated when the scene's ``cad_appearances`` list its CAD, and the
  appearances are counted from the annotations); where it does not, the ``sym`` of the ground-truth
  model being compared is used, since that is the object the prediction claims to align.
  ``__SYM_NONE`` is never assumed.
- Instance average = Σ fits / Σ ground truth; class average = mean of the per-class accuracies over
  the classes with ground truth, ``"other"`` included. The JSON holds fractions; the table percent.

Where the reference script crashes or silently scores a file as 0, this module decides as follows
(``docs/reliability.md``):

- **A scene with prediction rows but no entry in ``cad_appearances.json``** is refused:
  ``ValueError`` naming the appearances file and the scenes (the command exits 2). The reference
  stops with a ``KeyError`` there; scoring its ground truth as unmatched would give a number that no
  run of the reference can give, and the likely cause is a pair of files from different releases. A
  scene whose CSV has no rows needs no appearances and is scored (all its ground truth unmatched),
  as in the reference.
- **Nothing to evaluate** (no CSV of an annotated scene in the folder, e.g. an empty folder, or only
  scenes without ground truth) is refused: ``ValueError`` (exit 2) instead of null averages. The
  reference divides by zero there.
- **Whitespace around ``catid`` / ``id_cad``** (``03001627, chair_a, ...``): the fields are stripped
  and the rows evaluated, with a warning that counts them and names the first, because the reference
  compares the fields as written: for it such rows match no CAD model of ``cad_appearances`` and are
  skipped, so it scores them as misses (a file padded throughout scores 0 %). Whitespace around the
  numbers changes nothing (the reference's numpy conversion accepts it too).
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import torch

from geometry.rotations import matrix_to_quaternion
from metrics.functional.alignment import (
    SCAN2CAD_CLASS_NAMES,
    SCAN2CAD_THRESHOLDS,
    AlignmentThresholds,
    accuracy_from_counts,
    scan2cad_class,
    scan2cad_rotation_error,
)
from metrics.functional.scale import scale_error
from metrics.functional.translation import translation_error
from metrics.scan2cad_io import (
    AnnotatedScan,
    PredictedAlignment,
    load_annotations,
    load_appearances,
    read_predictions,
    trs_matrices,
)


@dataclass(frozen=True)
class GroundTruthPoses:
    """The decomposed ground truth of one scan's K models in scan coordinates."""

    translation: torch.Tensor  # (K, 3)
    quaternion: torch.Tensor  # (K, 4), (w, x, y, z)
    scale: torch.Tensor  # (K, 3)


@dataclass(frozen=True)
class BenchmarkResult:
    """Fitting (``good``) and ground-truth (``total``) alignments per class name."""

    good: dict[str, int]
    total: dict[str, int]
    use_center: bool
    thresholds: AlignmentThresholds

    def accuracies(self) -> dict[str, torch.Tensor]:
        """``accuracy_from_counts`` of the counts, in ``SCAN2CAD_CLASS_NAMES`` order."""
        return accuracy_from_counts(
            torch.tensor([self.good[name] for name in SCAN2CAD_CLASS_NAMES]),
            torch.tensor([self.total[name] for name in SCAN2CAD_CLASS_NAMES]),
        )

    def to_dict(self) -> dict:
        """JSON-ready: ``class_average``, ``instance_average``, ``per_class`` (fractions, ``None``
        where a class has no ground truth), ``counts``, ``convention`` and ``thresholds``."""
        accuracy = self.accuracies()

        def number(value: torch.Tensor) -> float | None:
            return None if value.isnan() else float(value)

        return {
            "class_average": number(accuracy["class_average"]),
            "instance_average": number(accuracy["instance_average"]),
            "per_class": {
                name: number(value)
                for name, value in zip(SCAN2CAD_CLASS_NAMES, accuracy["per_class"], strict=True)
            },
            "counts": {
                name: {"good": self.good[name], "total": self.total[name]}
                for name in SCAN2CAD_CLASS_NAMES
            },
            "convention": "scan2cad (with center)" if self.use_center else "no center",
            "thresholds": {
                "translation_m": self.thresholds.translation,
                "rotation_deg": self.thresholds.rotation,
                "scale_percent": self.thresholds.scale,
            },
        }

    def table(self) -> str:
        """A readable table of the result, accuracies in percent."""
        accuracy = self.accuracies()

        def percent(value: torch.Tensor) -> str:
            return "-" if value.isnan() else f"{100 * float(value):.1f} %"

        t = self.thresholds
        lines = [
            f"Scan2CAD alignment accuracy (t <= {t.translation} m, r <= {t.rotation} deg, s <= "
            f"{t.scale} %), ground truth {'with' if self.use_center else 'without'} center",
            f"{'class':<18}{'good':>6}{'total':>7}{'accuracy':>11}",
        ]
        for name, value in zip(SCAN2CAD_CLASS_NAMES, accuracy["per_class"], strict=True):
            lines.append(f"{name:<18}{self.good[name]:>6}{self.total[name]:>7}{percent(value):>11}")
        lines.append(f"{'class average':<31}{percent(accuracy['class_average']):>11}")
        good, total = sum(self.good.values()), sum(self.total.values())
        lines.append(
            f"{'instance average':<18}{good:>6}{total:>7}"
            f"{percent(accuracy['instance_average']):>11}"
        )
        return "\n".join(lines)


def ground_truth_poses(scan: AnnotatedScan, use_center: bool = True) -> GroundTruthPoses:
    """Decompose ``inv(M_scan) · M_model [· Translate(−center)]`` for every model of ``scan``."""
    if not scan.models:
        empty = torch.zeros(0, 3, dtype=torch.float64)
        return GroundTruthPoses(empty, torch.zeros(0, 4, dtype=torch.float64), empty)
    matrices = trs_matrices(torch.stack([scan.trs, *(model.trs for model in scan.models)]))
    to_scan = torch.linalg.inv(matrices[0]) @ matrices[1:]
    linear, translation = to_scan[:, :3, :3], to_scan[:, :3, 3]
    if use_center:
        centers = torch.stack([model.center for model in scan.models])
        translation = translation - (linear @ centers[..., None])[..., 0]
    scale = torch.linalg.vector_norm(linear, dim=-2)
    return GroundTruthPoses(translation, matrix_to_quaternion(linear / scale[:, None, :]), scale)


def match_scene(
    scan: AnnotatedScan,
    predictions: Sequence[PredictedAlignment],
    appearances: dict[str, int],
    use_center: bool = True,
    thresholds: AlignmentThresholds = SCAN2CAD_THRESHOLDS,
) -> Counter[str]:
    """Greedy first-fit matching of one scene's predictions; returns the fits per class name."""
    ground_truth = ground_truth_poses(scan, use_center)
    cad_symmetry: dict[str, str] = {}
    for model in scan.models:
        cad_symmetry.setdefault(model.key, model.sym)
    remaining = list(range(len(scan.models)))
    used: Counter[str] = Counter()
    good: Counter[str] = Counter()
    for prediction in predictions:
        if used[prediction.key] >= appearances.get(prediction.key, 0):
            continue
        used[prediction.key] += 1
        candidates = [k for k in remaining if scan.models[k].catid == prediction.catid]
        if not candidates:
            continue
        index = torch.tensor(candidates)
        symmetry = [cad_symmetry.get(prediction.key, scan.models[k].sym) for k in candidates]
        fits = thresholds.fits(
            translation_error(
                prediction.translation.expand(len(candidates), 3),
                ground_truth.translation[index],
                kind="euclidean",
                reduction="none",
            ),
            scan2cad_rotation_error(
                prediction.quaternion.expand(len(candidates), 4),
                ground_truth.quaternion[index],
                symmetry,
            ),
            scale_error(
                prediction.scale.expand(len(candidates), 3),
                ground_truth.scale[index],
                reduction="none",
            ),
        )
        if fits.any():
            matched = candidates[int(fits.nonzero()[0])]
            remaining.remove(matched)
            good[scan2cad_class(scan.models[matched].catid)] += 1
    return good


UNIT_QUATERNION_TOLERANCE = 1e-3
"""A prediction quaternion whose norm differs from 1 by more than this is flagged (the reference
does not normalise it: its rotation error's arccos argument leaves [−1, 1], so a quaternion such as
(0, 2, 0, 0), 112° off, counts as aligned)."""


def unusual_pose(row) -> str | None:
    """What is wrong with a prediction row's pose as the reference scores it, or None: a zero or
    non-unit quaternion, a scale component ≤ 0 (either scores 0 there without a word)."""
    norm = float(torch.linalg.vector_norm(row.quaternion))
    if norm < 1e-8:
        return "field 'rw, rx, ry, rz': zero quaternion"
    if abs(norm - 1.0) > UNIT_QUATERNION_TOLERANCE:
        return f"field 'rw, rx, ry, rz': quaternion of norm {norm:.4g}, not 1"
    if (row.scale <= 0).any():
        return f"field 'sx, sy, sz': scale {row.scale.tolist()} has a component <= 0"
    return None


def check_poses(scenes: list, predictions: Path, strict: bool) -> None:
    """Warn about (or, ``strict``, refuse) prediction rows whose pose the reference scores as
    written although it is not a pose (:func:`unusual_pose`), naming the count and the first file
    and row."""
    unusual = [
        (scan.id_scan, row.row, problem)
        for scan, rows in scenes
        for row in rows
        if (problem := unusual_pose(row)) is not None
    ]
    if not unusual:
        return
    id_scan, row, problem = unusual[0]
    where = f"{predictions / (id_scan + '.csv')}, row {row}"
    if strict:
        raise ValueError(f"{where}: {problem} (--strict refuses such rows; {len(unusual)} in all)")
    warnings.warn(
        f"{len(unusual)} prediction rows have a pose the reference script scores as written "
        f"(first: {where}: {problem}); the numbers here stay equal to the reference's, but a "
        "non-unit quaternion can count as aligned there whatever its rotation. Normalise the "
        "quaternions and keep scales positive, or pass --strict to refuse such rows.",
        stacklevel=3,
    )


def evaluate(
    annotations: str | Path,
    appearances: str | Path,
    predictions: str | Path,
    use_center: bool = True,
    thresholds: AlignmentThresholds = SCAN2CAD_THRESHOLDS,
    strict: bool = False,
) -> BenchmarkResult:
    """Run the benchmark on a folder of ``<id_scan>.csv`` prediction files (module docstring).

    Warns:
        UserWarning: for CSVs of scenes that are not annotated (ignored), for rows whose ``catid``
            or ``id_cad`` is padded with whitespace (evaluated stripped; the reference would skip
            them), and for rows with a zero or non-unit quaternion or a scale component ≤ 0 (scored
            as the reference does; ``strict`` refuses them instead).

    Raises:
        FileNotFoundError: for a missing annotation file or prediction folder.
        ValueError: naming the file, entry/row and field of malformed input; when nothing can be
            evaluated (no CSV of an annotated scene, or no ground truth in those scenes); when a
            scene with prediction rows has no entry in the appearances.
    """
    predictions = Path(predictions)
    if not predictions.is_dir():
        raise FileNotFoundError(f"prediction folder {predictions} does not exist")
    scans = load_annotations(annotations)
    scene_appearances = load_appearances(appearances)
    csv_files = sorted(predictions.glob("*.csv"))
    unknown = [path.stem for path in csv_files if path.stem not in scans]
    if unknown:
        warnings.warn(
            f"{len(unknown)} CSV files in {predictions} have no scene in the annotations and are "
            f"ignored: {unknown[:5]}",
            stacklevel=2,
        )
    scenes = [
        (scan, read_predictions(predictions / f"{id_scan}.csv"))
        for id_scan, scan in scans.items()
        if (predictions / f"{id_scan}.csv").is_file()
    ]
    if not scenes:
        raise ValueError(
            f"nothing to evaluate: no CSV in {predictions} belongs to an annotated scene "
            f"({len(csv_files)} .csv files, {len(unknown)} of them of scenes not in "
            f"{annotations}); the files must be named <id_scan>.csv"
        )
    missing = [
        scan.id_scan for scan, rows in scenes if rows and scan.id_scan not in scene_appearances
    ]
    if missing:
        raise ValueError(
            f"{appearances}: no entry for {len(missing)} scenes that have prediction rows: "
            f"{missing[:5]}; the reference script stops there (KeyError), and without an entry "
            f"every row would be skipped. Are {appearances} and {annotations} from the same "
            "release?"
        )
    padded = [(scan.id_scan, row.row) for scan, rows in scenes for row in rows if row.ids_padded]
    if padded:
        files = len({id_scan for id_scan, _ in padded})
        warnings.warn(
            f"{len(padded)} prediction rows in {files} CSV files have whitespace around catid or "
            f"id_cad (first: {predictions / (padded[0][0] + '.csv')}, row {padded[0][1]}); they "
            "are evaluated stripped here, but the reference script compares these fields as "
            "written, finds no such CAD model and skips the rows, scoring them as misses. Write "
            "the CSVs without spaces for numbers it reproduces.",
            stacklevel=2,
        )
    check_poses(scenes, predictions, strict)
    good: Counter[str] = Counter()
    total: Counter[str] = Counter()
    for scan, rows in scenes:
        total.update(scan2cad_class(model.catid) for model in scan.models)
        good.update(
            match_scene(scan, rows, scene_appearances.get(scan.id_scan, {}), use_center, thresholds)
        )
    if not sum(total.values()):
        raise ValueError(
            f"nothing to evaluate: the {len(scenes)} annotated scenes with a CSV in {predictions} "
            "have no ground-truth alignments, so the accuracies are undefined"
        )
    return BenchmarkResult(
        good={name: good[name] for name in SCAN2CAD_CLASS_NAMES},
        total={name: total[name] for name in SCAN2CAD_CLASS_NAMES},
        use_center=use_center,
        thresholds=thresholds,
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point; prints the table, optionally writes the JSON. Returns the exit
    status."""
    parser = argparse.ArgumentParser(
        prog="python -m metrics.scan2cad_benchmark",
        description="Scan2CAD benchmark alignment accuracy.",
    )
    parser.add_argument("--annotations", required=True, type=Path, help="full_annotations.json")
    parser.add_argument("--appearances", required=True, type=Path, help="cad_appearances.json")
    parser.add_argument(
        "--predictions", required=True, type=Path, help="folder of <id_scan>.csv files"
    )
    parser.add_argument("--json", type=Path, help="write the result here as JSON")
    parser.add_argument(
        "--no-center",
        action="store_true",
        help="ground truth without Translate(-center), the convention of most later papers",
    )
    parser.add_argument(
        "--strict",
        action="store_true",
        help="refuse rows with a zero or non-unit quaternion or a scale <= 0 (default: warn)",
    )
    args = parser.parse_args(argv)
    try:
        result = evaluate(
            args.annotations,
            args.appearances,
            args.predictions,
            use_center=not args.no_center,
            strict=args.strict,
        )
    except (OSError, ValueError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(result.table())
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result.to_dict(), indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
