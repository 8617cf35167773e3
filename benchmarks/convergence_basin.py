"""The basin of convergence of a trained TransPoser (or baseline): where does it end, started from
the truth turned by a given angle?

    python -m benchmarks.convergence_basin --checkpoint C [--config configs/transposer_tiny.yaml]
        [--starts 0 15 30 45 90 135 haar] [--trajectories N] [--batch-size B] [--threads 1]
        [--test-instances test|val|train] [--exact-start] [--refine-steps N [--refine-rays M]
        [--refine-lr L] [--refine-rotation-only] [--refine-latent-rounds R [--refine-latent-steps N]
        [--refine-latent-lr L]]] [--json out.json] [--plot out.png]

An optimiser started at the answer must stay there, and one started near it must get there; a
regressor ends where it ends whatever the start. This runs one checkpoint on the same unseen test
trajectories (``--config``'s data with the checkpoint's stored data settings on top, the first
``--trajectories`` items spread over the chairs as in ``benchmarks.time_to_accuracy``) from each
start in ``--starts``:

* an angle ``a`` in degrees: the true rotation turned by exactly ``a`` about an axis drawn uniformly
  at random per trajectory (the same axis for every angle, seeded by the trajectory), ``R₀ =
  Rot(axis, a)·R``;
* ``haar``: the test's own uniformly random rotation
  (:data:`estimation.initial_estimate.INIT_ROTATIONS`);
* ``yaw``: upright, with the test's random yaw about the object's up axis.

Everything else of the initial estimate (translation noise, scale, the mean latent) is the test's
fixed, seeded one and the same for every start; with ``--exact-start`` (known chairs) the true
translation, scale and latent instead, so that only the rotation is off: what the network does when
nothing else is. Per start it reports after the last iteration (the checkpoint's ``iterations``):
the rotation error's median and mean in degrees (symmetry-aware, as the test's R), the fractions
within 5°/15°/30°, the median tilt of the object's up axis (the part of the error that is not a turn
about up), the translation's median Euclidean error (cm) and the fractions within 2/5 cm, the test's
T (mean translation MSE ×10⁻²) and, unless ``--no-shape``, S (mean Chamfer ×10⁻³ of DeepDDF's fused
shape); and per iteration the median rotation error.

``--test-instances val`` (or ``train``) tests known chairs instead, whose true latents DeepDDF has:
then, with the shape, S at the initial (mean) latent and at the true latents too, and the fraction
of the gap between them that the estimate closes, ``(S₀ − S_final) / (S₀ − S_true)`` from the means,
over all trajectories and over those whose final rotation is within 15° (the shape cannot improve
while the rotation is wrong).

``--refine-steps N`` adds the pose refinement after the last iteration
(:mod:`estimation.pose_refinement`): the final errors are then the refined estimate's, and the
per-iteration medians end with it.

``--json`` writes them with the command; ``--plot`` draws the final median rotation error and the
15° success rate against the starting angle.
"""

from __future__ import annotations

import argparse
import math
import shlex
import sys
from dataclasses import asdict
from pathlib import Path

import torch
from kornia.geometry.conversions import axis_angle_to_rotation_matrix

import cli
import shapes.rendering  # noqa: F401  (selects the EGL platform before anything imports PyOpenGL)
from benchmarks.time_to_accuracy import load_test_batches
from benchmarks.timing import machine_description
from estimation.initial_estimate import sample_seed
from estimation.loop import estimate_shape_and_pose
from estimation.pose_refinement import PoseRefinement, refine_pose
from estimation.shape_inference import sample_surface
from lightning_modules.error_distributions import ErrorDistributions, rotation_degrees
from lightning_modules.transposer_evaluation import batch_symmetry_labels
from lightning_modules.transposer_module import TransPoserModule
from metrics.functional.rotation import rotation_error
from metrics.functional.translation import translation_error
from networks.estimate import Estimate
from reports.files import write_text_atomic, written_figure
from reports.tables import markdown_table

