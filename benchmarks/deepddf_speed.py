"""DeepDDF depth-rendering speed on this machine, as a fraction of its matrix-multiply rate measured
alongside.

    python -m benchmarks.deepddf_speed [--sizes 128 256] [--networks paper tiny] [--dtypes fp32
                                       bf16] [--repeats N] [--chunk-rays 16384] [--threads T]
                                       [--clock wall]

On a machine shared with other jobs, ``--threads 1 --clock cpu`` (CPU time of one thread) gives
numbers that barely move with the load; the fractions are meant to cancel the load in either mode.

One rendering = :func:`networks.deepddf_rendering.render_depth` of one square depth image (one query
per pixel, the paper's Table 2 setting at 256²) from a camera 2 units from the object, under
``torch.inference_mode``; ``bf16`` runs it under ``torch.autocast("cpu", torch.bfloat16)``.

What each column means:

* **s/image**: median wall-clock (``--clock cpu``: CPU) seconds over ``--repeats`` renders, after
  one warm-up render; **rays/s**: pixels / that.
* **peak MiB**: the growth of the resident set during the first render, in a fresh subprocess per
  configuration: the kernel's peak-RSS counter (``VmHWM``) is reset through
  ``/proc/self/clear_refs`` right before the render and read right after; where that reset is not
  allowed, ``ru_maxrss`` after the render minus the RSS before it. (torch has no allocator
  statistics on the CPU, and ``tracemalloc`` does not see torch's allocations.)
* **GFLOP/image**: counted analytically from the layer shapes: 2·in·out per queried ray (the rays
  that cross the ball of DeepDDF's ``surface_radius``, 0.55: ~30 % of the pixels at the benchmark's
  camera) for each of f_mlp's linear layers; once per image f_d: 2·in·out for its FC layer,
  2·C_in·C_out·2³ for the first ConvTranspose3d (a single input voxel: only the 2³ central kernel
  taps reach the output, and only those are computed) and 2·C_in·C_out·k³ per input voxel for the
  others. Bias adds, activations, the trilinear interpolation and the ray geometry are not counted.
  ``--check-flops`` compares this with ``torch.utils.flop_counter.FlopCounterMode`` on one render
  (it adds only the 3×3 ray-geometry products).
* **GEMM GFLOP/s**: the machine's matrix-multiply rate for the same dtype with f_mlp's layer shapes:
  one ``F.linear`` per layer of the network, ``chunk_rays`` rows, inputs already in that dtype (what
  autocast hands the kernels), measured in the same process right before and right after each render
  (their geometric mean; median over the repeats in the table); **fraction** is the median over the
  repeats of (achieved rate of that render) / (its GEMM rate), so that load from other processes
  cancels out as far as possible. The "square GEMM" lines at the top are one
  ``--square-gemm``³ product per dtype (1024³ by default), for reference.
* **profile split**: one extra render with timers around f_d (``voxel_grid``), the trilinear
  sampling (``ray_features``: sample points, interpolation, masking, layout) and f_mlp (``mlp``);
  "rest" is that render's total minus the three (ray generation, sphere intersection, chunking,
  output images).
* **bf16 on CPUs without bf16 matrix instructions** (no ``avx512_bf16``/``amx_bf16``; e.g. AVX2-only
  AMD EPYC): oneDNN refuses bf16 there (``torch.ops.mkldnn._is_mkldnn_bf16_supported()`` is False)
  and torch's own fallback GEMM reaches only ~5–12 GFLOP/s against ~75 for fp32 (and ~1.7 when the
  weight operand is a contiguous (in, out) matrix rather than ``F.linear``'s transposed (out, in)
  view), so fp32 is the fast path and the bf16 rows only serve the accuracy comparison.
* **fp32 vs bf16**: the same views rendered under both; max and mean absolute difference of the
  inverse distance image over the pixels both masks accept, and the fraction of pixels whose masks
  disagree. The networks here are randomly initialised (a sanity number): call
  :func:`bf16_agreement` with a trained model for the real one.
"""

from __future__ import annotations

import argparse
import contextlib
import inspect
import json
import math
import os
import statistics
import subprocess
import sys
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field

import torch
from torch.nn import functional as F

