"""Shape and pose of one object from a folder of depth frames, with a trained TransPoser checkpoint.

``python cli.py predict_folder --checkpoint C --folder F --out O`` (:func:`predict_folder`): the
frames of ``F`` (layout: :mod:`estimation.depth_folder`) go one by one through
:meth:`TransPoserModule.online_estimator`; ``O`` receives

- ``estimates.json`` — the estimate after every frame (translation, rotation, scale, latent,
  silhouette mismatch per view so far, score, frames, iterations, hypotheses), in the folder's world
  frame, units and the run's settings (multi-start, ``up``, initial size) stated in the file;
- ``shape.ply`` — the final latent's DeepDDF point cloud
  (:func:`estimation.shape_inference.fuse_point_cloud`) placed in the world frame by the final pose,
  ``x_world = R (s ⊙ x_obj) + p``;
- ``overlays/<frame>.png`` — per frame: the observed depth on the mask | the estimate's DeepDDF
  depth rendered in that camera after that frame | their absolute difference (grey: only one of the
  two silhouettes covers the pixel), each with its colour scale in metres.

Options: ``--starts H`` yaw hypotheses side by side while the first frames arrive, pruned to the
``--kept M`` best-scored once ``--scored_after K`` iterations have run
(:class:`estimation.multi_start.MultiStart`); ``--up X Y Z``, the world up of the folder's poses
(ScanNet: ``--up 0 0 1``; default: the first camera's up), so every start stands upright, and
``--keep_up true`` keeps every estimate upright along it; ``--initial_size D``, the first estimate's
bounding-box diagonal in metres (the paper's real data: 1 for chairs and displays, 2 for tables and
cabinets); ``--refine_steps N``, the final estimate's pose refined over all frames through DeepDDF
(:mod:`estimation.pose_refinement`). Every estimate carries its score
(:mod:`estimation.estimate_score`: 0 best, 1 worst), a confidence signal (docs/confidence.md).

Checkpoints: a TransPoser one, synthetic or a Scan2CAD fine-tune (:func:`checkpoint_class` checks
the class it records). Every file is written whole or not at all
(:func:`reports.files.atomic_file`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from app.shipped_weights import verify_if_listed
from estimation.depth_folder import frame_names, read_depth_folder
from estimation.multi_start import MultiStart
from estimation.online import OnlineEstimate, OnlineEstimator
from estimation.pose_refinement import PoseRefinement
from estimation.shape_inference import fuse_point_cloud
from estimation.shape_meshing import shape_mesh
from geometry.transforms import invert_affine, sim3_matrix, transform_points
from lightning_modules.run_outputs import write_ply_atomic
from lightning_modules.transposer_module import TransPoserModule
from networks.deepddf import DeepDDF
from networks.deepddf_rendering import render_depth
from reports.files import atomic_file, write_text_atomic, written_figure

ESTIMATES_FORMAT = "transposer.predict_folder.v3"
"""v2: every record's ``score`` and ``hypotheses``; the run's ``multi_start``, ``up`` and
``initial_size``. v3: the run's ``refinement`` and the ``refined`` record (null without
refinement)."""
TRANSPOSER_CLASS = "lightning_modules.transposer_module.TransPoserModule"
"""The classes a checkpoint may record (LightningCLI's ``hyper_parameters["_class_path"]``) for
predict_folder."""
OVERLAY_DPI = 100
OVERLAY_PANEL_PX, OVERLAY_GAP_PX, OVERLAY_TOP_PX, OVERLAY_BOTTOM_PX = 300, 20, 34, 62
"""Overlay layout in pixels: three panels 300 wide, gaps of 20, room for titles above and colour
bars below."""


def overlay_size(height: int, width: int) -> tuple[int, int]:
    """(height, width) in pixels of the overlay PNG of a ``height`` × ``width`` frame."""
    image = round(OVERLAY_PANEL_PX * height / width)
    return OVERLAY_TOP_PX + image + OVERLAY_BOTTOM_PX, 3 * OVERLAY_PANEL_PX + 4 * OVERLAY_GAP_PX


def estimate_record(name: str, estimate: OnlineEstimate) -> dict:
    """The JSON record of the estimate after frame ``name``."""
    return {
        "frame": name,
        "translation": estimate.translation.tolist(),
        "rotation": estimate.rotation.tolist(),
        "scale": estimate.scale.tolist(),
        "latent": estimate.latent.tolist(),
        "silhouette_mismatch": estimate.silhouette_mismatch.tolist(),
        "score": estimate.score,
        "frames": estimate.frames,
        "iterations": estimate.iterations,
        "hypotheses": estimate.hypotheses,
    }


def checkpoint_class(checkpoint: Path) -> type[TransPoserModule]:
    """The module class to load a TransPoser ``checkpoint`` with, from the class it records
    (``hyper_parameters["_class_path"]``, read without loading the weights): ``TransPoserModule``
    for a TransPoser checkpoint (synthetic or a Scan2CAD fine-tune), also one that records no class.

    Raises:
        ValueError: a checkpoint of another class (e.g. a DeepDDF), naming the file and the class.
    """
    saved = torch.load(checkpoint, map_location="cpu", weights_only=True, mmap=True)
    class_path = saved.get("hyper_parameters", {}).get("_class_path")
    del saved
    if class_path in (None, TRANSPOSER_CLASS):
        return TransPoserModule
    raise ValueError(
        f"--checkpoint {checkpoint}: a {class_path} checkpoint; predict_folder needs a TransPoser "
        f"one ({TRANSPOSER_CLASS})"
    )


def check_options(
    iterations_per_frame: int | None,
    fusion_size: int,
    starts: int,
    scored_after: int | None,
    kept: int,
    up: Sequence[float] | None,
    initial_size: float,
    keep_up: bool = False,
    refine_steps: int = 0,
) -> tuple[MultiStart, torch.Tensor | None, PoseRefinement]:
    """predict_folder's settings checked before anything is read: the multi-start schedule, the (3,)
    ``up`` (None: the first camera's) and the pose refinement, or a ``ValueError`` naming the
    option."""
    if fusion_size < 2:
        raise ValueError(
            "--fusion_size must be at least 2 (pixels of each fused DeepDDF view), got "
            f"{fusion_size}"
        )
    if iterations_per_frame is not None and iterations_per_frame < 1:
        raise ValueError(f"--iterations_per_frame must be at least 1, got {iterations_per_frame}")
    if starts < 1:
        raise ValueError(
            f"--starts must be at least 1 (yaw hypotheses; 1: a single start), got {starts}"
        )
    if scored_after is not None and scored_after < 1:
        raise ValueError(
            "--scored_after must be at least 1 (iterations before the hypotheses are pruned; "
            f"null: never), got {scored_after}"
        )
    if kept < 1:
        raise ValueError(
            f"--kept must be at least 1 (hypotheses that go on after --scored_after), got {kept}"
        )
    if not (math.isfinite(initial_size) and initial_size > 0):
        raise ValueError(
            "--initial_size must be positive and finite (the initial bounding-box diagonal in "
            f"metres: 1 for chairs and displays, 2 for tables and cabinets), got {initial_size}"
        )
    if up is not None:
        values = [float(value) for value in up]
        if len(values) != 3 or not all(map(math.isfinite, values)) or math.hypot(*values) < 1e-6:
            raise ValueError(
                "--up must be three finite numbers X Y Z, not all 0 (the world's up direction in "
                f"the folder's poses; ScanNet: --up 0 0 1), got {values}"
            )
        up = torch.tensor(values, dtype=torch.float64)
    if refine_steps < 0:
        raise ValueError(
            f"--refine_steps must be at least 0 (0: no refinement), got {refine_steps}"
        )
    return (
        MultiStart(starts, scored_after, kept, keep_up=keep_up),
        up,
        PoseRefinement(steps=refine_steps),
    )


def command_line(arguments: list[str]) -> list[str]:
    """predict_folder's command-line arguments as jsonargparse reads them: ``--up X Y Z`` becomes
    ``--up=[X,Y,Z]`` (``--up [X,Y,Z]``, ``--up=…`` and ``--up null`` are left as they are).

    Raises:
        ValueError: ``--up`` followed by one or two numbers only.
    """
    arguments, joined = list(arguments), []
    while arguments:
        argument = arguments.pop(0)
        numbers = []
        while argument == "--up" and arguments and len(numbers) < 3 and _is_number(arguments[0]):
            numbers.append(arguments.pop(0))
        if numbers and len(numbers) < 3:
            raise ValueError(
                "--up takes three numbers X Y Z (the world's up direction; ScanNet: --up 0 0 1), "
                f"got {' '.join(numbers)}"
            )
        joined.append(f"--up=[{','.join(numbers)}]" if numbers else argument)
    return joined


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def object_to_world(estimate: OnlineEstimate) -> torch.Tensor:
    """(4, 4) ``T_world_obj = [[R·diag(s), p], [0, 1]]`` of an estimate."""
    return sim3_matrix(estimate.rotation, estimate.scale, estimate.translation)


def predict_folder(
    *,
    checkpoint: Path,
    folder: Path,
    out: Path,
    iterations_per_frame: int | None = None,
    fusion_size: int = 64,
    starts: int = 1,
    scored_after: int | None = 2,
    kept: int = 2,
    up: tuple[float, float, float] | None = None,
    keep_up: bool = False,
    initial_size: float = 1.0,
    refine_steps: int = 0,
    device: str = "cpu",
) -> dict[str, Path | list[Path]]:
    """Estimate one object's shape and pose from the depth frames of ``folder``; write the results
    to ``out``.

    Keyword arguments only, so that the command line spells them ``--checkpoint C --folder F --out
    O``.

    Args:
        checkpoint: a TransPoser checkpoint (it carries its frozen DeepDDF and latents), or a
            Scan2CAD fine-tune.
        folder: the frames (:mod:`estimation.depth_folder`: ``depth/``, ``mask/``, ``pose/``,
            ``intrinsics.txt``).
        out: the output folder (created; files of the same names are replaced, others left, except
            overlays of frames that are not in ``folder``: ``out/overlays/`` holds this run's frames
                only).
        iterations_per_frame: iterations after each new frame (default: the checkpoint's
            ``views_every``).
        fusion_size: image size of the six DeepDDF views fused into ``shape.ply`` and carved into
            ``shape_mesh.ply`` (:mod:`estimation.shape_meshing`, a 64³ grid).
        starts: H yaw hypotheses about the up axis, run side by side while the first frames arrive
            (1: a single start); every estimate is the best-scored of those running.
        scored_after: iterations before the hypotheses are first pruned (null: never, all H run to
            the end).
        kept: the best-scored hypotheses that go on once ``scored_after`` iterations have run.
        up: the world's up direction in the folder's poses, ``--up X Y Z`` (ScanNet: ``--up 0 0
            1``); every start stands upright along it. Default: the first camera's up (−y).
        keep_up: every estimate keeps the start's up axis, turning only about it (gravity known: a
            scan's or a robot's poses; :attr:`estimation.multi_start.MultiStart.keep_up`).
        initial_size: the first estimate's bounding-box diagonal in metres (1: chairs and displays,
            2: tables and cabinets, as the paper's real-data start).
        refine_steps: after the last frame, this many Adam steps on the final estimate's pose
            through DeepDDF over all frames (:mod:`estimation.pose_refinement`, its other settings
            the recommended ones); the result is ``estimates.json``'s ``refined`` record and places
            ``shape.ply`` and ``shape_mesh.ply``. 0: none.
        device: where to run, e.g. ``cpu`` or ``cuda``.

    Returns:
        ``{"estimates": out/estimates.json, "shape": out/shape.ply (points), "mesh":
        out/shape_mesh.ply (triangle mesh), "overlays": [out/overlays/<frame>.png, …]}``, shapes in
        the world frame.
    """
    folder, out = Path(folder), Path(out)
    multi_start, up, refinement = check_options(
        iterations_per_frame,
        fusion_size,
        starts,
        scored_after,
        kept,
        up,
        initial_size,
        keep_up,
        refine_steps,
    )
    # the shipped weights: checked against their SHA256SUMS, as the demo does
    verify_if_listed(checkpoint)
    module_class = checkpoint_class(checkpoint)
    # read (and checked) before the model loads
    names, frames = (
        frame_names(folder),
        read_depth_folder(folder),
    )
    for name, frame in zip(names, frames, strict=True):  # the estimation loop's checks, also before
        OnlineEstimator.check_frame(*frame, f"{folder / 'depth' / name}.png")
    module = module_class.load_from_checkpoint(checkpoint, map_location=device).eval()
    estimator = module.online_estimator(iterations_per_frame, initial_size, multi_start, up)
    (out / "overlays").mkdir(parents=True, exist_ok=True)
    for stale in set((out / "overlays").glob("*.png")) - {
        out / "overlays" / f"{name}.png" for name in names
    }:
        stale.unlink()  # an earlier run's frame: the overlays are this run's
    records, overlays, estimate = [], [], None
    for name, frame in zip(names, frames, strict=True):
        depth, mask, intrinsics, world_from_camera = (part.to(device) for part in frame)
        estimate = estimator.add_frame(
            depth, mask, intrinsics, world_from_camera, name=f"{folder / 'depth' / name}.png"
        )
        records.append(estimate_record(name, estimate))
        rendered = render_estimate(
            module.deepddf, estimate, intrinsics, world_from_camera, *depth.shape
        )
        overlays.append(
            write_overlay(
                out / "overlays" / f"{name}.png",
                name,
                depth.cpu().numpy(),
                mask.cpu().numpy(),
                *rendered,
                estimate,
            )
        )
    refined = estimator.refined(refinement) if refinement.enabled else None
    if refined is not None:
        estimate = refined
    estimates = write_text_atomic(
        out / "estimates.json",
        json.dumps(
            {
                "format": ESTIMATES_FORMAT,
                "checkpoint": str(checkpoint),
                "folder": str(folder),
                "iterations_per_frame": estimator.iterations_per_frame,
                "multi_start": asdict(multi_start),
                "up": None if up is None else up.tolist(),
                "initial_size": initial_size,
                "refinement": asdict(refinement),
                "conventions": {
                    "frame": "the folder's world frame (that of pose/<frame>.txt, T_world_cam); "
                    "OpenCV cameras",
                    "pose": "x_world = rotation @ (scale * x_obj) + translation; x_obj in "
                    "DeepDDF's canonical frame "
                    "(bbox-centred, unit bbox diagonal, +Y up, -Z front)",
                    "translation": "(3,) world units (metres: depth PNGs are millimetres)",
                    "rotation": "(3, 3) rows of R",
                    "scale": "(3,) world units per canonical unit, per object axis",
                    "latent": "(Z,) DeepDDF shape code",
                    "silhouette_mismatch": "per frame seen so far: the fraction of its crop where "
                    "exactly one of the "
                    "observed and the rendered masks is set (0 = the silhouettes agree)",
                    "score": "how well DeepDDF's rendering at the estimate explains the frames "
                    "seen so far: over the union "
                    "of the observed and rendered silhouettes, the mean pixel cost, min(|depth "
                    "residual| / "
                    "multi_start.depth_tolerance, 1) inside both and 1 inside one only; 0 = the "
                    "rendering explains "
                    "every observed pixel, 1 = nothing agrees; lower is better; a confidence "
                    "signal "
                    "(docs/confidence.md)",
                    "hypotheses": "multi-start hypotheses still running after this frame "
                    "(multi_start.starts at first, "
                    "multi_start.kept once scored_after iterations have run); the estimate is the "
                    "best-scored",
                    "multi_start": "starts: yaw hypotheses about the up axis; scored_after: "
                    "iterations before they are "
                    "pruned (null: never); kept: how many go on",
                    "up": "the world direction every start stands along (the object's +Y); null: "
                    "the first camera's up (-y)",
                    "initial_size": "the first estimate's bounding-box diagonal, metres (scale "
                    "initial_size per axis: "
                    "canonical units have a unit diagonal)",
                    "frames": "frames seen so far",
                    "iterations": "estimation iterations run so far",
                    "refined": "the last estimate after the pose refinement over all frames "
                    "(refinement.steps Adam steps "
                    "on its translation, rotation and scale through DeepDDF; the latent kept); it "
                    "places "
                    "shape.ply and shape_mesh.ply; null: no refinement",
                },
                "estimates": records,
                "refined": None if refined is None else estimate_record(names[-1], refined),
            },
            indent=1,
        )
        + "\n",
    )
    shape = write_world_cloud(out / "shape.ply", module.deepddf, estimate, fusion_size)
    mesh = write_world_mesh(out / "shape_mesh.ply", module.deepddf, estimate, fusion_size)
    print(
        f"{len(records)} frames (final score {estimate.score:.3f}, 0 best, 1 worst): wrote "
        f"{estimates}, {shape}, {mesh} and {len(overlays)} overlays in {out / 'overlays'}"
    )
    return {"estimates": estimates, "shape": shape, "mesh": mesh, "overlays": overlays}


def world_cloud(deepddf: DeepDDF, estimate: OnlineEstimate, fusion_size: int = 64) -> torch.Tensor:
    """(N, 3) the estimate's fused DeepDDF point cloud in the world frame (``x_world = R (s ⊙ x_obj)
    + p``)."""
    cloud = fuse_point_cloud(deepddf, estimate.latent[None], fusion_size)[0]
    return transform_points(object_to_world(estimate), cloud)


def write_world_cloud(
    path: Path, deepddf: DeepDDF, estimate: OnlineEstimate, fusion_size: int = 64
) -> Path:
    """:func:`world_cloud` as a PLY point cloud at ``path`` (atomically; a latent with no surface
    gives 0 points)."""
    return write_ply_atomic(world_cloud(deepddf, estimate, fusion_size), path)


EMPTY_MESH_PLY = (
    b"ply\nformat binary_little_endian 1.0\nelement vertex 0\nproperty float x\nproperty float y\n"
    b"property float z\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n"
)
"""A valid PLY triangle mesh with no vertices (trimesh cannot export an empty one)."""


def write_world_mesh(
    path: Path, deepddf: DeepDDF, estimate: OnlineEstimate, fusion_size: int = 64
) -> Path:
    """The estimate's shape as a triangle mesh (:func:`estimation.shape_meshing.shape_mesh`) in the
    world frame, a PLY at ``path`` written atomically (no surface: a mesh of 0 vertices)."""
    mesh = shape_mesh(deepddf, estimate.latent, fusion_size)
    with atomic_file(path) as temporary:
        if len(mesh.faces) == 0:
            temporary.write_bytes(EMPTY_MESH_PLY)
        else:
            mesh.apply_transform(object_to_world(estimate).double().cpu().numpy())
            temporary.write_bytes(mesh.export(file_type="ply"))
    return Path(path)


def render_estimate(
    deepddf: DeepDDF,
    estimate: OnlineEstimate,
    intrinsics: torch.Tensor,
    world_from_camera: torch.Tensor,
    height: int,
    width: int,
) -> tuple[np.ndarray, np.ndarray]:
    """The estimate's DeepDDF z-depth (H, W) and mask (H, W) in the camera ``(K, T_world_cam)``."""
    cam_to_obj = invert_affine(object_to_world(estimate)) @ world_from_camera
    with torch.no_grad():
        image = render_depth(
            deepddf, estimate.latent[None], intrinsics[None], cam_to_obj[None], height, width
        )
    return image.depth[0].cpu().numpy(), image.mask[0].cpu().numpy()


