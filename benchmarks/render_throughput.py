"""Rendering throughput of shapes.rendering on a procedural chair, as ratios against plain pyrender.

    python -m benchmarks.render_throughput [--sizes 128 512] [--renders 100] [--json OUT]

Baseline, measured in the same run: pyrender's own depth-only render of the same mesh and cameras
(its standard shaders, one GL context). Ours renders depth, mask and exact face normals in one pass
plus the normal lookup; "2 workers" renders through RenderedViewsDataset in a DataLoader with two
spawned worker processes (worker start-up excluded).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import pyrender
import torch
from torch.utils.data import DataLoader

from benchmarks.timing import machine_description
from datamodules.rendered_views import RenderedViewsDataset
from reports.files import write_text_atomic
from reports.tables import markdown_table
from shapes.furniture import generate
from shapes.rendering import DepthNormalRenderer
from shapes.sources import ProceduralSource


def _cameras(dataset: RenderedViewsDataset, count: int) -> list[np.ndarray]:
    return [dataset.camera_pose(0, view).numpy() for view in range(count)]


def plain_pyrender_depth_rate(
    renderer: pyrender.OffscreenRenderer, mesh, dataset: RenderedViewsDataset, size: int, count: int
) -> float:
    """Images/s of pyrender's own depth-only pass (the baseline)."""
    renderer.viewport_width = renderer.viewport_height = size
    scene = pyrender.Scene()
    scene.add(pyrender.Mesh.from_trimesh(mesh, smooth=False))
    K = dataset.intrinsics.numpy()
    camera = pyrender.IntrinsicsCamera(
        K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5, znear=0.05, zfar=100.0
    )
    node = scene.add(camera)
    flip = np.diag([1.0, -1.0, -1.0, 1.0])
    poses = _cameras(dataset, count)
    renderer.render(scene, flags=pyrender.RenderFlags.DEPTH_ONLY)
    start = time.perf_counter()
    for pose in poses:
        scene.set_pose(node, pose @ flip)
        renderer.render(scene, flags=pyrender.RenderFlags.DEPTH_ONLY)
    return count / (time.perf_counter() - start)


def our_rate(mesh, dataset: RenderedViewsDataset, size: int, count: int) -> float:
    renderer = DepthNormalRenderer(size, size)
    K = dataset.intrinsics.numpy()
    poses = _cameras(dataset, count)
    renderer.render(mesh, K, poses[0])
    start = time.perf_counter()
    for pose in poses:
        renderer.render(mesh, K, pose)
    return count / (time.perf_counter() - start)


def worker_rate(dataset: RenderedViewsDataset, workers: int) -> float:
    loader = DataLoader(
        dataset,
        batch_size=4,
        num_workers=workers,
        multiprocessing_context="spawn",
        prefetch_factor=4,
        persistent_workers=False,
    )
    iterator = iter(loader)
    for _ in range(2 * workers):  # worker start-up and the first batches excluded
        next(iterator)
    start, images = time.perf_counter(), 0
    for batch in iterator:
        images += len(batch["depth"])
    return images / (time.perf_counter() - start)


def table(rows: list[dict]) -> str:
    """The markdown table of :func:`main`'s rows (images per second and the ratios to pyrender)."""
    return markdown_table(
        [
            "size",
            "pyrender depth-only (img/s)",
            "ours, 1 process (img/s)",
            "ratio",
            "ours, 2 workers (img/s)",
            "ratio",
        ],
        [
            [
                f"{row['size']}²",
                f"{row['pyrender']:.0f}",
                f"{row['ours']:.0f}",
                f"{row['ours'] / row['pyrender']:.2f}",
                f"{row['two_workers']:.0f}",
                f"{row['two_workers'] / row['pyrender']:.2f}",
            ]
            for row in rows
        ],
    )


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[128, 512])
    parser.add_argument("--renders", type=int, default=100)
    parser.add_argument("--json", help="also write the results to this file")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    mesh = generate("chair", 0).mesh()
    print(f"procedural chair: {len(mesh.faces)} triangles; {args.renders} renders per measurement")
    # one plain pyrender context for the whole run: deleting it would end EGL for the whole process
    baseline_renderer = pyrender.OffscreenRenderer(64, 64)
    rows = []
    for size in args.sizes:
        dataset = RenderedViewsDataset(
            ProceduralSource("chair", count=1),
            views_per_instance=args.renders + 8,
            height=size,
            width=size,
        )
        rows.append(
            {
                "size": size,
                "pyrender": plain_pyrender_depth_rate(
                    baseline_renderer, mesh, dataset, size, args.renders
                ),
                "ours": our_rate(mesh, dataset, size, args.renders),
                "two_workers": worker_rate(dataset, workers=2),
            }
        )
    print(table(rows))
    result = {
        "machine": machine_description(),
        "arguments": vars(args),
        "triangles": len(mesh.faces),
        "rows": rows,
    }
    if args.json:
        write_text_atomic(args.json, json.dumps(result, indent=1) + "\n")
    return result


if __name__ == "__main__":
    main()
