"""Scan2CAD objects in ScanNet scans for TransPoser's real-data fine-tuning and evaluation (the
paper's Tables 4–5).

One sample = one annotated object of the chosen category with its observations: the frames the
paper's selection picks (a segment every ``segment_length`` = 50 cm of camera travel, in each the
frame where the object's mask is largest; :mod:`datamodules.frame_selection`), its mask in each (the
aligned CAD rendered into the frame, kept where rendered and measured depth agree;
:mod:`datamodules.object_masks`), and its ground truth in the framework's conventions
(:mod:`datamodules.scan2cad_objects`). Training draws ``views`` random selected frames per sample
and epoch, kept in online order; validation and test take the first ``views`` selected frames, in
the order they arrive. An object with fewer selected frames is padded with its last one, the padding
marked ``view_valid = False``.

Frames (docs/conventions.md): the world is the sample's first camera; ``world_to_scan`` (4, 4) maps
it back to ScanNet scan coordinates, where the benchmark's CSVs are written; ``up`` (3,) is the
floor normal (the annotation world's +Y) in the world frame.

Data come from four places, each a config entry (the fine-tuning configs read environment
variables): ``scannet_root`` ($SCANNET_ROOT, the SensReader export, one folder per scene),
``annotations`` ($SCAN2CAD_ANNOTATIONS, ``full_annotations.json``), ``appearances``
($SCAN2CAD_APPEARANCES, ``cad_appearances.json``), ``shapenet_root`` ($SHAPENET_ROOT) and
``splits_dir`` ($SCANNET_SPLITS, the folder of ``scannetv2_{train,val,test}.txt``). Scanning a
scene's frames for visibility is cached in ``cache_dir``.

Which scene list each stage reads: ``train_split`` (fit's training, ``train``), ``val_split`` (fit's
and ``validate``'s validation, ``val``) and ``test_split`` (``test`` and ``predict``, ``val`` by
default): the benchmark's test scans are hidden (Scan2CAD's public annotations cover none of
``scannetv2_test.txt``'s scenes, so testing on that list skips every object), and the usual protocol
evaluates on the annotated validation scans. Each names a file ``scannetv2_<name>.txt`` of
``splits_dir``.

``python -m datamodules.scan2cad inspect …`` shows what the loader sees
(:mod:`datamodules.scan2cad_inspect`).
"""

from __future__ import annotations

import logging
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import torch
from lightning.pytorch import LightningDataModule
from torch.utils.data import DataLoader, Dataset

from datamodules.frame_selection import training_frames
from datamodules.loaders import rendering_loader
from datamodules.object_masks import MaskPolicy, object_mask
from datamodules.scan2cad_frames import FrameIndexCache, ObjectFrames
from datamodules.scan2cad_objects import Scan2CADObject, canonical_pose, index_objects
from datamodules.scannet_export import ScanNetScene, read_scene_list
from datamodules.trajectory_dataset import EpochTrajectorySampler
from geometry.crops import mask_box
from geometry.rotations import SYMMETRY_LABELS
from geometry.transforms import invert_rigid
from shapes.furniture import check_category
from shapes.rendering import DepthNormalRenderer
from shapes.shapenet import ShapeNetModel, load_model

logger = logging.getLogger(__name__)

SPLITS = ("train", "val", "test")
PATHS = {
    "scannet_root": "SCANNET_ROOT",
    "annotations": "SCAN2CAD_ANNOTATIONS",
    "appearances": "SCAN2CAD_APPEARANCES",
    "shapenet_root": "SHAPENET_ROOT",
    "splits_dir": "SCANNET_SPLITS",
}
"""The data paths and the environment variables the fine-tuning configs read them from."""


def path_problems(paths: dict[str, str | Path | None]) -> list[str]:
    """What is wrong with the data paths: each one unset or missing, with its config key and
    environment variable."""
    problems = []
    for name, variable in PATHS.items():
        value = paths.get(name)
        if value is None or str(value) == "":
            problems.append(f"data.init_args.{name} is not set (${variable})")
        elif not Path(value).exists():
            problems.append(f"data.init_args.{name} = {value} does not exist (${variable})")
    return problems


def check_paths(paths: dict[str, str | Path | None]) -> dict[str, Path]:
    """The data paths as ``Path``s; raise ``FileNotFoundError`` naming every one that is unset or
    missing, with its config key and environment variable (:func:`path_problems`)."""
    problems = path_problems(paths)
    if problems:
        raise FileNotFoundError(
            "the Scan2CAD data needs ScanNet, Scan2CAD and ShapeNet on disk: " + "; ".join(problems)
        )
    return {name: Path(paths[name]) for name in PATHS}


