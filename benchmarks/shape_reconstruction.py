"""The paper's Table 2: single-view shape reconstruction with known pose, DeepDDF against DIST
(DeepSDF rendered by sphere tracing), on the same test shapes, in one run.

    python -m benchmarks.shape_reconstruction --deepddf weights/tiny/deepddf_tiny.ckpt
        --deepsdf weights/tiny/deepsdf_tiny.ckpt [--shapes 8] [--size 64] [--render-size 256]
        [--steps 200] [--lr 1e-3] [--fusion-size 64] [--chamfer-points 5000] [--tracer dist|exact]
        [--dist-omega W] [--dist-max-step 0.1] [--chunk 16384] [--repeats 5] [--threads 1] [--clock
        cpu|wall] [--device cpu|cuda] [--json OUT]

Both checkpoints must have been trained on the same shapes (their ``data_identity``: category, count
and the hash of the shapes' keys); the test shapes are the DeepDDF run's test split (the DeepSDF
data module splits the same way), the first ``--shapes`` of them, each observed in one ``--size``²
depth image with a 60° field of view from a random viewpoint on the unit sphere (the DeepDDF data
module's test views).

For each shape and model, supplement A.4: the latent starts at the model's mean training latent and
Adam (``--lr``, ``--steps``; the paper: 1e-3, 200) minimises ``10 · mean |I_est − I_obs| + ‖z‖``
over inverse ray distances, the camera pose known. DeepDDF:
:func:`estimation.shape_inference.infer_latent`; DIST:
:func:`estimation.sdf_shape_inference.infer_sdf_latent` (DIST's tracer, K = 1 sample per pixel as
the paper used, no normal term, steps clamped to the DeepSDF's training clamp, ``--dist-max-step``;
``--tracer dist``, the default, is DIST's own step schedule,
:data:`estimation.sdf_shape_inference.DEEPSDF_TRACING`, and ``exact`` traces every level to
convergence, :data:`estimation.sdf_shape_inference.DEEPSDF_EXACT_TRACING`; ``--dist-omega``: the
over-relaxation). Then each model's surface is seen from the 6 octahedron viewpoints at
``--fusion-size``² (DeepDDF rendered, DeepSDF traced), the points are fused, and the Chamfer
distance to ``--chamfer-points`` points sampled on the true mesh is taken (squared, normalised by
the true bounding-box diagonal, reported ×10⁻³: the paper's metric).

Seconds are this process's CPU time with ``--clock cpu`` (the default on the CPU, robust to other
jobs on the machine; meaningful with one thread) or wall-clock time (``--clock wall``, always on
CUDA).

Columns: **s / render** the median of ``--repeats`` renders of one ``--render-size``² depth image
with the first test shape's fitted latent, after one warm-up, the two models' renders interleaved
(depth only: DeepDDF's direct output; the tracer's march without gradient steps or normals; its SDF
evaluations are in the JSON); **peak MiB / render** the growth of the
resident set during the first render in a freshly spawned process (CPU: what the fits before it
freed would hide it otherwise) or ``torch.cuda.max_memory_allocated`` (CUDA), both renderers
evaluating their network on at most ``--chunk`` inputs at a time (DeepDDF's rays per chunk, the
tracer's points per SDF call: the same number of network evaluations, so the memory compares the
methods, not their chunk sizes); **s / reconstruction** the mean time of one shape's latent fit;
**Chamfer** mean and median over the shapes. A model that sees no surface of a shape (empty cloud)
is counted in ``empty`` and left out of its Chamfer mean, never silently averaged in. Beside each
time ratio, its spread in this run: the lowest and highest ratio over the interleaved pairs of
renders and over the shapes' reconstructions.
"""

from __future__ import annotations

import argparse
import json
import statistics
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import torch

from benchmarks.timing import (
    machine_description,
    peak_memory_in_fresh_process,
    peak_memory_on,
    set_clock,
    timed_on,
)
from datamodules.deepddf_views import DeepDDFDataModule
from estimation.sdf_shape_inference import (
    DEEPSDF_EXACT_TRACING,
    DEEPSDF_TRACING,
    frozen_for_inference,
    infer_sdf_latent,
    traced_point_cloud,
)
from estimation.shape_inference import fuse_point_cloud, infer_latent, sample_surface
from estimation.sphere_tracing import trace_depth
from estimation.sphere_tracing_settings import TracedDepth, TracingSettings
from geometry.cameras import intrinsics_from_fov
from lightning_modules.deepsdf_module import load_deepsdf
from lightning_modules.frozen_deepddf import load_frozen_deepddf
from metrics.chamfer import ChamferDistance
from networks.deepddf_rendering import render_depth
from reports.files import write_text_atomic
from reports.tables import markdown_table

