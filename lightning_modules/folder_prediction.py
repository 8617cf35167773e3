"""Shape and pose of one object from a folder of depth frames, with a trained TransPoser checkpoint.

``python cli.py predict_folder --checkpoint C --folder F --out O`` (:func:`predict_folder`): the frames of
``F`` (layout: :mod:`estimation.depth_folder`) go one by one through
:meth:`TransPoserModule.online_estimator`; ``O`` receives

- ``estimates.json`` — the estimate after every frame (translation, rotation, scale, latent, silhouette
  mismatch per view so far, frames, iterations), in the folder's world frame, units stated in the file;
- ``shape.ply`` — the final latent's DeepDDF point cloud (:func:`estimation.shape_inference.fuse_point_cloud`)
  placed in the world frame by the final pose, ``x_world = R (s ⊙ x_obj) + p``;
- ``overlays/<frame>.png`` — per frame: the observed depth on the mask | the estimate's DeepDDF depth
  rendered in that camera after that frame | their absolute difference (grey: only one of the two
  silhouettes covers the pixel), each with its colour scale in metres.

Every file is written whole or not at all (:func:`lightning_modules.run_outputs.atomic_file`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from estimation.depth_folder import frame_names, read_depth_folder
from estimation.online import OnlineEstimate, OnlineEstimator
from estimation.shape_inference import fuse_point_cloud
from estimation.shape_meshing import shape_mesh
from geometry.transforms import invert_affine, sim3_matrix, transform_points
from lightning_modules.run_outputs import atomic_file, save_figure_atomic, write_ply_atomic, write_text_atomic
from lightning_modules.shipped_weights import verify_if_listed
from lightning_modules.transposer_module import TransPoserModule
from networks.deepddf import DeepDDF
from networks.deepddf_rendering import render_depth

ESTIMATES_FORMAT = "transposer.predict_folder.v1"
OVERLAY_DPI = 100
OVERLAY_PANEL_PX, OVERLAY_GAP_PX, OVERLAY_TOP_PX, OVERLAY_BOTTOM_PX = 300, 20, 34, 62
"""Overlay layout in pixels: three panels 300 wide, gaps of 20, room for titles above and colour bars below."""


def overlay_size(height: int, width: int) -> tuple[int, int]:
    """(height, width) in pixels of the overlay PNG of a ``height`` × ``width`` frame."""
    image = round(OVERLAY_PANEL_PX * height / width)
    return OVERLAY_TOP_PX + image + OVERLAY_BOTTOM_PX, 3 * OVERLAY_PANEL_PX + 4 * OVERLAY_GAP_PX


def estimate_record(name: str, estimate: OnlineEstimate) -> dict:
    """The JSON record of the estimate after frame ``name``."""
    return {"frame": name, "translation": estimate.translation.tolist(), "rotation": estimate.rotation.tolist(),
            "scale": estimate.scale.tolist(), "latent": estimate.latent.tolist(),
            "silhouette_mismatch": estimate.silhouette_mismatch.tolist(), "frames": estimate.frames,
            "iterations": estimate.iterations}


def object_to_world(estimate: OnlineEstimate) -> torch.Tensor:
    """(4, 4) ``T_world_obj = [[R·diag(s), p], [0, 1]]`` of an estimate."""
    return sim3_matrix(estimate.rotation, estimate.scale, estimate.translation)


def predict_folder(*, checkpoint: Path, folder: Path, out: Path, iterations_per_frame: int | None = None,
                   fusion_size: int = 64, device: str = "cpu") -> dict[str, Path | list[Path]]:
    """Estimate one object's shape and pose from the depth frames of ``folder``; write the results to ``out``.

    Keyword arguments only, so that the command line spells them ``--checkpoint C --folder F --out O``.

    Args:
        checkpoint: a TransPoser checkpoint (it carries its frozen DeepDDF and latents).
        folder: the frames (:mod:`estimation.depth_folder`: ``depth/``, ``mask/``, ``pose/``, ``intrinsics.txt``).
        out: the output folder (created; files of the same names are replaced, others left, except overlays of
            frames that are not in ``folder``: ``out/overlays/`` holds this run's frames only).
        iterations_per_frame: iterations after each new frame (default: the checkpoint's ``views_every``).
        fusion_size: image size of the six DeepDDF views fused into ``shape.ply`` and carved into
            ``shape_mesh.ply`` (:mod:`estimation.shape_meshing`, a 64³ grid).
        device: where to run, e.g. ``cpu`` or ``cuda``.

    Returns:
        ``{"estimates": out/estimates.json, "shape": out/shape.ply (points), "mesh": out/shape_mesh.ply (triangle
        mesh), "overlays": [out/overlays/<frame>.png, …]}``, shapes in the world frame.
    """
    folder, out = Path(folder), Path(out)
    if fusion_size < 2:
        raise ValueError(f"--fusion_size must be at least 2 (pixels of each fused DeepDDF view), got {fusion_size}")
    if iterations_per_frame is not None and iterations_per_frame < 1:
        raise ValueError(f"--iterations_per_frame must be at least 1, got {iterations_per_frame}")
    verify_if_listed(checkpoint)  # the shipped weights: checked against their SHA256SUMS, as the demo does
    names, frames = frame_names(folder), read_depth_folder(folder)  # read (and checked) before the model loads
    for name, frame in zip(names, frames, strict=True):  # the estimation loop's checks, also before
        OnlineEstimator.check_frame(*frame, f"{folder / 'depth' / name}.png")
    module = TransPoserModule.load_from_checkpoint(checkpoint, map_location=device).eval()
    estimator = module.online_estimator(iterations_per_frame)
    (out / "overlays").mkdir(parents=True, exist_ok=True)
    for stale in set((out / "overlays").glob("*.png")) - {out / "overlays" / f"{name}.png" for name in names}:
        stale.unlink()  # an earlier run's frame: the overlays are this run's
    records, overlays, estimate = [], [], None
    for name, frame in zip(names, frames, strict=True):
        depth, mask, intrinsics, world_from_camera = (part.to(device) for part in frame)
        estimate = estimator.add_frame(depth, mask, intrinsics, world_from_camera,
                                       name=f"{folder / 'depth' / name}.png")
        records.append(estimate_record(name, estimate))
        rendered = render_estimate(module.deepddf, estimate, intrinsics, world_from_camera, *depth.shape)
        overlays.append(write_overlay(out / "overlays" / f"{name}.png", name, depth.cpu().numpy(),
                                      mask.cpu().numpy(), *rendered, estimate))
    estimates = write_text_atomic(out / "estimates.json", json.dumps({
        "format": ESTIMATES_FORMAT, "checkpoint": str(checkpoint), "folder": str(folder),
        "iterations_per_frame": estimator.iterations_per_frame,
        "conventions": {
            "frame": "the folder's world frame (that of pose/<frame>.txt, T_world_cam); OpenCV cameras",
            "pose": "x_world = rotation @ (scale * x_obj) + translation; x_obj in DeepDDF's canonical frame "
                    "(bbox-centred, unit bbox diagonal, +Y up, -Z front)",
            "translation": "(3,) world units (metres: depth PNGs are millimetres)",
            "rotation": "(3, 3) rows of R", "scale": "(3,) world units per canonical unit, per object axis",
            "latent": "(Z,) DeepDDF shape code",
            "silhouette_mismatch": "per frame seen so far: the fraction of its crop where exactly one of the "
                                   "observed and the rendered masks is set (0 = the silhouettes agree)",
            "frames": "frames seen so far", "iterations": "estimation iterations run so far"},
        "estimates": records}, indent=1) + "\n")
    shape = write_world_cloud(out / "shape.ply", module.deepddf, estimate, fusion_size)
    mesh = write_world_mesh(out / "shape_mesh.ply", module.deepddf, estimate, fusion_size)
    print(f"{len(records)} frames: wrote {estimates}, {shape}, {mesh} and {len(overlays)} overlays in "
          f"{out / 'overlays'}")
    return {"estimates": estimates, "shape": shape, "mesh": mesh, "overlays": overlays}


def world_cloud(deepddf: DeepDDF, estimate: OnlineEstimate, fusion_size: int = 64) -> torch.Tensor:
    """(N, 3) the estimate's fused DeepDDF point cloud in the world frame (``x_world = R (s ⊙ x_obj) + p``)."""
    cloud = fuse_point_cloud(deepddf, estimate.latent[None], fusion_size)[0]
    return transform_points(object_to_world(estimate), cloud)


def write_world_cloud(path: Path, deepddf: DeepDDF, estimate: OnlineEstimate, fusion_size: int = 64) -> Path:
    """:func:`world_cloud` as a PLY point cloud at ``path`` (atomically; a latent with no surface gives 0 points)."""
    return write_ply_atomic(world_cloud(deepddf, estimate, fusion_size), path)


EMPTY_MESH_PLY = (b"ply\nformat binary_little_endian 1.0\nelement vertex 0\nproperty float x\nproperty float y\n"
                  b"property float z\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n")
"""A valid PLY triangle mesh with no vertices (trimesh cannot export an empty one)."""


def write_world_mesh(path: Path, deepddf: DeepDDF, estimate: OnlineEstimate, fusion_size: int = 64) -> Path:
    """The estimate's shape as a triangle mesh (:func:`estimation.shape_meshing.shape_mesh`) in the world frame,
    a PLY at ``path`` written atomically (no surface: a mesh of 0 vertices)."""
    mesh = shape_mesh(deepddf, estimate.latent, fusion_size)
    with atomic_file(path) as temporary:
        if len(mesh.faces) == 0:
            temporary.write_bytes(EMPTY_MESH_PLY)
        else:
            mesh.apply_transform(object_to_world(estimate).double().cpu().numpy())
            temporary.write_bytes(mesh.export(file_type="ply"))
    return Path(path)


def render_estimate(deepddf: DeepDDF, estimate: OnlineEstimate, intrinsics: torch.Tensor,
                    world_from_camera: torch.Tensor, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """The estimate's DeepDDF z-depth (H, W) and mask (H, W) in the camera ``(K, T_world_cam)``."""
    cam_to_obj = invert_affine(object_to_world(estimate)) @ world_from_camera
    with torch.no_grad():
        image = render_depth(deepddf, estimate.latent[None], intrinsics[None], cam_to_obj[None], height, width)
    return image.depth[0].cpu().numpy(), image.mask[0].cpu().numpy()


def write_overlay(path: Path, name: str, depth: np.ndarray, mask: np.ndarray, rendered: np.ndarray,
                  rendered_mask: np.ndarray, estimate: OnlineEstimate) -> Path:
    """Observed | rendered | |difference| as one PNG of :func:`overlay_size` (atomically)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import colormaps

    observed_mask = mask & (depth > 0)
    both, either = observed_mask & rendered_mask, observed_mask ^ rendered_mask
    values = np.concatenate([depth[observed_mask], rendered[rendered_mask]])
    near, far = (float(values.min()), float(values.max())) if len(values) else (0.0, 1.0)
    far = max(far, near + 1e-3)
    difference = np.where(both, np.abs(depth - rendered), np.nan)
    height_px, width_px = overlay_size(*depth.shape)
    figure = plt.figure(figsize=(width_px / OVERLAY_DPI, height_px / OVERLAY_DPI), dpi=OVERLAY_DPI)
    image_px = height_px - OVERLAY_TOP_PX - OVERLAY_BOTTOM_PX
    mismatch = float(estimate.silhouette_mismatch[-1])
    panels = [
        (np.where(observed_mask, depth, np.nan), "viridis_r", (near, far), f"frame {name}: observed depth (m)"),
        (np.where(rendered_mask, rendered, np.nan), "viridis_r", (near, far),
         f"estimate after {estimate.frames} frame{'s' * (estimate.frames > 1)} (m)"),
        (difference, "magma", (0.0, max(float(np.nanmax(difference)) if both.any() else 0.0, 1e-3)),
         f"|difference| (m); grey: mismatch {mismatch:.2f}"),
    ]
    try:
        for index, (image, colour_map, (low, high), title) in enumerate(panels):
            left = (OVERLAY_GAP_PX + index * (OVERLAY_PANEL_PX + OVERLAY_GAP_PX)) / width_px
            axis = figure.add_axes((left, OVERLAY_BOTTOM_PX / height_px, OVERLAY_PANEL_PX / width_px,
                                    image_px / height_px))
            cmap = colormaps[colour_map].with_extremes(bad="white")
            shown = axis.imshow(image, cmap=cmap, vmin=low, vmax=high, interpolation="nearest", aspect="auto")
            if index == 2 and either.any():
                grey = np.zeros((*either.shape, 4))
                grey[either] = (0.6, 0.6, 0.6, 1.0)
                axis.imshow(grey, interpolation="nearest", aspect="auto")
            axis.set_xticks([])
            axis.set_yticks([])
            axis.set_title(title, fontsize=8)
            bar = figure.add_axes((left, 24 / height_px, OVERLAY_PANEL_PX / width_px, 10 / height_px))
            figure.colorbar(shown, cax=bar, orientation="horizontal").ax.tick_params(labelsize=7)
        return save_figure_atomic(figure, path, dpi=OVERLAY_DPI)
    finally:
        plt.close(figure)