def write_overlay(
    path: Path,
    name: str,
    depth: np.ndarray,
    mask: np.ndarray,
    rendered: np.ndarray,
    rendered_mask: np.ndarray,
    estimate: OnlineEstimate,
) -> Path:
    """Observed | rendered | |difference| as one PNG of :func:`overlay_size` (atomically)."""
    from matplotlib import colormaps

    observed_mask = mask & (depth > 0)
    both, either = observed_mask & rendered_mask, observed_mask ^ rendered_mask
    values = np.concatenate([depth[observed_mask], rendered[rendered_mask]])
    near, far = (float(values.min()), float(values.max())) if len(values) else (0.0, 1.0)
    far = max(far, near + 1e-3)
    difference = np.where(both, np.abs(depth - rendered), np.nan)
    height_px, width_px = overlay_size(*depth.shape)
    image_px = height_px - OVERLAY_TOP_PX - OVERLAY_BOTTOM_PX
    mismatch = float(estimate.silhouette_mismatch[-1])
    panels = [
        (
            np.where(observed_mask, depth, np.nan),
            "viridis_r",
            (near, far),
            f"frame {name}: observed depth (m)",
        ),
        (
            np.where(rendered_mask, rendered, np.nan),
            "viridis_r",
            (near, far),
            f"estimate after {estimate.frames} frame{'s' * (estimate.frames > 1)} (m)",
        ),
        (
            difference,
            "magma",
            (0.0, max(float(np.nanmax(difference)) if both.any() else 0.0, 1e-3)),
            f"|difference| (m); grey: mismatch {mismatch:.2f}",
        ),
    ]
    with written_figure(
        path, dpi=OVERLAY_DPI, figsize=(width_px / OVERLAY_DPI, height_px / OVERLAY_DPI)
    ) as figure:
        for index, (image, colour_map, (low, high), title) in enumerate(panels):
            left = (OVERLAY_GAP_PX + index * (OVERLAY_PANEL_PX + OVERLAY_GAP_PX)) / width_px
            axis = figure.add_axes(
                (
                    left,
                    OVERLAY_BOTTOM_PX / height_px,
                    OVERLAY_PANEL_PX / width_px,
                    image_px / height_px,
                )
            )
            cmap = colormaps[colour_map].with_extremes(bad="white")
            shown = axis.imshow(
                image, cmap=cmap, vmin=low, vmax=high, interpolation="nearest", aspect="auto"
            )
            if index == 2 and either.any():
                grey = np.zeros((*either.shape, 4))
                grey[either] = (0.6, 0.6, 0.6, 1.0)
                axis.imshow(grey, interpolation="nearest", aspect="auto")
            axis.set_xticks([])
            axis.set_yticks([])
            axis.set_title(title, fontsize=8)
            bar = figure.add_axes(
                (left, 24 / height_px, OVERLAY_PANEL_PX / width_px, 10 / height_px)
            )
            figure.colorbar(shown, cax=bar, orientation="horizontal").ax.tick_params(labelsize=7)
    return Path(path)
