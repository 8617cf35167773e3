"""The synthetic TransPoser trajectory dataset (supplement B.4): K = 5 rendered depth views of a
scaled instance.

Per trajectory (deterministic in ``(seed, instance, trajectory[, epoch])``):

1. the ground-truth scale ``s``: three per-axis factors U[0.8, 1.2] applied to the canonical
   (unit-diagonal, bbox-centred) shape — anisotropic, as the 9-DoF pose has;
2. a camera path around the scaled object (:mod:`datamodules.trajectory_sampler`: the 0.3 grid in
   the upper hemisphere of radius 1.5, moves of ≤ 2 grid steps per axis, ≥ 2 % object pixels), in
   the object-centred frame ``O`` where ``T_O_obj = diag(s)``; every accepted view is rendered
   (128², 50° horizontal field of view) and its mask is the final ≥ 2 % check;
3. everything re-expressed in the world frame = camera 0 (docs/conventions.md): ``T_world_cam_k =
   T_O_cam0⁻¹ T_O_cam_k`` (view 0 is exactly the identity) and ``T_world_obj = T_O_cam0⁻¹ diag(s)``,
   i.e. ``R = R_O_cam0ᵀ``, ``p = −R_O_cam0ᵀ t_O_cam0``.

**Epochs and workers.** A training set (``fresh_each_epoch=True``) draws a new trajectory per
instance per epoch. The epoch travels *in the index*: :class:`EpochTrajectorySampler` (Lightning
calls its ``set_epoch``, also through its DDP wrapper) yields ``(index, epoch)`` pairs and
``dataset[(index, epoch)]`` renders that epoch's trajectory; a plain ``dataset[index]`` is epoch 0.
Nothing in the dataset changes between epochs, so it works with ``spawn`` workers, persistent or not
(a ``set_epoch`` on the dataset would not reach persistent workers' copies). Fixed sets
(``fresh_each_epoch=False``, validation and test) ignore the epoch.

**Determinism.** The visibility check renders, so a view whose mask is within a pixel of the 2 %
threshold could be accepted by one GL driver and rejected by another; on one machine the
trajectories are reproducible.
"""

from __future__ import annotations

import numpy as np
import torch
from torch.utils.data import Dataset, Sampler

from datamodules.trajectory_sampler import sample_camera_path
from geometry.cameras import intrinsics_from_fov
from geometry.crops import mask_box
from geometry.rotations import SYMMETRY_LABELS
from geometry.transforms import invert_rigid
from shapes.rendering import DepthNormalRenderer

_FIXED, _FRESH = 0, 1  # seed-stream tags


class EpochTrajectorySampler(Sampler[tuple[int, int]]):
    """Every item once per epoch, as ``(index, epoch)``, shuffled deterministically in ``(seed,
    epoch)``."""

    def __init__(self, num_items: int, seed: int = 0, shuffle: bool = True):
        self.num_items, self.seed, self.shuffle, self.epoch = num_items, seed, shuffle, 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return self.num_items

    def __iter__(self):
        order = np.arange(self.num_items)
        if self.shuffle:
            order = np.random.default_rng(
                np.random.SeedSequence([self.seed, self.epoch])
            ).permutation(order)
        return iter([(int(i), self.epoch) for i in order])