TRACERS = {"dist": DEEPSDF_TRACING, "exact": DEEPSDF_EXACT_TRACING}
"""``--tracer``'s settings for the DeepSDF (module docstring)."""

DATA_SETTINGS = ("category", "shapenet_root", "num_procedural", "seed", "source", "fov_degrees")
"""The DeepDDF run's data-module settings that choose and view the shapes."""


def test_data(deepddf_checkpoint: str | Path, size: int) -> DeepDDFDataModule:
    """The DeepDDF run's data module (its stored settings) with ``size``² test views, set up."""
    stored = torch.load(deepddf_checkpoint, map_location="cpu", weights_only=True).get(
        "datamodule_hyper_parameters"
    )
    if not stored:
        raise ValueError(
            f"{deepddf_checkpoint}: no datamodule_hyper_parameters (a DeepDDF fit's checkpoint has "
            "them)"
        )
    data = DeepDDFDataModule(
        **{key: stored[key] for key in DATA_SETTINGS if key in stored}, test_image_size=size
    )
    data.setup("test")
    return data


def check_same_shapes(
    deepddf_identity: dict, deepsdf_identity: dict, deepddf: str | Path, deepsdf: str | Path
):
    """Refuse two checkpoints whose latents were trained on different shapes, naming both."""
    for key in ("category", "instances", "keys_sha256"):
        if deepddf_identity.get(key) != deepsdf_identity.get(key):
            raise ValueError(
                f"the DeepDDF ({deepddf}) and the DeepSDF ({deepsdf}) were trained on different "
                f"shapes: {key} {deepddf_identity.get(key)!r} vs {deepsdf_identity.get(key)!r}; "
                "train the DeepSDF with the DeepDDF run's data settings "
                "(configs/deepsdf_tiny.yaml matches configs/deepddf_tiny.yaml)"
            )


def chamfer_or_none(cloud: torch.Tensor, truth: torch.Tensor) -> float | None:
    """The normalised squared Chamfer distance ×10⁻³ of one cloud, None for an empty one."""
    if len(cloud) == 0:
        return None
    metric = ChamferDistance(reduction="none")
    metric.update([cloud.float().cpu()], [truth])
    return float(metric.compute().reshape(-1)[0]) * 1e3


def summary_of(values: list[float | None]) -> dict:
    """Mean and median of the non-empty values, and how many were empty."""
    present = [value for value in values if value is not None]
    return {
        "mean": statistics.fmean(present) if present else None,
        "median": statistics.median(present) if present else None,
        "empty": len(values) - len(present),
        "per_shape": values,
    }


def fit_shape(
    deepddf,
    deepsdf,
    ddf_start: torch.Tensor,
    sdf_start: torch.Tensor,
    view: dict[str, torch.Tensor],
    args: argparse.Namespace,
    settings: TracingSettings,
    device: torch.device,
) -> tuple[dict[str, torch.Tensor], dict[str, float]]:
    """Both models' (Z,) latents fitted to one test view (the object at the origin of the view's
    world), and the seconds each fit took."""
    depth, mask, intrinsics, pose = (
        view[key][None] for key in ("depth", "mask", "intrinsics", "cam_to_world")
    )
    fitted = {}

    def fit_deepddf() -> None:
        fitted["DeepDDF"] = infer_latent(
            deepddf,
            ddf_start[None],
            depth[None],
            mask[None],
            intrinsics[None],
            pose[None],
            args.steps,
            args.lr,
        )[0]

    def fit_dist() -> None:
        fitted["DIST"] = infer_sdf_latent(
            deepsdf,
            sdf_start,
            depth,
            mask,
            intrinsics,
            pose,
            args.steps,
            args.lr,
            settings=settings,
        )

    seconds = {"DeepDDF": timed_on(device, fit_deepddf), "DIST": timed_on(device, fit_dist)}
    return fitted, seconds