DEFAULT_STARTS = ("0", "15", "30", "45", "90", "135", "haar")
NAMED_STARTS = ("haar", "yaw")
AXIS_SEED_OFFSET = 7919
"""Added to the module's seed for the generators of the starting axes (apart from the initial
estimates')."""


def start_rotation(truth: torch.Tensor, degrees: float, seeds: list[int]) -> torch.Tensor:
    """(B, 3, 3) ``Rot(axis_b, degrees)·R_b``: each true rotation turned by exactly ``degrees``
    about an axis drawn uniformly from the generator seeded by ``seeds[b]`` (so the axis does not
    depend on the angle)."""
    axes = []
    for seed in seeds:
        axis = torch.randn(3, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
        axes.append(axis / torch.linalg.vector_norm(axis))
    turn = axis_angle_to_rotation_matrix(torch.stack(axes) * math.radians(degrees))
    return (turn @ truth.double()).to(truth.dtype)


def initial_estimates(
    module: TransPoserModule, batch: dict, start: str, exact: bool = False
) -> Estimate:
    """The batch's fixed initial estimates with the rotation of ``start`` (module docstring);
    ``exact``: the true translation, scale and latent instead of the test's noisy ones and the mean
    latent (known chairs only)."""
    if start in NAMED_STARTS:
        initial = module.initial_estimate(batch, fixed=True, rotation_mode=start)
        if not exact:
            return initial
        rotation = initial.rotation()
    else:
        initial = module.initial_estimate(
            batch, fixed=True, rotation_mode="axis_angle", rotation_max_deg=0.0
        )
        seeds = [
            sample_seed(module.initialisation.seed + AXIS_SEED_OFFSET, int(i), int(t))
            for i, t in zip(batch["instance"], batch["trajectory"], strict=True)
        ]
        rotation = start_rotation(batch["rotation"], float(start), seeds)
    if exact:
        return Estimate.from_pose(
            rotation, batch["scale"], batch["translation"], module.target(batch)["latent"]
        )
    return Estimate.from_pose(rotation, initial.s, initial.p, initial.z)


def measure_start(
    module: TransPoserModule,
    data,
    batches: list[dict],
    start: str,
    with_shape: bool,
    exact: bool = False,
) -> dict:
    """The final errors and the per-iteration median rotation error from one start (module
    docstring)."""
    schedule, refinement = module.schedule, module.refinement
    distributions = ErrorDistributions(schedule.iterations + 1 + int(refinement.enabled))
    final = {"R": [], "tilt": [], "t": [], "T": [], "S": [], "S_initial": [], "S_true_latent": []}
    with torch.inference_mode():
        for batch in batches:
            views = module.views(batch)
            initial = initial_estimates(module, batch, start, exact)
            estimates = estimate_shape_and_pose(
                module.net,
                module.deepddf,
                views,
                initial,
                schedule.iterations,
                schedule.views_every,
                module.crop_size,
            ).estimates
            if refinement.enabled:
                estimates.append(refine_pose(module.deepddf, views, estimates[-1], refinement))
            labels = batch_symmetry_labels(batch)
            distributions.update(estimates, batch, labels)
            last = estimates[-1]
            final["R"].append(
                rotation_error(
                    last.rotation(), batch["rotation"], labels, degrees=True, reduction="none"
                )
            )
            final["tilt"].append(up_axis_tilt_degrees(last.d_g, batch["rotation"][:, :, 1]))
            final["t"].append(translation_error(last.p, batch["translation"], "euclidean", "none"))
            final["T"].append(translation_error(last.p, batch["translation"], "mse", "none"))
            if with_shape:
                truth = [
                    sample_surface(
                        data.test_mesh(int(i)), module.shape_evaluation.chamfer_points, seed=int(i)
                    )
                    for i in batch["instance"]
                ]
                final["S"].append(module.shape_error(last.z, truth))
                if data.hparams.test_instances != "test":
                    final["S_initial"].append(module.shape_error(initial.z, truth))
                    final["S_true_latent"].append(
                        module.shape_error(module.target(batch)["latent"], truth)
                    )
    summary = distributions.summary()
    rotation, distance, mse = (torch.cat(final[name]).double() for name in ("R", "t", "T"))
    row = {
        "R_median_deg": float(rotation.quantile(0.5)),
        "R_mean_deg": float(rotation.mean()),
        "up_tilt_median_deg": float(torch.cat(final["tilt"]).double().quantile(0.5)),
        **{name: values[-1] for name, values in summary["success_per_iteration"].items()},
        "t_median_cm": 100 * float(distance.quantile(0.5)),
        "T": float(mse.mean()) / 1e-2,
        "R_median_deg_per_iteration": [
            rotation_degrees(r) for r in summary["median_per_iteration"]["R"]
        ],
    }
    if with_shape:
        shape = torch.cat(final["S"]).double()
        row["S"] = float(shape[torch.isfinite(shape)].mean()) / 1e-3
    if final["S_initial"]:
        row |= known_shape_gap(
            *(torch.cat(final[name]).double() for name in ("S_initial", "S", "S_true_latent")),
            rotation,
        )
    return row


def up_axis_tilt_degrees(estimated_up: torch.Tensor, true_up: torch.Tensor) -> torch.Tensor:
    """(B,) angle in degrees between (B, 3) estimated and true object up axes (``R[:, 1]``): the
    part of the rotation error that is not a turn about up (the up axis is every symmetry's axis, so
    no symmetry changes it)."""
    cosine = torch.nn.functional.cosine_similarity(estimated_up.double(), true_up.double(), dim=-1)
    return torch.rad2deg(torch.arccos(cosine.clamp(-1.0, 1.0)))


def known_shape_gap(
    initial: torch.Tensor, last: torch.Tensor, floor: torch.Tensor, rotation_deg: torch.Tensor
) -> dict[str, float | int | None]:
    """S (×10⁻³) at the initial latent, at the estimate and at the true latents, and the gap closed
    ``(S₀ − S) / (S₀ − S_true)`` of the means, over the trajectories where all three are finite, and
    again over those of them whose final rotation error ``rotation_deg`` is within 15° (None where
    none is, or no gap). All inputs (N,)."""
    finite = torch.isfinite(initial) & torch.isfinite(last) & torch.isfinite(floor)
    row = {}
    for suffix, keep in (("", finite), ("_R_within_15deg", finite & (rotation_deg <= 15.0))):
        start, end, best = (
            float(values[keep].mean()) / 1e-3 if keep.any() else math.nan
            for values in (initial, last, floor)
        )
        gap = start - best
        row |= {
            f"S_initial{suffix}": start,
            f"S_true_latent{suffix}": best,
            f"S_gap_closed{suffix}": (start - end) / gap if gap > 0 else None,
            f"S_trajectories{suffix}": int(keep.sum()),
        }
    return row


def table(rows: dict[str, dict]) -> str:
    """The basin as a markdown table, one row per start."""
    lines = [
        markdown_table(
            [
                "start",
                "median R (°)",
                "mean R (°)",
                "up tilt (°)",
                "R ≤ 5°",
                "R ≤ 15°",
                "R ≤ 30°",
                "median t (cm)",
                "t ≤ 5 cm",
                "T",
                "S",
            ],
            [
                [
                    start if start in NAMED_STARTS else f"{start}°",
                    f"{row['R_median_deg']:.1f}",
                    f"{row['R_mean_deg']:.1f}",
                    f"{row['up_tilt_median_deg']:.1f}",
                    f"{row['R_within_5deg']:.0%}",
                    f"{row['R_within_15deg']:.0%}",
                    f"{row['R_within_30deg']:.0%}",
                    f"{row['t_median_cm']:.1f}",
                    f"{row['t_within_5cm']:.0%}",
                    f"{row['T']:.2f}",
                    f"{row['S']:.2f}" if "S" in row else "—",
                ]
                for start, row in rows.items()
            ],
        ).rstrip("\n")
    ]
    for start, row in rows.items():
        if "S_gap_closed" in row:
            closed, within = row["S_gap_closed"], row["S_gap_closed_R_within_15deg"]
            lines.append(
                f"known shapes from {start}: S {row['S_initial']:.2f} at the mean latent, "
                f"{row['S_true_latent']:.2f} at the true ones; gap closed {_percent(closed)} over "
                f"{row['S_trajectories']} trajectories, {_percent(within)} over the "
                f"{row['S_trajectories_R_within_15deg']} within 15°"
            )
    return "\n".join(lines) + "\n"


def _percent(fraction: float | None) -> str:
    return "—" if fraction is None else f"{fraction:.0%}"


def plot(rows: dict[str, dict], path: Path, title: str) -> Path:
    """The final median rotation error and the 15° success rate against the starting angle; named
    starts drawn as horizontal lines."""
    with written_figure(path, dpi=110, figsize=(10, 4)) as figure:
        left, right = figure.subplots(1, 2)
        angles = [start for start in rows if start not in NAMED_STARTS]
        x = [float(a) for a in angles]
        left.plot(x, [rows[a]["R_median_deg"] for a in angles], "o-", label="final")
        left.plot(x, x, "k:", label="start (no change)")
        right.plot(x, [rows[a]["R_within_15deg"] for a in angles], "o-", label="final")
        for named, style in zip([s for s in rows if s in NAMED_STARTS], ("--", "-."), strict=False):
            left.axhline(
                rows[named]["R_median_deg"], linestyle=style, color="gray", label=f"from {named}"
            )
            right.axhline(
                rows[named]["R_within_15deg"], linestyle=style, color="gray", label=f"from {named}"
            )
        left.set(xlabel="starting rotation error (°)", ylabel="median final rotation error (°)")
        right.set(xlabel="starting rotation error (°)", ylabel="fraction within 15°", ylim=(0, 1))
        for axis in (left, right):
            axis.grid(alpha=0.3)
            axis.legend(fontsize=8)
        figure.suptitle(title, fontsize=10)
        figure.tight_layout()
    return path


def load_module_and_test_batches(
    args: argparse.Namespace,
) -> tuple[TransPoserModule, object, list[dict]]:
    """``(module, datamodule, batches)``: ``args.checkpoint`` in eval mode on the CPU with
    ``args.threads`` threads, and its test batches
    (``benchmarks.time_to_accuracy.load_test_batches``)."""
    torch.set_num_threads(args.threads)
    module = TransPoserModule.load_from_checkpoint(args.checkpoint, map_location="cpu").eval()
    data, batches = load_test_batches(
        args.config,
        args.checkpoint,
        args.trajectories,
        args.batch_size,
        torch.device("cpu"),
        args.test_instances,
    )
    return module, data, batches


def main(argv: list[str] | None = None) -> dict:
    """Measure every start, print the table, write ``--json`` and ``--plot``; returns the JSON's
    content."""
    arguments = sys.argv[1:] if argv is None else argv
    args = parse_arguments(arguments)
    module, data, batches = load_module_and_test_batches(args)
    module.refinement = refinement_of(args)
    count = sum(len(batch["depth"]) for batch in batches)
    rows = {}
    for start in args.starts:
        rows[start] = measure_start(
            module, data, batches, start, not args.no_shape, args.exact_start
        )
        print(
            f"start {start}: median R {rows[start]['R_median_deg']:.1f}°, within 15° "
            f"{rows[start]['R_within_15deg']:.0%}",
            flush=True,
        )
    command = "python -m benchmarks.convergence_basin " + shlex.join(arguments)
    result = {
        "command": command,
        "machine": machine_description(),
        "checkpoint": str(args.checkpoint),
        "trajectories": count,
        "iterations": module.schedule.iterations,
        "refinement": asdict(module.refinement),
        "starts": rows,
        "units": "R in degrees (symmetry-aware), t in cm (Euclidean), T: translation MSE x1e-2, "
        "S: Chamfer x1e-3; success rates are fractions of trajectories",
    }
    print(table(rows), end="")
    if args.json is not None:
        import json

        write_text_atomic(args.json, json.dumps(result, indent=2) + "\n")
    if args.plot is not None:
        plot(
            rows,
            args.plot,
            f"{args.checkpoint.name}: {count} unseen test trajectories, "
            f"{module.schedule.iterations} iterations",
        )
    return result


def refinement_of(args: argparse.Namespace) -> PoseRefinement:
    """The pose refinement the ``--refine-*`` options ask for."""
    return PoseRefinement(
        args.refine_steps,
        args.refine_lr,
        args.refine_rays,
        args.refine_rotation_only,
        args.refine_latent_rounds,
        args.refine_latent_steps,
        args.refine_latent_lr,
    )


def add_test_set_arguments(parser: argparse.ArgumentParser) -> None:
    """``--checkpoint``, ``--config``, ``--trajectories``, ``--batch-size``, ``--threads``,
    ``--test-instances``: what :func:`load_module_and_test_batches` reads (this benchmark's and
    ``benchmarks.multi_start``'s)."""
    parser.add_argument(
        "--checkpoint", type=Path, required=True, help="a TransPoser (or baseline) checkpoint"
    )
    parser.add_argument(
        "--config",
        type=Path,
        default=cli.TRANSPOSER_DEMO_CONFIG,
        help="whose data settings (under the checkpoint's stored ones) give the test trajectories",
    )
    parser.add_argument(
        "--trajectories", type=int, default=None, help="the first N test items (default all)"
    )
    parser.add_argument("--batch-size", type=int, default=None, help="default the config's")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument(
        "--test-instances",
        choices=("test", "val", "train"),
        default="test",
        help="unseen test chairs, or known ones (with latents: the shape's gap closed)",
    )


def check_test_set_arguments(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Usage errors for a missing checkpoint file and counts below 1."""
    if not args.checkpoint.is_file():
        parser.error(f"--checkpoint: no file {args.checkpoint}")
    for name in ("trajectories", "batch_size", "threads"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be at least 1")


def parse_arguments(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.convergence_basin", description=__doc__.splitlines()[0]
    )
    add_test_set_arguments(parser)
    parser.add_argument(
        "--starts",
        nargs="+",
        default=list(DEFAULT_STARTS),
        help="angles in degrees (0 … 180) and/or 'haar', 'yaw'",
    )
    parser.add_argument(
        "--no-shape", action="store_true", help="skip S (DeepDDF's shape fusion, the slow part)"
    )
    parser.add_argument(
        "--exact-start",
        action="store_true",
        help="start at the true translation, scale and latent (only the rotation turned; known "
        "chairs)",
    )
    parser.add_argument(
        "--refine-steps",
        type=int,
        default=0,
        help="the pose refinement after the last iteration (estimation/pose_refinement.py; 0: "
        "none)",
    )
    parser.add_argument("--refine-rays", type=int, default=PoseRefinement.rays_per_view)
    parser.add_argument("--refine-lr", type=float, default=PoseRefinement.lr)
    parser.add_argument("--refine-rotation-only", action="store_true")
    parser.add_argument(
        "--refine-latent-rounds",
        type=int,
        default=PoseRefinement.latent_rounds,
        help="rounds of latent-only then pose steps after the first pose phase",
    )
    parser.add_argument("--refine-latent-steps", type=int, default=PoseRefinement.latent_steps)
    parser.add_argument("--refine-latent-lr", type=float, default=PoseRefinement.latent_lr)
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--plot", type=Path, default=None)
    args = parser.parse_args(argv)
    if args.exact_start and args.test_instances == "test":
        parser.error("--exact-start needs the true latents: --test-instances val or train")
    for start in args.starts:
        if start not in NAMED_STARTS:
            try:
                angle = float(start)
            except ValueError:
                parser.error(
                    f"--starts: {start!r} is neither an angle in degrees nor one of {NAMED_STARTS}"
                )
            if not 0.0 <= angle <= 180.0:
                parser.error(f"--starts: {start}° lies outside [0, 180]")
    check_test_set_arguments(parser, args)
    return args


if __name__ == "__main__":
    main()