class TrajectoryDataset(Dataset):
    """``len(instances) × trajectories_per_instance`` trajectories; item ``i`` = trajectory ``i %
    T`` of instance ``instances[i // T]``.

    Args:
        source: a mesh source (:mod:`shapes.sources`): ``len``, ``mesh(i)``, ``keys``,
            ``symmetries``.
        trajectories_per_instance: T (1 for training, 8 validation, 16 test — supplement B.4).
        views_per_trajectory: K (5). image_size: square image side (128). fov_degrees: horizontal
            (50).
        radius, grid_step, max_move, min_object_fraction: 1.5, 0.3, 2, 0.02 (B.4;
            :func:`~datamodules.trajectory_sampler.sample_camera_path`).
        scale_range: per-axis ground-truth scale factors U[0.8, 1.2] (B.4).
        seed: trajectory seed.
        fresh_each_epoch: draw a new trajectory every epoch (training) or keep them fixed.
        instances: indices into ``source`` to use (default all); seeds use the source index, so an
            instance's trajectories do not depend on which others are present.
        has_latents: the source is DeepDDF's training source, whose index is the DeepDDF latent
            index: ``latent_index`` = ``instance``; else -1 (test instances have no latents).
        clearance, max_roll_degrees: see :mod:`datamodules.trajectory_sampler`.

    Items (K views, H = W = image_size): ``depth`` (K, H, W) float32 z-depth (0 = background),
    ``mask`` (K, H, W) bool, ``intrinsics`` (K, 3, 3), ``cam_to_world`` (K, 4, 4) ``T_world_cam``
    (world = camera 0), ``boxes`` (K, 4) float32 ``(x0, y0, x1, y1)``: the mask's tight box in
    continuous pixel coordinates (pixel centres are integers, so mask columns ``u0 … u1`` give ``x0
    = u0 − 0.5``, ``x1 = u1 + 0.5``, the box is ``x1 − x0`` pixels wide;
    ``geometry.crops.mask_box``'s convention, the full image being ``[−0.5, W − 0.5] × [−0.5, H −
    0.5]``); the ground-truth pose ``rotation`` (3, 3), ``scale`` (3,), ``translation`` (3,) and
    ``obj_to_world`` (4, 4) = ``[[R·diag(s), p], [0, 1]]``; int64 ``instance`` (index into
    ``source``), ``latent_index``, ``trajectory``, ``symmetry`` (index into
    ``geometry.rotations.SYMMETRY_LABELS``); ``key`` (str).
    """

    def __init__(
        self,
        source,
        trajectories_per_instance: int,
        views_per_trajectory: int = 5,
        image_size: int = 128,
        fov_degrees: float = 50.0,
        radius: float = 1.5,
        grid_step: float = 0.3,
        max_move: int = 2,
        min_object_fraction: float = 0.02,
        scale_range: tuple[float, float] = (0.8, 1.2),
        seed: int = 0,
        fresh_each_epoch: bool = False,
        instances=None,
        has_latents: bool = True,
        clearance: float = 0.1,
        max_roll_degrees: float = 10.0,
    ):
        if trajectories_per_instance < 1 or views_per_trajectory < 1:
            raise ValueError(
                "need trajectories_per_instance ≥ 1 and views_per_trajectory ≥ 1, got "
                f"{trajectories_per_instance}, {views_per_trajectory}"
            )
        if not 0.0 < scale_range[0] <= scale_range[1]:
            raise ValueError(f"scale_range must satisfy 0 < low ≤ high, got {scale_range}")
        if not 0.0 < min_object_fraction < 1.0:
            raise ValueError(f"min_object_fraction must lie in (0, 1), got {min_object_fraction}")
        self.source = source
        self.instances = (
            list(range(len(source))) if instances is None else [int(i) for i in instances]
        )
        if any(not 0 <= i < len(source) for i in self.instances):
            raise ValueError(f"instances must index the source (0 … {len(source) - 1})")
        self.trajectories_per_instance, self.views = trajectories_per_instance, views_per_trajectory
        self.image_size, self.seed, self.fresh_each_epoch, self.has_latents = (
            image_size,
            seed,
            fresh_each_epoch,
            has_latents,
        )
        self.scale_range = (float(scale_range[0]), float(scale_range[1]))
        self.path_options = dict(
            radius=radius,
            grid_step=grid_step,
            max_move=max_move,
            min_object_fraction=min_object_fraction,
            clearance=clearance,
            max_roll_degrees=max_roll_degrees,
        )
        self.intrinsics = intrinsics_from_fov(
            fov_degrees, image_size, image_size, dtype=torch.float64
        )
        self.renderer = DepthNormalRenderer(image_size, image_size)

    def __len__(self) -> int:
        return len(self.instances) * self.trajectories_per_instance

    def _rng(self, instance: int, trajectory: int, epoch: int) -> np.random.Generator:
        words = (
            [self.seed, _FRESH, instance, trajectory, epoch]
            if self.fresh_each_epoch
            else [self.seed, _FIXED, instance, trajectory]
        )
        return np.random.default_rng(np.random.SeedSequence(words))

    def __getitem__(self, index) -> dict:
        index, epoch = (index, 0) if np.ndim(index) == 0 else (int(index[0]), int(index[1]))
        if not 0 <= index < len(self):
            raise IndexError(f"index {index} out of range for {len(self)} trajectories")
        position, trajectory = divmod(int(index), self.trajectories_per_instance)
        instance = self.instances[position]
        key = self.source.keys[instance]
        rng = self._rng(instance, trajectory, epoch)
        mesh = self.source.mesh(instance)
        low, high = np.asarray(mesh.bounds, np.float64)
        scale = rng.uniform(*self.scale_range, size=3)
        obj_to_objframe = np.diag([*scale, 1.0])
        intrinsics = self.intrinsics.numpy()
        size = self.image_size
        rendered = {}

        def accept(view: int, cam_to_objframe: np.ndarray) -> bool:
            image = self.renderer.render(mesh, intrinsics, cam_to_objframe, obj_to_objframe)
            if image.mask.mean() < self.path_options["min_object_fraction"]:
                return False
            rendered[view] = image
            return True

        try:
            path = sample_camera_path(
                rng,
                low * scale,
                high * scale,
                self.views,
                intrinsics,
                (size, size),
                accept=accept,
                **self.path_options,
            )
        except RuntimeError as error:
            raise RuntimeError(
                f"trajectory {trajectory} of instance {instance} ({key}): {error}"
            ) from error
        objframe_to_world = invert_rigid(
            torch.from_numpy(path.cam_to_objframe[0])
        ).numpy()  # T_O_cam0⁻¹
        cam_to_world = objframe_to_world @ path.cam_to_objframe
        cam_to_world[0] = np.eye(4)
        masks = np.stack([rendered[k].mask for k in range(self.views)])
        obj_to_world = objframe_to_world @ obj_to_objframe
        return {
            "depth": torch.from_numpy(np.stack([rendered[k].depth for k in range(self.views)])),
            "mask": torch.from_numpy(masks),
            "intrinsics": self.intrinsics.float().expand(self.views, 3, 3).clone(),
            "cam_to_world": torch.from_numpy(cam_to_world).float(),
            "boxes": mask_box(torch.from_numpy(masks)).float(),
            "rotation": torch.from_numpy(objframe_to_world[:3, :3].copy()).float(),
            "scale": torch.from_numpy(scale).float(),
            "translation": torch.from_numpy(objframe_to_world[:3, 3].copy()).float(),
            "obj_to_world": torch.from_numpy(obj_to_world).float(),
            "instance": torch.tensor(instance),
            "latent_index": torch.tensor(instance if self.has_latents else -1),
            "trajectory": torch.tensor(trajectory),
            "symmetry": torch.tensor(SYMMETRY_LABELS.index(self.source.symmetries[instance])),
            "key": key,
        }
