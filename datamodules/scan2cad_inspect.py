"""``python -m datamodules.scan2cad inspect``: what a ScanNet + Scan2CAD + ShapeNet copy offers,
object by object.

For every Scan2CAD object of the chosen scenes: the usable frames in which it is visible with their
mask pixels, the frames the online selection picks, and ``T_cam_cad`` per visible frame (raw
``model_normalized.obj`` vertices to the camera, OpenCV axes, metres). Output keys:
docs/data_formats.md, "Inspecting a copy". The frame pass is
:func:`datamodules.scan2cad_frames.scan_scene`.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

from datamodules.object_masks import MaskPolicy
from datamodules.scan2cad_frames import DEFAULT_POLICY, scan_scene
from datamodules.scan2cad_objects import (
    INDEX_SKIP_REASONS,
    Scan2CADObject,
    cam_from_cad,
    index_objects,
)
from datamodules.scannet_export import SCENE_ID, SKIP_REASONS, ScanNetScene, read_camera_pose
from shapes.shapenet import load_model

SCENE_SKIP_REASONS = ("scene_not_annotated", "scene_folder_missing")
"""Why a scene is not scanned: no aligned models in the annotations, or no folder under the ScanNet
root."""
OBJECT_SKIP_REASONS = ("category_not_selected", "cad_missing", "never_visible")
"""Why an object is of no use: outside ``--categories``, its OBJ is not in the ShapeNet copy, or it
is visible in no usable frame (such objects are still listed, with empty frame lists)."""
_DECIMALS = 6  # of the T_cam_cad entries (micrometres): the report of a whole copy is large


def _object_entry(scene: ScanNetScene, obj: Scan2CADObject, valid, selected) -> dict:
    cam_to_cad = {
        str(i): cam_from_cad(read_camera_pose(scene.pose_path(i)), obj)
        .round(decimals=_DECIMALS)
        .tolist()
        for i, _ in valid
    }
    return {
        "id_scan": obj.id_scan,
        "model_index": obj.model_index,
        "catid_cad": obj.catid_cad,
        "id_cad": obj.id_cad,
        "sym": obj.sym,
        "category": obj.category,
        "frames_valid": [{"frame": i, "mask_pixels": n} for i, n in valid],
        "frames_selected": list(selected),
        "T_cam_cad": cam_to_cad,
    }


def inspect_copy(
    scannet_root: Path,
    annotations: Path,
    appearances: Path | None,
    shapenet_root: Path,
    scenes: Sequence[str] | None = None,
    categories: Sequence[str] | None = None,
    policy: MaskPolicy = DEFAULT_POLICY,
    segment_length: float = 0.5,
) -> dict:
    """The report written by ``--json`` (keys: docs/data_formats.md).

    Args:
        scannet_root: folder of ``<id_scan>/`` SensReader exports.
        annotations, appearances: Scan2CAD's ``full_annotations.json`` and ``cad_appearances.json``
            (or None).
        shapenet_root: the ShapeNetCore v2 copy.
        scenes: the scenes to inspect, in this order; None: every ``scene*_*`` folder under
            ``scannet_root`` (sorted), those without aligned models counted as
            ``scene_not_annotated``.
        categories: keep only objects of these categories (``index_objects``); all when None.
        policy, segment_length: the mask policy and selection segment of :func:`scan_scene`.
    """
    scannet_root = Path(scannet_root)
    if scenes is None:
        scenes = sorted(
            path.name for path in scannet_root.iterdir() if SCENE_ID.fullmatch(path.name)
        )
    index = index_objects(annotations, appearances, list(scenes), shapenet_root, categories)
    by_scene: dict[str, list[Scan2CADObject]] = {}
    for obj in index.objects:
        by_scene.setdefault(obj.id_scan, []).append(obj)
    skipped_scenes = Counter({"scene_not_annotated": index.skipped["scene_not_annotated"]})
    skipped_objects = Counter({reason: index.skipped[reason] for reason in INDEX_SKIP_REASONS[1:]})
    skipped_frames: Counter[str] = Counter()
    scanned, entries = [], []
    for id_scan, objects in by_scene.items():
        if not (scannet_root / id_scan).is_dir():
            skipped_scenes["scene_folder_missing"] += 1
            continue
        scene = ScanNetScene(scannet_root / id_scan)
        models = {
            (obj.catid_cad, obj.id_cad): load_model(shapenet_root, obj.catid_cad, obj.id_cad)
            for obj in objects
        }
        frames = scan_scene(scene, objects, models, policy, segment_length)
        skipped_frames.update(frames.skipped_frames)
        skipped_objects["never_visible"] += sum(not entry.valid for entry in frames.objects)
        entries += [
            _object_entry(scene, entry.obj, entry.valid, entry.selected) for entry in frames.objects
        ]
        scanned.append(
            {
                "id_scan": id_scan,
                "usable_frames": frames.usable_frames,
                "skipped_frames": frames.skipped_frames,
                "depth_size": frames.depth_size,
                "objects": len(frames.objects),
                "visible_objects": sum(bool(entry.valid) for entry in frames.objects),
            }
        )
    settings = {
        "scannet_root": str(scannet_root),
        "annotations": str(annotations),
        "appearances": None if appearances is None else str(appearances),
        "shapenet_root": str(shapenet_root),
        "scenes": list(scenes),
        "categories": None if categories is None else list(categories),
        "mask_tolerance": policy.tolerance,
        "min_mask_pixels": policy.min_pixels,
        "segment_length": segment_length,
    }
    skipped = {
        "scenes": {reason: skipped_scenes[reason] for reason in SCENE_SKIP_REASONS},
        "objects": {reason: skipped_objects[reason] for reason in OBJECT_SKIP_REASONS},
        "frames": {reason: skipped_frames[reason] for reason in SKIP_REASONS},
    }
    return {"settings": settings, "scenes": scanned, "skipped": skipped, "objects": entries}


def summary(report: dict) -> str:
    """Three lines: scenes scanned, objects seen, frames usable, each with why the rest are not."""
    skipped = report["skipped"]

    def reasons(counts: dict[str, int]) -> str:
        return ", ".join(f"{n} {reason}" for reason, n in counts.items() if n) or "none left out"

    usable = sum(scene["usable_frames"] for scene in report["scenes"])
    seen = sum(bool(entry["frames_valid"]) for entry in report["objects"])
    return "\n".join(
        [
            f"scenes: {len(report['scenes'])} scanned ({reasons(skipped['scenes'])})",
            f"objects: {seen} visible of {len(report['objects'])} scanned "
            f"({reasons(skipped['objects'])})",
            f"frames: {usable} usable of {usable + sum(skipped['frames'].values())} "
            f"({reasons(skipped['frames'])})",
        ]
    )


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m datamodules.scan2cad inspect",
        description="Per-object visible and selected frames of a Scan2CAD copy.",
    )
    parser.add_argument(
        "--scannet-root", required=True, type=Path, help="folder of <id_scan>/ exports"
    )
    parser.add_argument(
        "--annotations", required=True, type=Path, help="Scan2CAD full_annotations.json"
    )
    parser.add_argument(
        "--appearances", required=True, type=Path, help="Scan2CAD cad_appearances.json"
    )
    parser.add_argument("--shapenet-root", required=True, type=Path, help="ShapeNetCore v2 copy")
    parser.add_argument(
        "--scenes", nargs="+", help="scene ids (default: every scene folder under the root)"
    )
    parser.add_argument("--categories", nargs="+", help="e.g. chair table (default: all)")
    parser.add_argument("--mask-tolerance", type=float, default=0.1, help="metres (default 0.1)")
    parser.add_argument(
        "--min-mask-pixels", type=int, default=400, help="fewest pixels of a visible object"
    )
    parser.add_argument(
        "--segment-length", type=float, default=0.5, help="metres of camera travel (default 0.5)"
    )
    parser.add_argument("--json", required=True, type=Path, help="write the report here")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point (``argv`` with or without the leading ``inspect``); returns the exit
    status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = _parser().parse_args(argv[1:] if argv[:1] == ["inspect"] else argv)
    try:
        policy = MaskPolicy(args.mask_tolerance, args.min_mask_pixels)
        report = inspect_copy(
            args.scannet_root,
            args.annotations,
            args.appearances,
            args.shapenet_root,
            args.scenes,
            args.categories,
            policy,
            args.segment_length,
        )
    except (OSError, ValueError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(report, separators=(",", ":")) + "\n")
    print(summary(report))
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