def floor_normal(scan_to_world: torch.Tensor) -> torch.Tensor:
    """(3,) the floor normal in scan coordinates: the annotation world's +Y mapped back through the
    scan's (4, 4) ``M(trs)``."""
    direction = torch.linalg.solve(
        scan_to_world[:3, :3].double(), torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)
    )
    return direction / direction.norm()


class Scan2CADObjectsDataset(Dataset):
    """The samples of one split (module docstring); item ``i`` or ``(i, epoch)`` (training draws by
    epoch).

    Items: ``depth`` (K, H, W) metres, ``mask`` (K, H, W) bool, ``view_valid`` (K,), ``intrinsics``
    (K, 3, 3), ``cam_to_world`` (K, 4, 4), ``boxes`` (K, 4), the true ``rotation`` (3, 3), ``scale``
    (3,), ``translation`` (3,) and ``obj_to_world`` (4, 4) of the canonical CAD, ``symmetry``,
    ``instance`` (the sample index), ``latent_index`` (-1: no DeepDDF table row), ``cad_index`` (row
    of ``cad_keys``), ``trajectory`` (0), ``world_to_scan`` (4, 4), ``up`` (3,), ``center`` (3,),
    ``scale_factor``, and the strings ``key`` (``<id_scan>/<model index>``), ``id_scan``, ``catid``,
    ``id_cad``.
    """

    def __init__(
        self,
        samples: list[ObjectFrames],
        scenes: dict[str, ScanNetScene],
        models: dict,
        cad_rows: dict,
        up_in_scan: dict[str, torch.Tensor],
        views: int,
        train: bool,
        policy: MaskPolicy,
        seed: int,
    ):
        self.samples, self.scenes, self.models, self.cad_rows = samples, scenes, models, cad_rows
        self.up_in_scan, self.views, self.train, self.policy, self.seed = (
            up_in_scan,
            views,
            train,
            policy,
            seed,
        )
        self._renderers: dict[tuple[int, int], DepthNormalRenderer] = {}

    def __getstate__(self):  # workers make their own renderers (docs/rendering.md)
        return {**self.__dict__, "_renderers": {}}

    def __len__(self) -> int:
        return len(self.samples)

    def chosen_frames(self, index: int, epoch: int) -> list[int]:
        """The frame indices of sample ``index`` (before padding): random at training, the first
        ones else."""
        selected = list(self.samples[index].selected)
        if self.train:
            rng = np.random.default_rng(np.random.SeedSequence([self.seed, index, epoch]))
            return training_frames(selected, self.views, rng)
        return selected[: self.views]

    def _renderer(self, size: tuple[int, int]) -> DepthNormalRenderer:
        if size not in self._renderers:
            self._renderers[size] = DepthNormalRenderer(*size)
        return self._renderers[size]

    def __getitem__(self, index) -> dict:
        index, epoch = (index, 0) if np.ndim(index) == 0 else (int(index[0]), int(index[1]))
        sample = self.samples[index]
        obj = sample.obj
        scene = self.scenes[obj.id_scan]
        model = self.models[(obj.catid_cad, obj.id_cad)]
        rotation, scale, translation = canonical_pose(obj, model)
        obj_to_scan = torch.eye(4, dtype=torch.float64)
        obj_to_scan[:3, :3], obj_to_scan[:3, 3] = rotation * scale, translation
        frames = []
        for frame_index in self.chosen_frames(index, epoch):
            reason, frame = scene.read_frame(frame_index)
            if frame is None:
                raise RuntimeError(
                    f"{scene.scene_dir}: frame {frame_index} became unusable ({reason}) after the "
                    "frame index was built: delete the scene's file in the cache folder"
                )
            frames.append(frame)
        depth = torch.stack([frame.depth for frame in frames])
        renderer = self._renderer(tuple(depth.shape[-2:]))
        masks = torch.stack(
            [
                torch.from_numpy(
                    object_mask(
                        renderer,
                        model.mesh,
                        obj_to_scan.numpy(),
                        scene.intrinsics.numpy(),
                        frame.cam_to_scan.numpy(),
                        frame.depth.numpy(),
                        self.policy.tolerance,
                    ).mask
                )
                for frame in frames
            ]
        )
        world_to_scan = frames[0].cam_to_scan
        scan_to_world = invert_rigid(world_to_scan)
        cam_to_world = torch.stack([scan_to_world @ frame.cam_to_scan for frame in frames])
        obj_to_world = scan_to_world @ obj_to_scan
        padding = self.views - len(frames)
        valid = torch.tensor([True] * len(frames) + [False] * padding)

        def padded(tensor: torch.Tensor) -> torch.Tensor:
            return (
                torch.cat([tensor, tensor[-1:].expand(padding, *tensor.shape[1:])])
                if padding
                else tensor
            )

        depth, masks, cam_to_world = padded(depth), padded(masks), padded(cam_to_world)
        return {
            "depth": depth.float(),
            "mask": masks,
            "view_valid": valid,
            "intrinsics": scene.intrinsics.float().expand(self.views, 3, 3).clone(),
            "cam_to_world": cam_to_world.float(),
            "boxes": mask_box(masks).float(),
            "rotation": (scan_to_world[:3, :3] @ rotation).float(),
            "scale": scale.float(),
            "translation": obj_to_world[:3, 3].float(),
            "obj_to_world": obj_to_world.float(),
            "symmetry": torch.tensor(SYMMETRY_LABELS.index(obj.sym)),
            "instance": torch.tensor(index),
            "latent_index": torch.tensor(-1),
            "cad_index": torch.tensor(self.cad_rows[(obj.catid_cad, obj.id_cad)]),
            "trajectory": torch.tensor(0),
            "world_to_scan": world_to_scan.float(),
            "up": (scan_to_world[:3, :3] @ self.up_in_scan[obj.id_scan]).float(),
            "center": torch.as_tensor(model.center, dtype=torch.float32),
            "scale_factor": torch.tensor(float(model.scale_factor)),
            "key": f"{obj.id_scan}/{obj.model_index}",
            "id_scan": obj.id_scan,
            "catid": obj.catid_cad,
            "id_cad": obj.id_cad,
        }


