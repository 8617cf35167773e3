"""The Scan2CAD objects of a list of ScanNet scenes, with their poses in scan coordinates.

Frames (docs/data_formats.md): *raw* is a ShapeNet ``model_normalized.obj``'s own coordinates;
*scan* is ScanNet's z-up scan coordinates in metres; Scan2CAD's ``trs`` map the scan and each CAD
model to its y-up annotation world, so ``T_scan_raw = inv(M(scan.trs)) · M(model.trs)`` with
``M(trs) = T · R · S``. The framework's canonical mesh (``shapes.shapenet.load_model``) is
``x_canonical = (x_raw − center) · scale_factor``. The annotation files are read by the benchmark's
reader, ``metrics.scan2cad_io``.
"""

from __future__ import annotations

import logging
from collections.abc import Collection, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import torch

from geometry.transforms import compose, decompose_sim3, invert_affine, sim3_matrix
from metrics.functional.alignment import SCAN2CAD_CLASS_NAMES, scan2cad_class
from metrics.scan2cad_io import (
    AnnotatedModel,
    AnnotatedScan,
    load_annotations,
    load_appearances,
    trs_matrices,
)
from shapes.furniture import CATEGORIES, SYNSET_IDS
from shapes.shapenet import ShapeNetModel, model_path

logger = logging.getLogger(__name__)

INDEX_SKIP_REASONS = ("scene_not_annotated", "category_not_selected", "cad_missing")
"""Why :func:`index_objects` leaves out a scene or an object."""
_CATEGORY_OF_SYNSET = {synset: category for category, synset in SYNSET_IDS.items()}
_SHEAR_TOLERANCE = 1e-4
_LISTED = 5  # ids named in a warning


def category_of(catid: str) -> str:
    """The framework's category (``chair``, ``table``, ``cabinet``, ``display``) of a synset id,
    else its Scan2CAD benchmark class name (``sofa``, …, ``other``)."""
    return _CATEGORY_OF_SYNSET.get(catid) or scan2cad_class(catid)


@dataclass(frozen=True)
class Scan2CADObject:
    """One aligned CAD model of one scan.

    Attributes:
        id_scan: the ScanNet scene id.
        model_index: position in the scan's ``aligned_models``.
        catid_cad, id_cad: ShapeNet synset (8-digit string) and model id.
        sym: Scan2CAD symmetry label about the CAD's +Y.
        category: :func:`category_of` ``catid_cad``.
        raw_to_scan: (4, 4) float64 ``T_scan_raw``, raw ``model_normalized.obj`` vertices to scan
            coordinates (affine: rotation and anisotropic scale).
        center: (3,) float64 Scan2CAD's ``center``, the bbox centre in raw coordinates.
        mesh_path: the ``model_normalized.obj`` in the ShapeNet copy.
    """

    id_scan: str
    model_index: int
    catid_cad: str
    id_cad: str
    sym: str
    category: str
    raw_to_scan: torch.Tensor
    center: torch.Tensor
    mesh_path: Path

    @property
    def key(self) -> tuple[str, int]:
        """``(id_scan, model_index)``, unique in an index."""
        return self.id_scan, self.model_index


@dataclass
class ObjectIndex:
    """``objects`` in scene-list then annotation order; ``skipped`` counts by reason
    (:data:`INDEX_SKIP_REASONS`: scenes for ``scene_not_annotated``, objects for the others);
    ``scan_to_world``: the (4, 4) ``M(scan.trs)`` of every annotated scene listed (scan coordinates
    → annotation world, y-up)."""

    objects: list[Scan2CADObject]
    skipped: dict[str, int] = field(default_factory=lambda: dict.fromkeys(INDEX_SKIP_REASONS, 0))
    scan_to_world: dict[str, torch.Tensor] = field(default_factory=dict)