from benchmarks.deepddf_flops import entering_rays, flops_per_image, mlp_gemm_shapes
from benchmarks.timing import (
    CLOCKS,
    machine_description,
    now,
    peak_memory_growth,
    set_clock,
    square_gemm_rate,
    timed,
)
from geometry.cameras import intrinsics_from_fov, look_at
from networks.deepddf import DeepDDF
from networks.deepddf_config import PAPER_DEEPDDF, TINY_DEEPDDF, DeepDDFConfig
from networks.deepddf_rendering import render_depth
from reports.files import write_text_atomic
from reports.tables import markdown_table

NETWORKS: dict[str, DeepDDFConfig] = {"paper": PAPER_DEEPDDF, "tiny": TINY_DEEPDDF}
DTYPES: dict[str, torch.dtype] = {"fp32": torch.float32, "bf16": torch.bfloat16}
DEFAULT_CHUNK_RAYS = inspect.signature(render_depth).parameters["chunk_rays"].default  # 16384
FOV_DEGREES = 50.0
CAMERA_DISTANCE = 2.0
PAPER_GPU_SECONDS_256 = 0.04
"""The paper's figure for one 256² image on its GPU."""


# ----------------------------------------------------------------------------------------------
# FLOPs


def counted_flops(model: DeepDDF, size: int, chunk_rays: int) -> int:
    """``FlopCounterMode``'s total for one render (cross-check of :func:`flops_per_image`)."""
    from torch.utils.flop_counter import FlopCounterMode

    latent, intrinsics, cam_to_obj = views(model, 1)
    counter = FlopCounterMode(display=False)
    with torch.inference_mode(), counter:
        render_depth(model, latent, intrinsics(size), cam_to_obj, size, size, chunk_rays)
    return counter.get_total_flops()


# ------------------------------------------------------------------------------------- measurement


def views(
    model: DeepDDF, count: int, seed: int = 0
) -> tuple[torch.Tensor, Callable[[int], torch.Tensor], torch.Tensor]:
    """A random latent per view (N(0, 0.1²)) and cameras ``CAMERA_DISTANCE`` from the object on a
    ring above it, looking at the origin. Returns ``(latent (V, Z), size → K (V, 3, 3), cam_to_obj
    (V, 4, 4))``."""
    generator = torch.Generator().manual_seed(seed)
    latent = 0.1 * torch.randn(count, model.config.latent_dim, generator=generator)
    angles = torch.arange(count) * (2 * math.pi / max(count, 1)) + 0.3
    eyes = torch.stack([angles.cos(), torch.full_like(angles, 0.5), angles.sin()], dim=-1)
    eyes = CAMERA_DISTANCE * eyes / eyes.norm(dim=-1, keepdim=True)
    cam_to_obj = look_at(eyes, torch.zeros_like(eyes))

    def intrinsics(size: int) -> torch.Tensor:
        return intrinsics_from_fov(FOV_DEGREES, size, size).expand(count, 3, 3)

    return latent, intrinsics, cam_to_obj


def autocast_for(dtype: torch.dtype) -> contextlib.AbstractContextManager:
    if dtype == torch.float32:
        return contextlib.nullcontext()
    return torch.autocast("cpu", dtype=dtype)


def gemm_benchmark(
    shapes: list[tuple[int, int]], rows: int, dtype: torch.dtype
) -> Callable[[], float]:
    """A callable that runs ``F.linear`` (with bias) once over ``shapes`` (in, out) with ``rows``
    rows, in ``dtype``, and returns its GFLOP/s (after a first, warm-up call)."""
    generator = torch.Generator().manual_seed(0)
    operands = [
        (
            torch.randn(rows, fan_in, generator=generator).to(dtype),
            torch.randn(fan_out, fan_in, generator=generator).to(dtype) / math.sqrt(fan_in),
            torch.zeros(fan_out, dtype=dtype),
        )
        for fan_in, fan_out in shapes
    ]
    flops = sum(2 * rows * fan_in * fan_out for fan_in, fan_out in shapes)

    def run() -> None:
        with torch.inference_mode():
            for x, weight, bias in operands:
                F.linear(x, weight, bias)

    run()
    return lambda: flops / timed(run) / 1e9