class Scan2CADDataModule(LightningDataModule):
    """Scan2CAD objects of one category in ScanNet scans (module docstring).

    Args:
        category: ``chair``, ``table``, ``cabinet`` or ``display``.
        scannet_root, annotations, appearances, shapenet_root, splits_dir: the data (module
            docstring); a missing one is an error naming its config key and environment variable.
        views: observations per sample (5).
        segment_length: camera travel per selection segment in metres (0.5).
        mask_tolerance: |rendered − measured| depth in metres kept in a mask (0.1). min_mask_pixels:
            fewer kept pixels = not visible in that frame (400, for 640 × 480 depth).
        cache_dir: where the per-scene frame index is cached.
        cad_latent_dir, cad_fit_steps: where each CAD's DeepDDF latent is cached once an
            estimation module has fitted it to the CAD (its target latent), and the Adam steps of
            that fit (200).
        batch_size, num_workers (spawned), seed (the training frame draws).
        train_split, val_split, test_split: the scene list each stage reads,
            ``scannetv2_<name>.txt`` of ``splits_dir`` (module docstring; ``test_split`` ``val``:
            the annotated validation scans).
    """

    def __init__(
        self,
        category: str = "chair",
        scannet_root: Path | None = None,
        annotations: Path | None = None,
        appearances: Path | None = None,
        shapenet_root: Path | None = None,
        splits_dir: Path | None = None,
        views: int = 5,
        segment_length: float = 0.5,
        mask_tolerance: float = 0.1,
        min_mask_pixels: int = 400,
        cache_dir: Path = Path("outputs/scan2cad_frames"),
        cad_latent_dir: Path = Path("outputs/cad_latents"),
        cad_fit_steps: int = 200,
        batch_size: int = 4,
        num_workers: int = 0,
        seed: int = 0,
        train_split: str = "train",
        val_split: str = "val",
        test_split: str = "val",
    ):
        super().__init__()
        check_category(category)
        self.save_hyperparameters()
        self.policy = MaskPolicy(mask_tolerance, min_mask_pixels)
        self.datasets: dict[str, Scan2CADObjectsDataset] = {}
        self.models: dict[tuple[str, str], ShapeNetModel] = {}
        self.cad_rows: dict[tuple[str, str], int] = {}
        self.summary: dict[str, dict] = {}

    @property
    def cad_latent_dir(self) -> Path:
        return Path(self.hparams.cad_latent_dir)

    @property
    def cad_fit_steps(self) -> int:
        return self.hparams.cad_fit_steps

    @property
    def paths(self) -> dict[str, Path]:
        h = self.hparams
        return check_paths({name: h[name] for name in PATHS})

    def setup(self, stage: str | None = None) -> None:
        """The datasets of the stage's roles: ``train`` and ``val`` for fit, ``val`` for validate,
        ``test`` for test and predict (all three otherwise), each from the scene list its
        ``*_split`` names."""
        roles = {
            "fit": ("train", "val"),
            "validate": ("val",),
            "test": ("test",),
            "predict": ("test",),
        }
        for role in roles.get(stage, SPLITS):
            if role not in self.datasets:
                self.datasets[role] = self._build(role)

    def _build(self, role: str) -> Scan2CADObjectsDataset:
        h, paths = self.hparams, self.paths
        split = h[f"{role}_split"]
        scene_ids = read_scene_list(paths["splits_dir"] / f"scannetv2_{split}.txt")
        index = index_objects(
            paths["annotations"],
            paths["appearances"],
            scene_ids,
            paths["shapenet_root"],
            [h.category],
        )
        skipped = Counter(index.skipped)
        scenes, samples, frame_skips = {}, [], Counter()
        cache = FrameIndexCache(Path(h.cache_dir))
        by_scene: dict[str, list[Scan2CADObject]] = {}
        for obj in index.objects:
            by_scene.setdefault(obj.id_scan, []).append(obj)
        for id_scan, objects in by_scene.items():
            folder = paths["scannet_root"] / id_scan
            if not folder.is_dir():
                skipped["scene_folder_missing"] += len(objects)
                continue
            scenes[id_scan] = scene = ScanNetScene(folder)
            models = {
                (o.catid_cad, o.id_cad): self._model(o, paths["shapenet_root"]) for o in objects
            }
            frames = cache.get_or_scan(scene, objects, models, self.policy, h.segment_length)
            frame_skips.update(frames.skipped_frames)
            for found in frames.objects:
                if found.selected:
                    samples.append(found)
                else:
                    skipped["never_visible"] += 1
        up = {id_scan: floor_normal(index.scan_to_world[id_scan]) for id_scan in scenes}
        self.summary[role] = {
            "split": split,
            "scenes": len(scenes),
            "objects": len(samples),
            "skipped_objects": dict(skipped),
            "skipped_frames": dict(frame_skips),
        }
        logger.info(
            "Scan2CAD %s (%s split) %s: %d usable objects in %d scenes; objects skipped: %s; "
            "frames skipped: %s",
            role,
            split,
            h.category,
            len(samples),
            len(scenes),
            dict(skipped) or "none",
            dict(frame_skips) or "none",
        )
        if not samples:
            hint = (
                " (Scan2CAD's public annotations cover no scannetv2_test.txt scene: the usual "
                "protocol tests on the validation scans, data.init_args.test_split=val)"
                if split == "test"
                else ""
            )
            raise ValueError(
                f"no usable {h.category} object in the Scan2CAD {split} split read for {role} "
                f"({paths['splits_dir'] / f'scannetv2_{split}.txt'}, data.init_args.{role}_split): "
                f"objects skipped {dict(skipped)}{hint}"
            )
        return Scan2CADObjectsDataset(
            samples,
            scenes,
            self.models,
            self.cad_rows,
            up,
            h.views,
            role == "train",
            self.policy,
            h.seed,
        )

    def _model(self, obj: Scan2CADObject, shapenet_root: Path) -> ShapeNetModel:
        key = (obj.catid_cad, obj.id_cad)
        if key not in self.models:
            self.models[key] = load_model(shapenet_root, *key)
            self.cad_rows[key] = len(self.cad_rows)
        return self.models[key]

    # ------------------------------------------------------------------
    # datamodules.contracts.ScanObjectsData

    @property
    def category(self) -> str:
        return self.hparams.category

    @property
    def cad_keys(self) -> list[str]:
        """``<catid>_<id_cad>`` of every CAD the built splits use, in ``cad_index`` order."""
        return [f"{catid}_{id_cad}" for catid, id_cad in self.cad_rows]

    def cad_mesh(self, row: int):
        """The canonical mesh of CAD row ``row``."""
        return self.models[list(self.cad_rows)[row]].mesh

    def test_mesh(self, instance: int):
        """The canonical mesh of test sample ``instance``'s CAD."""
        self.setup("test")
        obj = self.datasets["test"].samples[instance].obj
        return self.models[(obj.catid_cad, obj.id_cad)].mesh

    @property
    def benchmark_files(self) -> tuple[Path, Path]:
        """``(full_annotations.json, cad_appearances.json)`` for the benchmark."""
        return self.paths["annotations"], self.paths["appearances"]

    # ------------------------------------------------------------------ loaders

    def _loader(self, split: str, **kwargs) -> DataLoader:
        return rendering_loader(
            self.datasets[split], self.hparams.batch_size, self.hparams.num_workers, **kwargs
        )

    def train_dataloader(self) -> DataLoader:
        return self._loader(
            "train", sampler=EpochTrajectorySampler(len(self.datasets["train"]), self.hparams.seed)
        )

    def val_dataloader(self) -> DataLoader:
        return self._loader("val")

    def test_dataloader(self) -> DataLoader:
        return self._loader("test")

    def predict_dataloader(self) -> DataLoader:
        return self._loader("test")


if __name__ == "__main__":
    if sys.argv[1:2] != ["inspect"]:
        sys.exit(
            "usage: python -m datamodules.scan2cad inspect --scannet-root R --annotations F "
            "--appearances F --shapenet-root S [--scenes ID ...] --json OUT"
        )
    from datamodules.scan2cad_inspect import main

    sys.exit(main(sys.argv[2:]))
