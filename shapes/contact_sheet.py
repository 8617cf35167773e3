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


def render_showcase(
    mesh: trimesh.Trimesh, size: int, distance: float = 1.8, fov_degrees: float = 40.0
) -> RenderedView:
    """Render a canonical mesh from the showcase viewpoint at ``distance`` from its origin."""
    direction = torch.tensor(SHOWCASE_DIRECTION, dtype=torch.float64)
    eye = distance * direction / direction.norm()
    pose = look_at(eye, torch.zeros(3, dtype=torch.float64)).numpy()
    intrinsics = intrinsics_from_fov(fov_degrees, size, size).numpy()
    return DepthNormalRenderer(size, size).render(mesh, intrinsics, pose)


def depth_to_rgb(
    depth: np.ndarray, mask: np.ndarray, value_range: tuple[float, float] | None = None
) -> np.ndarray:
    """(H, W) depth → (H, W, 3) float image through viridis, near = bright, off-mask white.

    ``value_range`` fixes the (near, far) of the colour scale, e.g. to compare two images; by
    default the masked depth's own range.
    """
    from matplotlib import colormaps

    rgb = np.ones((*depth.shape, 3))
    if mask.any():
        values = depth[mask]
        near, far = value_range or (float(values.min()), float(values.max()))
        rgb[mask] = colormaps["viridis"](
            1.0 - np.clip((values - near) / max(far - near, 1e-9), 0, 1)
        )[:, :3]
    return rgb


def normals_to_rgb(normals: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(H, W, 3) camera-frame normals → (H, W, 3) float image in normal-map colours, off-mask white.

    Red = right, green = up, blue = towards the viewer (OpenCV y and z flipped to OpenGL's).
    """
    rgb = np.ones((*mask.shape, 3))
    rgb[mask] = np.clip((normals[mask] * np.array([1.0, -1.0, -1.0]) + 1.0) / 2.0, 0, 1)
    return rgb


def write_contact_sheet(rows: list[tuple[str, list[RenderedView]]], path: Path) -> Path:
    """Write a PNG with, per labelled row of views, one line of depth images and one of normals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    columns = max(len(views) for _, views in rows)
    figure, axes = plt.subplots(
        2 * len(rows), columns, figsize=(1.6 * columns, 1.6 * 2 * len(rows)), squeeze=False
    )
    for row, (label, views) in enumerate(rows):
        for column in range(columns):
            for line in range(2):
                axis = axes[2 * row + line, column]
                axis.set_xticks([])
                axis.set_yticks([])
                if column < len(views):
                    view = views[column]
                    axis.imshow(
                        depth_to_rgb(view.depth, view.mask)
                        if line == 0
                        else normals_to_rgb(view.normals, view.mask)
                    )
                if column == 0:
                    axis.set_ylabel(f"{label}\n{('depth', 'normals')[line]}", fontsize=8)
    figure.tight_layout()
    path = Path(path)
    figure.savefig(path, dpi=100)
    plt.close(figure)
    return path