def canonical_pose(
    obj: Scan2CADObject, model: ShapeNetModel
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The pose ``(rotation (3, 3), scale (3,), translation (3,))`` float64 of ``model.mesh`` (the
    canonical mesh of ``obj``'s CAD) in scan coordinates: ``x_scan = rotation @ (scale *
    x_canonical) + translation``.

    Raises:
        ValueError: naming the scan and model index when ``T_scan_raw`` is not a rotation times a
            diagonal scale (shear beyond 1e-4 relative, or a reflection; possible only with an
            anisotropic or negative scan scale).
    """
    center = torch.as_tensor(model.center, dtype=torch.float64)
    shrink = torch.full((3,), 1.0 / model.scale_factor, dtype=torch.float64)
    canonical_to_raw = sim3_matrix(torch.eye(3, dtype=torch.float64), shrink, center)
    rotation, scale, translation = decompose_sim3(compose(obj.raw_to_scan, canonical_to_raw))
    shear = (rotation.T @ rotation - torch.eye(3, dtype=torch.float64)).abs().max().item()
    if shear > _SHEAR_TOLERANCE or torch.linalg.det(rotation) <= 0:
        raise ValueError(
            f"scan {obj.id_scan}, aligned model {obj.model_index} ({obj.catid_cad}/{obj.id_cad}): "
            f"scan pose is not rotation · diag(scale) (column Gram deviation {shear:.2e}, det "
            f"{torch.linalg.det(rotation):.3f})"
        )
    return rotation, scale, translation


def cam_from_cad(cam_to_scan: torch.Tensor, obj: Scan2CADObject) -> torch.Tensor:
    """``T_cam_raw`` (4, 4) float64 = ``inv(T_scan_cam) · T_scan_raw``: raw ``model_normalized.obj``
    vertices to the camera frame (OpenCV axes, metres), for a ``cam_to_scan`` ``T_scan_cam`` (4,
    4)."""
    return compose(invert_affine(cam_to_scan.to(torch.float64)), obj.raw_to_scan)


def _scan_object(
    scan: AnnotatedScan,
    scan_to_world: torch.Tensor,
    index: int,
    model: AnnotatedModel,
    shapenet_root: Path,
) -> Scan2CADObject:
    raw_to_world = trs_matrices(model.trs[None])[0]
    return Scan2CADObject(
        id_scan=scan.id_scan,
        model_index=index,
        catid_cad=model.catid,
        id_cad=model.id_cad,
        sym=model.sym,
        category=category_of(model.catid),
        raw_to_scan=compose(invert_affine(scan_to_world), raw_to_world),
        center=model.center,
        mesh_path=model_path(shapenet_root, model.catid, model.id_cad),
    )


def _check_appearances(
    scan: AnnotatedScan, appearances: dict[str, dict[str, int]], path: Path
) -> None:
    """Warn when ``cad_appearances.json`` disagrees with how often each CAD is aligned in
    ``scan``."""
    counted: dict[str, int] = {}
    for model in scan.models:
        counted[model.key] = counted.get(model.key, 0) + 1
    listed = appearances.get(scan.id_scan, {})
    differing = sorted(
        key for key in counted.keys() | listed.keys() if counted.get(key, 0) != listed.get(key, 0)
    )
    if differing:
        logger.warning(
            "%s: scan %s: counts of %s differ from its aligned models (files of different "
            "releases?)",
            path,
            scan.id_scan,
            ", ".join(differing[:_LISTED]),
        )


def index_objects(
    annotations: str | Path,
    appearances: str | Path | None,
    scene_ids: Sequence[str],
    shapenet_root: str | Path,
    categories: Collection[str] | None = None,
) -> ObjectIndex:
    """The aligned CAD models of ``scene_ids`` (e.g. ``read_scene_list`` of a split) whose mesh
    exists.

    Args:
        annotations: Scan2CAD ``full_annotations.json``.
        appearances: ``cad_appearances.json``, checked against the annotations (a warning per scan
            whose counts differ), or None.
        scene_ids: scenes in the order wanted; annotated scans not listed are ignored.
        shapenet_root: the ShapeNetCore v2 copy
            (``<root>/<synset>/<id>/models/model_normalized.obj``).
        categories: keep only these :func:`category_of` names (``chair``, …, ``sofa``, ``other``);
            all when None.

    Raises:
        ValueError: for an unknown name in ``categories``, and (from ``metrics.scan2cad_io``)
            malformed files.
    """
    known = set(CATEGORIES) | set(SCAN2CAD_CLASS_NAMES)
    if categories is not None and not set(categories) <= known:
        raise ValueError(
            f"unknown categories {sorted(set(categories) - known)}; known: {sorted(known)}"
        )
    annotations, shapenet_root = Path(annotations), Path(shapenet_root)
    scans = load_annotations(annotations)
    counts = None if appearances is None else load_appearances(appearances)
    index = ObjectIndex(objects=[])
    not_annotated, missing = [], []
    for id_scan in scene_ids:
        scan = scans.get(id_scan)
        if scan is None or not scan.models:
            not_annotated.append(id_scan)
            continue
        if counts is not None:
            _check_appearances(scan, counts, Path(appearances))
        scan_to_world = index.scan_to_world[id_scan] = trs_matrices(scan.trs[None])[0]
        for model_index, model in enumerate(scan.models):
            obj = _scan_object(scan, scan_to_world, model_index, model, shapenet_root)
            if categories is not None and obj.category not in categories:
                index.skipped["category_not_selected"] += 1
            elif not obj.mesh_path.is_file():
                missing.append(f"{id_scan}/{model_index} {obj.catid_cad}/{obj.id_cad}")
            else:
                index.objects.append(obj)
    index.skipped["scene_not_annotated"] = len(not_annotated)
    index.skipped["cad_missing"] = len(missing)
    if not_annotated:
        logger.warning(
            "%s: %d listed scenes have no aligned models, e.g. %s",
            annotations,
            len(not_annotated),
            ", ".join(not_annotated[:_LISTED]),
        )
    if missing:
        logger.warning(
            "%s: %d aligned CAD models are missing, e.g. %s",
            shapenet_root,
            len(missing),
            ", ".join(missing[:_LISTED]),
        )
    return index