class StageTimers:
    """Wall-clock time spent in f_d, the trilinear sampling and f_mlp of one model, accumulated
    while active. Wraps the bound methods through instance attributes, so ``render_depth`` runs
    unchanged."""

    STAGES = ("decoder", "sampling", "mlp")

    def __init__(self, model: DeepDDF):
        self.model = model
        self.seconds = dict.fromkeys(self.STAGES, 0.0)

    def _wrap(self, stage: str, function: Callable) -> Callable:
        def wrapper(*args, **kwargs):
            start = now()
            try:
                return function(*args, **kwargs)
            finally:
                self.seconds[stage] += now() - start

        return wrapper

    @contextlib.contextmanager
    def active(self) -> Iterator[StageTimers]:
        targets = [
            (self.model, "voxel_grid", "decoder"),
            (self.model, "ray_features", "sampling"),
            (self.model.mlp, "forward", "mlp"),
        ]
        for owner, name, stage in targets:
            setattr(owner, name, self._wrap(stage, getattr(owner, name)))
        try:
            yield self
        finally:
            for owner, name, _ in targets:
                delattr(owner, name)  # back to the class's method


@dataclass
class Result:
    network: str
    size: int
    dtype: str
    chunk_rays: int
    threads: int
    seconds: float
    rays_per_second: float
    peak_bytes: int
    peak_method: str
    flops: int
    achieved_gflops: float
    gemm_gflops: float
    fraction: float
    stages: dict[str, float] = field(default_factory=dict)
    all_seconds: list[float] = field(default_factory=list)
    all_fractions: list[float] = field(default_factory=list)


def build_model(network: str, seed: int = 0) -> DeepDDF:
    torch.manual_seed(seed)
    return DeepDDF(NETWORKS[network]).eval()


def measure(
    network: str,
    size: int,
    dtype_name: str,
    repeats: int,
    chunk_rays: int,
    model: DeepDDF | None = None,
) -> Result:
    """Everything in one configuration's row (run it in a fresh process for a meaningful peak
    memory)."""
    model = model or build_model(network)
    dtype = DTYPES[dtype_name]
    latent, intrinsics, cam_to_obj = views(model, 1)
    K = intrinsics(size)

    def render() -> None:
        with torch.inference_mode(), autocast_for(dtype):
            render_depth(model, latent, K, cam_to_obj, size, size, chunk_rays)

    peak, peak_method = peak_memory_growth(render)  # the first render is also the warm-up
    flops = flops_per_image(
        model, size, size, entering_rays(K, cam_to_obj, size, model.config.surface_radius)
    )
    gemm = gemm_benchmark(mlp_gemm_shapes(model), min(chunk_rays, size * size), dtype)
    seconds, fractions, rates = [], [], []
    for _ in range(repeats):
        before = gemm()
        elapsed = timed(render)
        rate = math.sqrt(before * gemm())  # the GEMM rate right before and right after the render
        seconds.append(elapsed)
        rates.append(rate)
        fractions.append(flops / elapsed / 1e9 / rate)
    timers = StageTimers(model)
    with timers.active():
        total = timed(render)
    stages = dict(timers.seconds)
    stages["rest"] = max(total - sum(stages.values()), 0.0)
    stages["total"] = total
    median_seconds = statistics.median(seconds)
    return Result(
        network=network,
        size=size,
        dtype=dtype_name,
        chunk_rays=chunk_rays,
        threads=torch.get_num_threads(),
        seconds=median_seconds,
        rays_per_second=size * size / median_seconds,
        peak_bytes=peak,
        peak_method=peak_method,
        flops=flops,
        achieved_gflops=flops / median_seconds / 1e9,
        gemm_gflops=statistics.median(rates),
        fraction=statistics.median(fractions),
        stages=stages,
        all_seconds=seconds,
        all_fractions=fractions,
    )


def measure_in_subprocess(
    network: str,
    size: int,
    dtype_name: str,
    repeats: int,
    chunk_rays: int,
    threads: int,
    clock: str = "wall",
) -> Result:
    command = [
        sys.executable,
        "-m",
        "benchmarks.deepddf_speed",
        "--probe",
        network,
        str(size),
        dtype_name,
        "--repeats",
        str(repeats),
        "--chunk-rays",
        str(chunk_rays),
        "--threads",
        str(threads),
        "--clock",
        clock,
    ]
    output = subprocess.run(
        command,
        check=True,
        capture_output=True,
        text=True,
        cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
    ).stdout
    return Result(**json.loads(output.strip().splitlines()[-1]))


