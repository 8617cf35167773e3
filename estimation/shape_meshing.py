"""A mesh of an estimated shape: DeepDDF's depth views carved into a voxel grid, then marching
cubes.

A voxel of the grid ``[-bound, bound]³`` (the canonical object lies within the unit-diagonal box, so
0.55 holds it) is **occupied** unless some view sees through it: it projects into that view's image,
and there the view shows background (outside the mask) or a surface more than half a voxel behind
its centre. What no view sees through stays occupied, so concavities hidden from every view are
filled (a depth-aware visual hull); with the six octahedron views of the paper's shape evaluation
that leaves the object closed. The surface is the 0.5 level of the occupancy, by scikit-image's
marching cubes.
"""

from __future__ import annotations

import numpy as np
import torch
import trimesh
from skimage.measure import marching_cubes

from estimation.shape_inference import OCTAHEDRON_DIRECTIONS, render_views
from geometry.transforms import invert_affine, transform_points
from networks.deepddf import DeepDDF


def carve_occupancy(
    depth: torch.Tensor,
    mask: torch.Tensor,
    intrinsics: torch.Tensor,
    cam_to_obj: torch.Tensor,
    resolution: int = 64,
    bound: float = 0.55,
) -> torch.Tensor:
    """(R, R, R) bool occupancy (indexed x, y, z) of the grid of voxel centres in ``[-bound,
    bound]³``.

    Args:
        depth: (V, H, W) z-depth of each view (object units). mask: (V, H, W) bool.
        intrinsics: (3, 3) or (V, 3, 3). cam_to_obj: (V, 4, 4) camera → object frame (OpenCV axes).
    """
    views, height, width = depth.shape
    axis = (torch.arange(resolution, dtype=depth.dtype) + 0.5) / resolution * 2 * bound - bound
    grid = torch.stack(torch.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    voxel = 2 * bound / resolution
    intrinsics = intrinsics.expand(views, 3, 3).to(depth)
    seen_through = torch.zeros(len(grid), dtype=torch.bool)
    for v in range(views):
        # (N, 3) camera frame
        points = transform_points(invert_affine(cam_to_obj[v].to(depth)), grid)
        z = points[:, 2]
        pixels = points @ intrinsics[v].T
        u = torch.round(pixels[:, 0] / z.clamp_min(1e-9)).long()
        w = torch.round(pixels[:, 1] / z.clamp_min(1e-9)).long()
        inside = (z > 0) & (u >= 0) & (u < width) & (w >= 0) & (w < height)
        u, w = u.clamp(0, width - 1), w.clamp(0, height - 1)
        hit, observed = mask[v, w, u], depth[v, w, u]
        seen_through |= inside & (~hit | (z < observed - voxel / 2))
    return ~seen_through.reshape(resolution, resolution, resolution)


def occupancy_mesh(occupancy: torch.Tensor, bound: float = 0.55) -> trimesh.Trimesh:
    """The 0.5 level of an (R, R, R) occupancy of :func:`carve_occupancy`'s grid, in object
    coordinates; an empty mesh when nothing (or everything) is occupied."""
    resolution = occupancy.shape[0]
    if not occupancy.any() or occupancy.all():
        return trimesh.Trimesh()
    voxel = 2 * bound / resolution
    padded = np.pad(occupancy.numpy().astype(np.float32), 1)  # closed at the grid's border
    vertices, faces, _, _ = marching_cubes(padded, level=0.5, spacing=(voxel, voxel, voxel))
    # padded index 1 is the first voxel centre, at -bound + voxel / 2
    vertices = vertices - bound - voxel / 2
    return trimesh.Trimesh(vertices, faces[:, ::-1], process=True)  # outward normals


def shape_mesh(
    model: DeepDDF,
    latent: torch.Tensor,
    image_size: int = 64,
    resolution: int = 64,
    bound: float = 0.55,
) -> trimesh.Trimesh:
    """The mesh of DeepDDF's shape for one latent (Z,), in the canonical object frame, from its six
    octahedron views (:func:`estimation.shape_inference.render_views`)."""
    views = render_views(model, latent, image_size, directions=OCTAHEDRON_DIRECTIONS)
    occupancy = carve_occupancy(
        views["depth"].cpu(),
        views["mask"].cpu(),
        views["intrinsics"].cpu(),
        views["cam_to_obj"].cpu(),
        resolution,
        bound,
    )
    return occupancy_mesh(occupancy, bound)
