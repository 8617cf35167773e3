"""The per-object frame pass of one ScanNet scene: in which usable frames each Scan2CAD object is
visible, with how many mask pixels, and which frames the paper's online selection picks.

One pass reads each usable frame once (:meth:`datamodules.scannet_export.ScanNetScene.frames`) and
renders every object into it (:func:`datamodules.object_masks.object_mask`): the canonical mesh
placed by its canonical pose in scan coordinates (``canonical_pose``, world = scan), seen by
``T_scan_cam``. The selection is :func:`datamodules.frame_selection.select_frames` over **all**
usable frames of the scene in temporal order, with each frame's kept mask pixels (0 where the object
is not visible) and the policy's ``min_pixels``. :class:`FrameIndexCache` keeps one JSON per scene
so that a rerun does not render again.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from datamodules.frame_selection import select_frames
from datamodules.object_masks import MaskPolicy, object_mask
from datamodules.scan2cad_objects import Scan2CADObject, canonical_pose
from datamodules.scannet_export import SKIP_REASONS, ScanNetScene
from geometry.transforms import sim3_matrix
from shapes.rendering import DepthNormalRenderer
from shapes.shapenet import ShapeNetModel

logger = logging.getLogger(__name__)

CACHE_VERSION = 2
DEFAULT_POLICY = MaskPolicy()
"""The mask policy used unless told otherwise (tolerance 0.1 m, 400 pixels)."""
_DECIMALS = (
    6  # raw_to_scan and intrinsics entries are rounded to this many decimals in the cache key
)


@dataclass(frozen=True)
class ObjectFrames:
    """One object's frames in its scene.

    Attributes:
        obj: the object.
        valid: ``(frame index, kept mask pixels)`` of every usable frame in which the object is
            visible (``MaskPolicy.visible``), in frame order.
        selected: the frame indices the online selection picks (at most one per segment), in frame
            order.
    """

    obj: Scan2CADObject
    valid: tuple[tuple[int, int], ...]
    selected: tuple[int, ...]


@dataclass(frozen=True)
class SceneFrames:
    """The frame pass of one scene.

    Attributes:
        id_scan: the scene.
        objects: one :class:`ObjectFrames` per object given, in the order given.
        skipped_frames: frames left out by reason (every reason of ``SKIP_REASONS``, zeros
            included).
        usable_frames: how many frames were usable.
        depth_size: (H, W) of the usable depth images; None when the scene has no usable frame.
    """

    id_scan: str
    objects: tuple[ObjectFrames, ...]
    skipped_frames: dict[str, int]
    usable_frames: int
    depth_size: tuple[int, int] | None


def _frustum_planes(intrinsics: np.ndarray, height: int, width: int) -> np.ndarray:
    """(5, 3) unit normals ``n`` of the planes through the camera centre bounding the view (OpenCV
    camera frame): a point ``x`` is inside when ``n · x ≥ 0`` for all five (image borders at pixel
    −0.5 and W − 0.5, H − 0.5; the fifth is the image plane z = 0, so "in front")."""
    rows = np.asarray(intrinsics, dtype=np.float64)
    planes = np.stack(
        [
            rows[0] + 0.5 * rows[2],
            (width - 0.5) * rows[2] - rows[0],
            rows[1] + 0.5 * rows[2],
            (height - 0.5) * rows[2] - rows[1],
            rows[2],
        ]
    )
    return planes / np.linalg.norm(planes, axis=1, keepdims=True)


def _in_view(
    planes: np.ndarray, cam_to_scan: np.ndarray, centres: np.ndarray, radii: np.ndarray
) -> np.ndarray:
    """(M,) bool: whether each sphere (``centres`` (M, 3) scan coordinates, ``radii`` (M,)) may
    reach the view of the camera ``cam_to_scan`` (4, 4) ``T_scan_cam``. False only when it lies
    entirely behind the camera or entirely outside one side of the frustum; spheres near a frustum
    corner may be kept."""
    in_camera = (centres - cam_to_scan[:3, 3]) @ cam_to_scan[:3, :3]  # rows: R_scan_camᵀ (c − eye)
    return ((in_camera @ planes.T) >= -radii[:, None]).all(axis=1)


def scan_scene(
    scene: ScanNetScene,
    objects: list[Scan2CADObject],
    models: dict[tuple[str, str], ShapeNetModel],
    policy: MaskPolicy = DEFAULT_POLICY,
    segment_length: float = 0.5,
    renderer: DepthNormalRenderer | None = None,
    frustum_test: bool = True,
) -> SceneFrames:
    """One pass over the usable frames of ``scene``: each object's mask pixels, visible frames and
    selection.

    Before rendering an object into a frame, a cheap test skips the render when the bounding sphere
    of its canonical bounding box (centre = the pose's translation, radius = half the diagonal of
    the scaled box) lies entirely behind the camera or entirely outside the view frustum: such a
    frame counts 0 mask pixels, as its render would. Real scenes have thousands of frames, most of
    which see only a few objects.

    Args:
        scene: the scene folder.
        objects: objects of this scene (``obj.id_scan == scene.id_scan``).
        models: ``(catid_cad, id_cad)`` → the loaded canonical model, for every object.
        policy: mask tolerance and the fewest kept pixels of a visible object (also the selection's
            ``min_pixels``).
        segment_length: camera travel per selection segment, metres.
        renderer: renders at the scene's depth size; made (and closed) here when None.
        frustum_test: False renders every object into every usable frame (to check the test).

    Raises:
        ValueError: naming the object when it belongs to another scene or its model is not in
            ``models``; ``canonical_pose`` and ``object_mask`` raise for malformed poses and depth.
    """
    if not (np.isfinite(segment_length) and segment_length > 0):
        raise ValueError(f"segment_length must be positive and finite, got {segment_length}")
    poses, radii = [], []
    for obj in objects:
        if obj.id_scan != scene.id_scan:
            raise ValueError(
                f"object {obj.key} belongs to scene {obj.id_scan}, not to {scene.scene_dir}"
            )
        model = models.get((obj.catid_cad, obj.id_cad))
        if model is None:
            raise ValueError(
                f"object {obj.key}: no loaded model for CAD {obj.catid_cad}/{obj.id_cad} in models"
            )
        rotation, scale, translation = canonical_pose(obj, model)
        poses.append(sim3_matrix(rotation, scale, translation).numpy())
        radii.append(0.5 * float(np.linalg.norm(model.mesh.extents * scale.numpy())))
    centres = np.array([pose[:3, 3] for pose in poses]).reshape(-1, 3)
    radii = np.array(radii)
    intrinsics = scene.intrinsics.numpy()
    own_renderer, planes, depth_size = renderer is None, None, None
    positions, pixels = [], []  # per usable frame: camera centre (3,), kept pixels per object (M,)
    frame_ids = []
    try:
        for frame in scene.frames():
            depth, cam_to_scan = frame.depth.numpy(), frame.cam_to_scan.numpy()
            if depth_size is None:
                depth_size = depth.shape
                planes = _frustum_planes(intrinsics, *depth_size)
                if renderer is None:
                    renderer = DepthNormalRenderer(*depth_size)
            seen = (
                _in_view(planes, cam_to_scan, centres, radii)
                if frustum_test
                else np.ones(len(objects), bool)
            )
            counts = np.zeros(len(objects), dtype=np.int64)
            for m, obj in enumerate(objects):
                if seen[m]:
                    mesh = models[obj.catid_cad, obj.id_cad].mesh
                    mask = object_mask(
                        renderer, mesh, poses[m], intrinsics, cam_to_scan, depth, policy.tolerance
                    )
                    counts[m] = mask.kept_pixels if policy.visible(mask) else 0
            frame_ids.append(frame.index)
            positions.append(cam_to_scan[:3, 3])
            pixels.append(counts)
    finally:
        if own_renderer and renderer is not None:
            renderer.close()
    pixels = np.array(pixels, dtype=np.int64).reshape(len(frame_ids), len(objects))
    positions = np.array(positions).reshape(len(frame_ids), 3)
    per_object = []
    for m, obj in enumerate(objects):
        valid = tuple((frame_ids[i], int(pixels[i, m])) for i in np.flatnonzero(pixels[:, m]))
        picked = (
            select_frames(positions, pixels[:, m], segment_length, policy.min_pixels)
            if valid
            else []
        )
        per_object.append(ObjectFrames(obj, valid, tuple(frame_ids[i] for i in picked)))
    return SceneFrames(
        scene.id_scan,
        tuple(per_object),
        {reason: scene.skipped[reason] for reason in SKIP_REASONS},
        len(frame_ids),
        None if depth_size is None else (int(depth_size[0]), int(depth_size[1])),
    )


def scene_files_digest(scene_dir: Path) -> str:
    """A digest of the name, size and modification time of every file below ``scene_dir`` (stat
    only, no reading): edited depth, poses or masks change it."""
    digest = hashlib.sha256()
    for path in sorted(p for p in Path(scene_dir).rglob("*") if p.is_file()):
        stat = path.stat()
        digest.update(
            f"{path.relative_to(scene_dir)}\0{stat.st_size}\0{stat.st_mtime_ns}\n".encode()
        )
    return digest.hexdigest()[:16]


def _rounded(values) -> list:
    return np.round(np.asarray(values, dtype=np.float64), _DECIMALS).tolist()


class FrameIndexCache:
    """:func:`scan_scene` results kept as one JSON per scene, ``<folder>/<id_scan>.json``.

    A file is reused when its key equals the present settings: the cache version, the policy, the
    segment length, the scene's frame ids and intrinsics, the digest of its files
    (:func:`scene_files_digest`: edited depth, poses or masks), and every object's ``(id_scan,
    model_index, catid_cad, id_cad)`` and ``raw_to_scan`` (rounded to 6 decimals), in order.
    Otherwise (or when the file cannot be read) the scene is scanned again and the file replaced
    atomically (a temporary file renamed over it).

    Attributes:
        folder: where the files are. scanned, reused: how many :meth:`get_or_scan` calls did each.
    """

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        self.scanned = 0
        self.reused = 0

    def path(self, id_scan: str) -> Path:
        """``<folder>/<id_scan>.json``."""
        return self.folder / f"{id_scan}.json"

    @staticmethod
    def key(
        scene: ScanNetScene,
        objects: list[Scan2CADObject],
        policy: MaskPolicy,
        segment_length: float,
    ) -> dict:
        """The settings a cached result depends on, as JSON values."""
        return {
            "version": CACHE_VERSION,
            "policy": {"tolerance": float(policy.tolerance), "min_pixels": int(policy.min_pixels)},
            "segment_length": float(segment_length),
            "frame_ids": list(scene.frame_ids),
            "intrinsics": _rounded(scene.intrinsics),
            "files": scene_files_digest(scene.scene_dir),
            "objects": [
                [obj.id_scan, obj.model_index, obj.catid_cad, obj.id_cad, _rounded(obj.raw_to_scan)]
                for obj in objects
            ],
        }

    def get_or_scan(
        self,
        scene: ScanNetScene,
        objects: list[Scan2CADObject],
        models: dict[tuple[str, str], ShapeNetModel],
        policy: MaskPolicy = DEFAULT_POLICY,
        segment_length: float = 0.5,
    ) -> SceneFrames:
        """The cached :func:`scan_scene` result of ``scene`` for these settings, else a fresh scan
        (cached)."""
        key = self.key(scene, objects, policy, segment_length)
        path = self.path(scene.id_scan)
        cached = self._read(path)
        if cached is not None and cached.get("key") == key:
            self.reused += 1
            return _from_json(cached["frames"], objects)
        result = scan_scene(scene, objects, models, policy, segment_length)
        self.folder.mkdir(parents=True, exist_ok=True)
        temporary = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        try:
            temporary.write_text(json.dumps({"key": key, "frames": _to_json(result)}))
            os.replace(temporary, path)
        finally:
            temporary.unlink(missing_ok=True)
        self.scanned += 1
        return result

    @staticmethod
    def _read(path: Path) -> dict | None:
        if not path.is_file():
            return None
        try:
            content = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
            logger.warning("%s: unreadable frame index (%s); scanning the scene again", path, error)
            return None
        return content if isinstance(content, dict) else None


def _to_json(frames: SceneFrames) -> dict:
    return {
        "id_scan": frames.id_scan,
        "skipped_frames": frames.skipped_frames,
        "usable_frames": frames.usable_frames,
        "depth_size": frames.depth_size,
        "objects": [
            {"valid": [list(pair) for pair in entry.valid], "selected": list(entry.selected)}
            for entry in frames.objects
        ],
    }


def _from_json(content: dict, objects: list[Scan2CADObject]) -> SceneFrames:
    entries = tuple(
        ObjectFrames(
            obj,
            tuple((int(i), int(n)) for i, n in entry["valid"]),
            tuple(int(i) for i in entry["selected"]),
        )
        for obj, entry in zip(objects, content["objects"], strict=True)
    )
    size = content["depth_size"]
    return SceneFrames(
        content["id_scan"],
        entries,
        dict(content["skipped_frames"]),
        int(content["usable_frames"]),
        None if size is None else (int(size[0]), int(size[1])),
    )