@dataclass
class Agreement:
    """fp32 vs bf16 renders of the same views: inverse-distance differences where both masks are
    set."""

    views: int
    size: int
    max_abs: float
    mean_abs: float
    mean_fp32: float
    mask_disagreement: float
    both_hit: float


def bf16_agreement(
    model: DeepDDF,
    latent: torch.Tensor,
    intrinsics: torch.Tensor,
    cam_to_obj: torch.Tensor,
    size: int,
    chunk_rays: int = DEFAULT_CHUNK_RAYS,
) -> Agreement:
    """Render ``(latent, intrinsics, cam_to_obj)`` (each with a leading view dimension V) in fp32
    and under bf16 autocast and compare the inverse-distance images (use this with a trained
    model)."""
    with torch.inference_mode():
        reference = render_depth(model, latent, intrinsics, cam_to_obj, size, size, chunk_rays)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            low = render_depth(model, latent, intrinsics, cam_to_obj, size, size, chunk_rays)
    both = reference.mask & low.mask
    difference = (reference.inverse_distance - low.inverse_distance.float()).abs()[both]
    return Agreement(
        views=latent.shape[0],
        size=size,
        max_abs=difference.max().item() if difference.numel() else 0.0,
        mean_abs=difference.mean().item() if difference.numel() else 0.0,
        mean_fp32=reference.inverse_distance[both].mean().item() if difference.numel() else 0.0,
        mask_disagreement=(reference.mask ^ low.mask).float().mean().item(),
        both_hit=both.float().mean().item(),
    )


# ----------------------------------------------------------------------------------------- report


def format_table(results: list[Result]) -> str:
    header = ["network", "size", "dtype", "s/image", "rays/s", "peak MiB", "GFLOP/image"]
    header += ["achieved GFLOP/s", "GEMM GFLOP/s", "fraction", "decoder", "sampling", "MLP", "rest"]
    rows = []
    for r in results:
        share = {k: r.stages[k] / r.stages["total"] for k in ("decoder", "sampling", "mlp", "rest")}
        rows.append(
            [
                r.network,
                f"{r.size}²",
                r.dtype,
                f"{r.seconds:.3g}",
                f"{r.rays_per_second:,.0f}",
                f"{r.peak_bytes / 2**20:.0f}",
                f"{r.flops / 1e9:.3g}",
                f"{r.achieved_gflops:.3g}",
                f"{r.gemm_gflops:.3g}",
                f"{r.fraction:.0%}",
                *(f"{share[k]:.1%}" for k in ("decoder", "sampling", "mlp", "rest")),
            ]
        )
    return markdown_table(header, rows).rstrip("\n")


