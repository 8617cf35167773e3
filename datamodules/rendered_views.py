"""Rendered depth/normal views of a mesh source from viewpoints on a sphere around the object.

This is DeepDDF's training data (supplement A.2: views from the canonical unit sphere, 60° field of
view, 200 views per instance). Viewpoints are deterministic in (seed, instance, view) and every
camera looks at the object's origin with world +Y as image up.

Rendering happens in ``__getitem__``: with ``num_workers > 0`` each worker process renders with its
own GL context, made lazily. Use ``multiprocessing_context="spawn"`` (or ``"forkserver"``): workers
forked from a process that has used EGL cannot render (shapes.rendering raises a clear error in that
case).
"""

from __future__ import annotations

import numpy as np
import torch
from torch.utils.data import Dataset

from geometry.cameras import intrinsics_from_fov, look_at
from shapes.rendering import DepthNormalRenderer


class RenderedViewsDataset(Dataset):
    """``len(source) × views_per_instance`` items, item ``i`` = view ``i % V`` of instance ``i //
    V``.

    Args:
        source: a mesh source (:mod:`shapes.sources`): ``len()``, ``mesh(index)``.
        views_per_instance: V.
        height, width: image size. fov_degrees: horizontal field of view.
        radius: distance of the viewpoints from the object origin (1 = the canonical sphere).
        seed: viewpoint seed.

    Items are dicts of tensors: ``depth`` (H, W) float32 z-depth (0 = background), ``mask`` (H, W)
    bool, ``normals`` (H, W, 3) float32 camera-frame (OpenCV) unit normals, ``intrinsics`` (3, 3),
    ``cam_to_world`` (4, 4) (world = the object's canonical frame), ``instance`` and ``view``
    (int64).
    """

    def __init__(
        self,
        source,
        views_per_instance: int = 200,
        height: int = 512,
        width: int = 512,
        fov_degrees: float = 60.0,
        radius: float = 1.0,
        seed: int = 0,
    ):
        if views_per_instance <= 0:
            raise ValueError(f"views_per_instance must be positive, got {views_per_instance}")
        self.source, self.views_per_instance, self.radius, self.seed = (
            source,
            views_per_instance,
            radius,
            seed,
        )
        self.intrinsics = intrinsics_from_fov(fov_degrees, height, width)
        self.renderer = DepthNormalRenderer(height, width)

    def __len__(self) -> int:
        return len(self.source) * self.views_per_instance

    def camera_pose(self, instance: int, view: int) -> torch.Tensor:
        """(4, 4) ``T_world_cam`` of view ``view`` of ``instance``: uniform on the sphere, looking
        at 0."""
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, instance, view]))
        direction = rng.standard_normal(3)
        eye = torch.from_numpy(self.radius * direction / np.linalg.norm(direction))
        return look_at(eye, torch.zeros(3, dtype=torch.float64)).float()

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        if not 0 <= index < len(self):
            raise IndexError(f"index {index} out of range for {len(self)} views")
        instance, view = divmod(index, self.views_per_instance)
        pose = self.camera_pose(instance, view)
        rendered = self.renderer.render(
            self.source.mesh(instance), self.intrinsics.numpy(), pose.numpy()
        )
        return {
            "depth": torch.from_numpy(rendered.depth),
            "mask": torch.from_numpy(rendered.mask),
            "normals": torch.from_numpy(rendered.normals),
            "intrinsics": self.intrinsics,
            "cam_to_world": pose,
            "instance": torch.tensor(instance),
            "view": torch.tensor(view),
        }