def reconstruct(args: argparse.Namespace, device: torch.device) -> dict:
    """Fit both models to the test shapes, time it, and measure the Chamfer distances."""
    deepddf, ddf_latents, ddf_identity = load_frozen_deepddf(args.deepddf)
    deepsdf, sdf_latents, sdf_identity = load_deepsdf(args.deepsdf)
    check_same_shapes(ddf_identity, sdf_identity, args.deepddf, args.deepsdf)
    deepddf, deepsdf = deepddf.to(device).eval(), deepsdf.to(device).eval()
    ddf_start, sdf_start = ddf_latents.mean(0).to(device), sdf_latents.mean(0).to(device)
    data = test_data(args.deepddf, args.size)
    count = min(args.shapes, len(data.test_views))
    settings = replace(TRACERS[args.tracer], omega=args.dist_omega, max_step=args.dist_max_step)
    seconds = {"DeepDDF": [], "DIST": []}
    chamfer = {"DeepDDF": [], "DIST": []}
    latents = {}
    for index in range(count):
        view = {key: value.to(device) for key, value in data.test_views[index].items()}
        instance = int(view["instance"])
        fitted, fit_seconds = fit_shape(
            deepddf, deepsdf, ddf_start, sdf_start, view, args, settings, device
        )
        for name, value in fit_seconds.items():
            seconds[name].append(value)
        truth = sample_surface(data.test_mesh(instance), args.chamfer_points, seed=instance)
        clouds = {
            "DeepDDF": fuse_point_cloud(deepddf, fitted["DeepDDF"][None], args.fusion_size)[0],
            "DIST": traced_point_cloud(
                deepsdf, fitted["DIST"], args.fusion_size, settings=settings
            ),
        }
        for name, cloud in clouds.items():
            chamfer[name].append(chamfer_or_none(cloud, truth))
        if index == 0:
            latents = fitted
        print(
            f"shape {index + 1}/{count} ({data.test_key(instance)}): "
            + ", ".join(
                f"{name} {seconds[name][-1]:.1f} s, Chamfer x1e-3 {chamfer[name][-1]}"
                for name in seconds
            ),
            flush=True,
        )
    renders = time_renders(latents, data, settings, args, device)
    return {
        name: {
            "seconds_per_reconstruction": statistics.fmean(seconds[name]),
            "seconds_per_reconstruction_per_shape": seconds[name],
            "chamfer_x1e3": summary_of(chamfer[name]),
            **renders[name],
        }
        for name in seconds
    } | {"shapes": count}


def deepddf_renderer(
    checkpoint: str,
    latent: torch.Tensor,
    intrinsics: torch.Tensor,
    pose: torch.Tensor,
    size: int,
    chunk: int,
) -> Callable[[], object]:
    """One timed DeepDDF render: the ``size``² depth image of the (Z,) ``latent`` seen by (3, 3)
    ``intrinsics`` from the (4, 4) camera-to-object ``pose``, the DeepDDF of ``checkpoint`` queried
    in chunks of ``chunk`` rays."""
    deepddf = load_frozen_deepddf(checkpoint)[0].to(latent.device).eval()

    def render() -> object:
        with torch.inference_mode():
            return render_depth(
                deepddf, latent[None], intrinsics[None], pose[None], size, size, chunk_rays=chunk
            )

    return render


def dist_renderer(
    checkpoint: str,
    latent: torch.Tensor,
    intrinsics: torch.Tensor,
    pose: torch.Tensor,
    size: int,
    settings: TracingSettings,
) -> Callable[[], TracedDepth]:
    """One timed DIST render: the same image of the DeepSDF of ``checkpoint`` sphere-traced with
    ``settings``."""
    deepsdf = load_deepsdf(checkpoint)[0].to(latent.device)

    def render() -> TracedDepth:
        with frozen_for_inference(deepsdf):
            return trace_depth(deepsdf.sdf_of(latent), intrinsics, pose, size, size, settings)

    return render