def format_agreement(rows: list[tuple[str, Agreement]]) -> str:
    header = ["network", "views", "size", "max abs Δ inverse", "mean abs Δ", "mean inverse (fp32)"]
    header += ["mask disagree", "both hit"]
    cells = [
        [
            network,
            a.views,
            f"{a.size}²",
            f"{a.max_abs:.3g}",
            f"{a.mean_abs:.3g}",
            f"{a.mean_fp32:.3g}",
            f"{a.mask_disagreement:.2%}",
            f"{a.both_hit:.1%}",
        ]
        for network, a in rows
    ]
    return markdown_table(header, cells).rstrip("\n")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[128, 256])
    parser.add_argument(
        "--networks", nargs="+", choices=sorted(NETWORKS), default=["paper", "tiny"]
    )
    parser.add_argument("--dtypes", nargs="+", choices=sorted(DTYPES), default=["fp32", "bf16"])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--chunk-rays", type=int, default=DEFAULT_CHUNK_RAYS)
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    parser.add_argument(
        "--clock",
        choices=sorted(CLOCKS),
        default="wall",
        help="cpu: process CPU time instead of wall time (use with --threads 1 on a loaded "
        "machine)",
    )
    parser.add_argument("--agreement-size", type=int, default=128)
    parser.add_argument(
        "--agreement-views", type=int, default=4, help="0 skips the fp32-vs-bf16 comparison"
    )
    parser.add_argument(
        "--square-gemm", type=int, default=1024, help="reference GEMM size (0 skips it)"
    )
    parser.add_argument(
        "--check-flops", action="store_true", help="cross-check the count with FlopCounterMode"
    )
    parser.add_argument("--in-process", action="store_true", help="no subprocess per configuration")
    parser.add_argument("--json", help="also write the results to this file")
    parser.add_argument(
        "--probe", nargs=3, metavar=("NETWORK", "SIZE", "DTYPE"), help=argparse.SUPPRESS
    )
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    set_clock(args.clock)

    if args.probe:  # one configuration in this fresh process, as JSON on the last line
        network, size, dtype_name = args.probe
        print(
            json.dumps(
                asdict(measure(network, int(size), dtype_name, args.repeats, args.chunk_rays))
            )
        )
        return

    print(machine_description())
    for dtype_name in args.dtypes if args.square_gemm else ():
        rate = square_gemm_rate(DTYPES[dtype_name], args.square_gemm)
        print(f"square GEMM {args.square_gemm}³ {dtype_name}: {rate:.3g} GFLOP/s")
    print(
        f"chunk_rays {args.chunk_rays}; {args.repeats} repeats (medians); {args.clock} clock; "
        f"paper's GPU: {PAPER_GPU_SECONDS_256} s per 256² image\n"
    )
    results = []
    for network in args.networks:
        for size in args.sizes:
            for dtype_name in args.dtypes:
                if args.in_process:
                    result = measure(network, size, dtype_name, args.repeats, args.chunk_rays)
                else:
                    result = measure_in_subprocess(
                        network,
                        size,
                        dtype_name,
                        args.repeats,
                        args.chunk_rays,
                        args.threads,
                        args.clock,
                    )
                results.append(result)
                print(
                    f"  {network} {size}² {dtype_name}: {result.seconds:.3g} s, fraction "
                    f"{result.fraction:.0%} (repeats: "
                    f"{', '.join(f'{s:.3g} s' for s in result.all_seconds)})",
                    flush=True,
                )
    print()
    print(format_table(results))
    print(
        "\nProfile columns: share of one render's time (decoder = f_d, sampling = ray_features, "
        "MLP = f_mlp, rest = rays, sphere, chunking, images). GEMM GFLOP/s: F.linear over f_mlp's "
        "layer shapes in the same dtype, measured right before and after each render (median over "
        "repeats); fraction: the median over repeats of achieved / that render's GEMM rate (under "
        "changing load it can differ from the ratio of the two medians)."
    )
    if "bf16" in args.dtypes and not torch.ops.mkldnn._is_mkldnn_bf16_supported():
        print(
            "bf16: this CPU has no bf16 matrix instructions (avx512_bf16 / AMX) and oneDNN "
            "refuses bf16, so bf16 matrix products run in torch's reference kernel; fp32 is the "
            "fast path here."
        )
    if args.check_flops:
        for network in args.networks:
            model = build_model(network)
            size = min(args.sizes)
            _, intrinsics, cam_to_obj = views(model, 1)
            rays = entering_rays(intrinsics(size), cam_to_obj, size, model.config.surface_radius)
            print(
                f"FLOPs {network} {size}²: analytical "
                f"{flops_per_image(model, size, size, rays):,}, FlopCounterMode "
                f"{counted_flops(model, size, args.chunk_rays):,}"
            )
    agreements = []
    if args.agreement_views and "bf16" in args.dtypes:
        for network in args.networks:
            model = build_model(network)
            latent, intrinsics, cam_to_obj = views(model, args.agreement_views, seed=1)
            agreements.append(
                (
                    network,
                    bf16_agreement(
                        model,
                        latent,
                        intrinsics(args.agreement_size),
                        cam_to_obj,
                        args.agreement_size,
                        args.chunk_rays,
                    ),
                )
            )
        print(
            "\nfp32 vs bf16 autocast, same views (randomly initialised networks: a sanity number)\n"
        )
        print(format_agreement(agreements))
    if args.json:
        report = {
            "machine": machine_description(),
            "results": [asdict(r) for r in results],
            "agreement": [(n, asdict(a)) for n, a in agreements],
        }
        write_text_atomic(args.json, json.dumps(report, indent=1) + "\n")


if __name__ == "__main__":
    main()
