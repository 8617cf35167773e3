"""The DeepSDF tracer's settings against a converged reference trace: SDF evaluations, seconds, mask
and depth error per image, for DIST's step schedule and the exact (to-convergence) one at several
over-relaxations.

    python -m benchmarks.tracer_accuracy [--deepsdf weights/tiny/deepsdf_tiny.ckpt] [--shapes 4]
        [--size 256] [--omegas 1.0 1.2 1.5] [--threads 1] [--json OUT]

Each of the first ``--shapes`` training latents of the DeepSDF is seen from one viewpoint on the
unit sphere (the octahedron's directions in turn, 60° field of view) and traced depth-only, without
gradient steps (a render), by every tracer:

* ``dist``: DIST's schedule (:data:`estimation.sphere_tracing_settings.DIST_LEVEL_STEPS`: 3, 3 and
  44 steps on the strides 4, 2, 1; a level starts where its coarse pixel's ray stopped);
* ``exact``: every level traced to convergence (50 steps each), each level started where the coarse
  level proved it safe;

both with the DeepSDF's step clamp (:data:`estimation.sdf_shape_inference.DEEPSDF_TRACING`) at each
``--omegas`` over-relaxation. The reference is one full-resolution level, plain steps (ω = 1), the
same clamp and threshold and up to 2,000 steps. Per tracer, summed or pooled over the images: SDF
points evaluated per image, CPU seconds per image (process time), the mask mismatch (pixels where
tracer and reference disagree, as a fraction of the reference's surface pixels) and the z-depth
error on the pixels both hit (median and 95th percentile, ×10⁻³ canonical units: the objects have a
unit bounding-box diagonal).
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

import torch

from benchmarks.timing import machine_description
from estimation.sdf_shape_inference import (
    DEEPSDF_EXACT_TRACING,
    DEEPSDF_TRACING,
    frozen_for_inference,
)
from estimation.shape_inference import OCTAHEDRON_DIRECTIONS, sphere_cameras
from estimation.sphere_tracing import trace_depth
from estimation.sphere_tracing_settings import TracedDepth, TracingSettings
from lightning_modules.deepsdf_module import load_deepsdf
from reports.files import write_text_atomic
from reports.tables import markdown_table

REFERENCE = replace(DEEPSDF_EXACT_TRACING, levels=(1,), omega=1.0, max_steps=2000, grad_steps=0)
"""The converged reference trace (module docstring)."""


def tracers(omegas: list[float]) -> dict[str, TracingSettings]:
    """The compared settings by name, e.g. ``"dist, omega 1.0"``: render settings (no gradient
    steps)."""
    return {
        f"{name}, omega {omega}": replace(settings, omega=omega, grad_steps=0)
        for name, settings in (("dist", DEEPSDF_TRACING), ("exact", DEEPSDF_EXACT_TRACING))
        for omega in omegas
    }


def compare(traced: TracedDepth, reference: TracedDepth) -> dict[str, torch.Tensor | int]:
    """Mismatching mask pixels, the reference's surface pixels, and the z-depth errors where both
    hit."""
    both = traced.mask & reference.mask
    return {
        "mismatch": int((traced.mask ^ reference.mask).sum()),
        "surface": int(reference.mask.sum()),
        "errors": (traced.depth - reference.depth).abs()[both],
    }


def summary(images: list[dict]) -> dict[str, float]:
    """Pooled numbers of one tracer over its images (module docstring)."""
    errors = torch.cat([image["errors"] for image in images]).double()
    count = len(images)
    return {
        "sdf_points_per_image": sum(image["sdf_points"] for image in images) / count,
        "cpu_seconds_per_image": sum(image["seconds"] for image in images) / count,
        "mask_mismatch": sum(image["mismatch"] for image in images)
        / max(sum(image["surface"] for image in images), 1),
        "depth_error_median_x1e3": 1e3 * float(errors.median()) if len(errors) else None,
        "depth_error_p95_x1e3": 1e3 * float(errors.quantile(0.95)) if len(errors) else None,
    }


def measure(args: argparse.Namespace) -> dict[str, dict[str, float]]:
    """Every tracer's :func:`summary` on the ``--shapes`` images."""
    model, latents, _ = load_deepsdf(args.deepsdf)
    intrinsics, poses = sphere_cameras(args.size, directions=OCTAHEDRON_DIRECTIONS.float())
    settings = tracers(args.omegas)
    images = {name: [] for name in settings}
    with frozen_for_inference(model):
        for shape in range(min(args.shapes, len(latents))):
            field, pose = model.sdf_of(latents[shape]), poses[shape % len(poses)]
            reference = trace_depth(field, intrinsics, pose, args.size, args.size, REFERENCE)
            for name, tracer in settings.items():
                start = time.process_time()
                traced = trace_depth(field, intrinsics, pose, args.size, args.size, tracer)
                seconds = time.process_time() - start
                images[name].append(
                    compare(traced, reference)
                    | {"sdf_points": traced.sdf_points, "seconds": seconds}
                )
            print(f"shape {shape + 1}: reference {reference.sdf_points} SDF points", flush=True)
    return {name: summary(per_image) for name, per_image in images.items()}


def report(results: dict[str, dict[str, float]], args: argparse.Namespace) -> str:
    """The markdown table of :func:`main`."""
    lines = [
        f"{args.shapes} DeepSDF training shapes, one {args.size}² view each, depth only; "
        f"{machine_description()}",
    ]
    rows = []
    for name, row in results.items():
        median, p95 = (
            ("-" if row[key] is None else f"{row[key]:.3f}")
            for key in ("depth_error_median_x1e3", "depth_error_p95_x1e3")
        )
        rows.append(
            [
                name,
                f"{row['sdf_points_per_image']:,.0f}",
                f"{row['cpu_seconds_per_image']:.2f}",
                f"{100 * row['mask_mismatch']:.2f} %",
                median,
                p95,
            ]
        )
    header = ["tracer", "SDF points / image", "CPU s / image", "mask mismatch"]
    header += ["depth error median ×10⁻³", "p95"]
    lines += markdown_table(header, rows).splitlines()
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    args = parse_arguments(argv)
    torch.set_num_threads(args.threads)
    results = measure(args)
    print(report(results, args))
    if args.json:
        write_text_atomic(
            args.json,
            json.dumps(
                {"tracers": results, "arguments": vars(args), "machine": machine_description()},
                indent=1,
            )
            + "\n",
        )
    return results


def parse_arguments(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.tracer_accuracy", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--deepsdf", default="weights/tiny/deepsdf_tiny.ckpt")
    parser.add_argument("--shapes", type=int, default=4)
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--omegas", type=float, nargs="+", default=[1.0, 1.2, 1.5])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    if min(args.shapes, args.size, args.threads) < 1:
        parser.error("--shapes, --size and --threads must be positive")
    if any(not 1.0 <= omega < 2.0 for omega in args.omegas):
        parser.error("--omegas must lie in [1, 2)")
    return args


if __name__ == "__main__":
    main()