def time_renders(
    latents: dict[str, torch.Tensor],
    data: DeepDDFDataModule,
    settings: TracingSettings,
    args: argparse.Namespace,
    device: torch.device,
) -> dict[str, dict]:
    """Seconds and peak memory of one ``--render-size``² depth image per model (module docstring):
    the peak of the first render in a fresh process on the CPU (the fits before it leave memory
    behind), in this one on CUDA; then the median time of ``--repeats`` renders here."""
    size = args.render_size
    intrinsics = intrinsics_from_fov(data.hparams.fov_degrees, size, size).to(device)
    pose = data.test_views[0]["cam_to_world"].to(device)  # the first shape's test viewpoint
    builders = {
        "DeepDDF": (
            deepddf_renderer,
            (args.deepddf, latents["DeepDDF"], intrinsics, pose, size, args.chunk),
        ),
        "DIST": (
            dist_renderer,
            (
                args.deepsdf,
                latents["DIST"],
                intrinsics,
                pose,
                size,
                replace(settings, grad_steps=0, chunk_points=args.chunk),
            ),
        ),
    }
    results, renders = {}, {}
    for name, (build, build_args) in builders.items():
        render = renders[name] = build(*build_args)
        if device.type == "cuda":
            peak, method = peak_memory_on(device, render)  # also the warm-up
        else:
            peak, method = peak_memory_in_fresh_process(
                build, *(a.detach() if torch.is_tensor(a) else a for a in build_args)
            )
            render()  # the warm-up
        results[name] = {"peak_mib_per_render": peak / 2**20, "peak_method": method}
    times = {name: [] for name in renders}
    for _ in range(args.repeats):  # interleaved, so that a changing load meets both alike
        for name, render in renders.items():
            times[name].append(timed_on(device, render))
    for name, seconds in times.items():
        results[name] |= {
            "seconds_per_render": statistics.median(seconds),
            "seconds_per_render_repeats": seconds,
        }
    results["DIST"]["sdf_points_per_render"] = renders["DIST"]().sdf_points
    return results


def report(result: dict, args: argparse.Namespace) -> str:
    """The table of :func:`main` as markdown, with the DIST / DeepDDF ratios."""
    lines = [
        f"{result['shapes']} test shapes, {args.size}² observed view, {args.steps} Adam steps at "
        f"lr {args.lr}; renders {args.render_size}²; DIST's tracer: {args.tracer}, omega "
        f"{args.dist_omega}, {result['DIST']['sdf_points_per_render']:,} SDF points per render; "
        f"seconds: {args.clock} clock; {result['machine']}",
        "",
    ]
    rows = []
    for name in ("DeepDDF", "DIST"):
        entry, chamfer = result[name], result[name]["chamfer_x1e3"]
        mean = "-" if chamfer["mean"] is None else f"{chamfer['mean']:.2f}"
        median = "-" if chamfer["median"] is None else f"{chamfer['median']:.2f}"
        rows.append(
            [
                name,
                f"{entry['seconds_per_render']:.4f}",
                f"{entry['peak_mib_per_render']:.0f}",
                f"{entry['seconds_per_reconstruction']:.2f}",
                mean,
                median,
                chamfer["empty"],
            ]
        )
    header = ["model", "s / render", "peak MiB / render", "s / reconstruction"]
    header += ["Chamfer x1e-3 mean", "median", "empty"]
    lines += markdown_table(header, rows).splitlines()
    ratios, spread = (
        result["ratios_dist_over_deepddf"],
        result.get("ratio_spread_dist_over_deepddf", {}),
    )
    lines.append(
        "\nDIST / DeepDDF: "
        + ", ".join(
            (f"{key} {value:.2f}" if value is not None else f"{key} -")
            + (
                f" ({spread[key][0]:.2f}–{spread[key][1]:.2f} {SPREAD_OVER[key]})"
                if key in spread
                else ""
            )
            for key, value in ratios.items()
        )
    )
    return "\n".join(lines)


def ratios(result: dict) -> dict[str, float | None]:
    """DIST's numbers over DeepDDF's (render time, peak memory, reconstruction time, mean
    Chamfer)."""
    ddf, dist = result["DeepDDF"], result["DIST"]
    chamfer = None
    if ddf["chamfer_x1e3"]["mean"] and dist["chamfer_x1e3"]["mean"] is not None:
        chamfer = dist["chamfer_x1e3"]["mean"] / ddf["chamfer_x1e3"]["mean"]
    return {
        "render time": dist["seconds_per_render"] / ddf["seconds_per_render"],
        "peak memory": dist["peak_mib_per_render"] / ddf["peak_mib_per_render"]
        if ddf["peak_mib_per_render"] > 0
        else None,
        "reconstruction time": dist["seconds_per_reconstruction"]
        / ddf["seconds_per_reconstruction"],
        "Chamfer": chamfer,
    }


