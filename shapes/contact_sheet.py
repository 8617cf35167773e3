"""A contact sheet of rendered depth and normal images, for a person to look at the embedded data.

(matplotlib is used here for the figure; it is the one plotting dependency of the project.)
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import trimesh

from geometry.cameras import intrinsics_from_fov, look_at
from shapes.rendering import DepthNormalRenderer, RenderedView

SHOWCASE_DIRECTION = (-0.75, 0.6, -1.0)
"""A three-quarter view from the front (−Z), the left and above."""


def render_showcase(mesh: trimesh.Trimesh, size: int, distance: float = 1.8, fov_degrees: float = 40.0) -> RenderedView:
    """Render a canonical mesh from the showcase viewpoint at ``distance`` from its origin."""
    direction = torch.tensor(SHOWCASE_DIRECTION, dtype=torch.float64)
    eye = distance * direction / direction.norm()
    pose = look_at(eye, torch.zeros(3, dtype=torch.float64)).numpy()
    intrinsics = intrinsics_from_fov(fov_degrees, size, size).numpy()
    return DepthNormalRenderer(size, size).render(mesh, intrinsics, pose)


def depth_to_rgb(view: RenderedView) -> np.ndarray:
    """(H, W, 3) float image: depth through viridis, near = bright, background white."""
    from matplotlib import colormaps

    rgb = np.ones((*view.depth.shape, 3))
    if view.mask.any():
        depth = view.depth[view.mask]
        span = max(float(depth.max() - depth.min()), 1e-9)
        rgb[view.mask] = colormaps["viridis"](1.0 - (depth - depth.min()) / span)[:, :3]
    return rgb


def normals_to_rgb(view: RenderedView) -> np.ndarray:
    """(H, W, 3) float image of camera-frame normals in the usual normal-map colours, background white.

    Red = right, green = up, blue = towards the viewer (OpenCV y and z flipped to OpenGL's).
    """
    rgb = np.ones((*view.depth.shape, 3))
    rgb[view.mask] = (view.normals[view.mask] * np.array([1.0, -1.0, -1.0]) + 1.0) / 2.0
    return rgb


def write_contact_sheet(rows: list[tuple[str, list[RenderedView]]], path: Path) -> Path:
    """Write a PNG with, per labelled row of views, one line of depth images and one of normals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    columns = max(len(views) for _, views in rows)
    figure, axes = plt.subplots(2 * len(rows), columns, figsize=(1.6 * columns, 1.6 * 2 * len(rows)), squeeze=False)
    for row, (label, views) in enumerate(rows):
        for column in range(columns):
            for line, to_rgb in enumerate((depth_to_rgb, normals_to_rgb)):
                axis = axes[2 * row + line, column]
                axis.set_xticks([])
                axis.set_yticks([])
                if column < len(views):
                    axis.imshow(to_rgb(views[column]))
                if column == 0:
                    axis.set_ylabel(f"{label}\n{('depth', 'normals')[line]}", fontsize=8)
    figure.tight_layout()
    path = Path(path)
    figure.savefig(path, dpi=100)
    plt.close(figure)
    return path
