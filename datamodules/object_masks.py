"""Per-frame object masks of real scans from the aligned CAD model, as public Scan2CAD pipelines
make them.

The Scan2CAD-aligned CAD model is rendered into the frame with the project's renderer
(:class:`shapes.rendering.DepthNormalRenderer`) and a pixel belongs to the object where the model is
rendered, the sensor measured a depth, and the two depths agree: ``rendered ∧ observed > 0 ∧
|z_rendered − z_observed| ≤ tolerance``. Pixels where something nearer hides the object (an occluder
the CAD scene lacks) or where the alignment misses the observed surface fall out; the floor and
walls around it are never rendered, so never in.

ScanNet's own instance masks are not used: mapping ScanNet instances to Scan2CAD models needs
ScanNet's aggregation and segmentation files, which is left for later.

Frames: cameras ``T_world_cam`` in the OpenCV convention, world = the scan's coordinates (metres);
the mesh in the canonical object frame, placed by ``T_world_obj = [[R·diag(s), p], [0, 1]]``
(docs/conventions.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from shapes.rendering import DepthNormalRenderer


@dataclass(frozen=True)
class ObjectMask:
    """One object's mask in one frame.

    Attributes:
        mask: (H, W) bool, the kept pixels: rendered, measured, and depths within the tolerance.
        rendered_pixels: how many pixels the model covers when rendered (before the depth test).
        kept_pixels: how many pixels ``mask`` holds.
    """

    mask: np.ndarray
    rendered_pixels: int
    kept_pixels: int


@dataclass(frozen=True)
class MaskPolicy:
    """How masks are made and when an object counts as seen.

    Attributes:
        tolerance: the largest ``|z_rendered − z_observed|`` of a kept pixel, metres (0.1).
        min_pixels: the fewest kept pixels of a visible object (400, for 640×480 depth images: 0.13
            % of the image). An object with fewer kept pixels is "not visible in that frame".
    """

    tolerance: float = 0.1
    min_pixels: int = 400

    def __post_init__(self):
        if not (np.isfinite(self.tolerance) and self.tolerance > 0):
            raise ValueError(f"tolerance must be positive and finite, got {self.tolerance}")
        if self.min_pixels < 1:
            raise ValueError(f"min_pixels must be at least 1, got {self.min_pixels}")

    def visible(self, mask: ObjectMask) -> bool:
        """Whether the object is visible in the frame of ``mask``: at least ``min_pixels`` kept
        pixels."""
        return mask.kept_pixels >= self.min_pixels


def object_mask(
    renderer: DepthNormalRenderer,
    mesh: trimesh.Trimesh,
    obj_to_world: np.ndarray,
    intrinsics: np.ndarray,
    cam_to_world: np.ndarray,
    observed_depth: np.ndarray,
    tolerance: float = 0.1,
) -> ObjectMask:
    """The pixels of one frame where the aligned model is rendered and agrees with the observed
    depth.

    Args:
        renderer: renders at the depth image's size ``(renderer.height, renderer.width)``.
        mesh: the CAD model in its canonical object frame.
        obj_to_world: (4, 4) ``T_world_obj``, the alignment (anisotropic scale allowed, no shear).
        intrinsics: (3, 3) ``K`` of the depth image, pixel centres at integer coordinates.
        cam_to_world: (4, 4) rigid ``T_world_cam`` (OpenCV axes).
        observed_depth: (H, W) measured z-depth, metres, 0 = no measurement.
        tolerance: the largest ``|z_rendered − z_observed|`` of a kept pixel, metres.

    Returns:
        The :class:`ObjectMask`.

    Raises:
        ValueError: for a depth image of another size than the renderer's, non-finite or negative
            depth, a non-positive tolerance; the renderer refuses non-finite or malformed poses and
            intrinsics by name.
    """
    observed = np.asarray(observed_depth)
    if observed.shape != (renderer.height, renderer.width):
        raise ValueError(
            f"observed_depth has shape {observed.shape}, the renderer draws "
            f"{(renderer.height, renderer.width)}"
        )
    if not np.isfinite(observed).all():
        raise ValueError("observed_depth contains NaN or inf")
    if (observed < 0).any():
        raise ValueError("observed_depth must be non-negative (0 = no measurement)")
    if not (np.isfinite(tolerance) and tolerance > 0):
        raise ValueError(f"tolerance must be positive and finite, got {tolerance}")
    rendered = renderer.render(mesh, intrinsics, cam_to_world, obj_to_world)
    mask = rendered.mask & (observed > 0) & (np.abs(rendered.depth - observed) <= tolerance)
    return ObjectMask(
        mask=mask, rendered_pixels=int(rendered.mask.sum()), kept_pixels=int(mask.sum())
    )