SPREAD_OVER = {"render time": "over the repeats", "reconstruction time": "over the shapes"}
"""What each ratio's spread is taken over (:func:`ratio_spread`)."""


def ratio_spread(result: dict) -> dict[str, list[float]]:
    """``[lowest, highest]`` of DIST's time over DeepDDF's per interleaved pair of renders and per
    shape's reconstruction: the noise of the render and reconstruction ratios within this run."""
    ddf, dist = result["DeepDDF"], result["DIST"]
    spread = {}
    for key, field in (
        ("render time", "seconds_per_render_repeats"),
        ("reconstruction time", "seconds_per_reconstruction_per_shape"),
    ):
        pairs = [
            theirs / mine for mine, theirs in zip(ddf[field], dist[field], strict=True) if mine > 0
        ]
        if pairs:
            spread[key] = [min(pairs), max(pairs)]
    return spread


def main(argv: list[str] | None = None) -> dict:
    args = parse_arguments(argv)
    torch.set_num_threads(args.threads)
    set_clock(args.clock)
    device = torch.device(args.device)
    result = reconstruct(args, device)
    result["machine"] = machine_description() + (
        f"; GPU {torch.cuda.get_device_name(device)}" if device.type == "cuda" else ""
    )
    result["ratios_dist_over_deepddf"] = ratios(result)
    result["ratio_spread_dist_over_deepddf"] = ratio_spread(result)
    result["arguments"] = vars(args)
    print(report(result, args))
    if args.json:
        write_text_atomic(args.json, json.dumps(result, indent=1) + "\n")
    return result


def parse_arguments(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.shape_reconstruction", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--deepddf", default="weights/tiny/deepddf_tiny.ckpt")
    parser.add_argument("--deepsdf", default="weights/tiny/deepsdf_tiny.ckpt")
    parser.add_argument("--shapes", type=int, default=8)
    parser.add_argument(
        "--size", type=int, default=64, help="the observed view's side (the paper: 256)"
    )
    parser.add_argument("--render-size", type=int, default=256, help="the timed renders' side")
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--fusion-size", type=int, default=64)
    parser.add_argument("--chamfer-points", type=int, default=5000)
    parser.add_argument(
        "--tracer",
        choices=tuple(TRACERS),
        default="dist",
        help="DIST's step schedule (dist) or every level to convergence (exact)",
    )
    parser.add_argument(
        "--dist-omega",
        type=float,
        default=DEEPSDF_TRACING.omega,
        help="the tracer's over-relaxation, in [1, 2)",
    )
    parser.add_argument(
        "--dist-max-step",
        type=float,
        default=DEEPSDF_TRACING.max_step,
        help="the tracer's step clamp (the DeepSDF's training clamp)",
    )
    parser.add_argument(
        "--chunk",
        type=int,
        default=16384,
        help="network evaluations per chunk in the timed renders, the same for both models",
    )
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    parser.add_argument(
        "--clock",
        choices=("cpu", "wall"),
        default=None,
        help="CPU time of this process (default on the CPU) or wall-clock time (always on CUDA)",
    )
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    if (
        min(
            args.shapes,
            args.size,
            args.render_size,
            args.steps,
            args.fusion_size,
            args.chamfer_points,
            args.chunk,
            args.repeats,
            args.threads,
        )
        < 1
    ):
        parser.error("counts and sizes must be positive")
    if not 1.0 <= args.dist_omega < 2.0:
        parser.error(f"--dist-omega must lie in [1, 2), got {args.dist_omega}")
    if args.device == "cuda" and not torch.cuda.is_available():
        parser.error("--device cuda: no CUDA device")
    if args.device == "cuda" and args.clock == "cpu":
        parser.error(
            "--clock cpu would not see the GPU's time: use --clock wall with --device cuda"
        )
    args.clock = args.clock or ("wall" if args.device == "cuda" else "cpu")
    return args


if __name__ == "__main__":
    main()
