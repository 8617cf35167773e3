"""Where the pose refinement's floor lies: the refinement started *at* the true pose, with a given
latent.

    python -m benchmarks.refinement_floor --checkpoint C [--config configs/transposer_tiny.yaml]
        [--latents mean fitted true] [--trajectories N] [--test-instances test|val|train] [--steps
        200] [--rays 512 | --rays all] [--latent-steps 200] [--latent-lr 0.003] [--deepddf D]
        [--threads 1] [--json out.json]

No learned iteration runs: only the checkpoint's DeepDDF and its data settings are used;
``--deepddf`` puts another DeepDDF of the same training shapes in its place (e.g. one trained on
finer views), with its own latent table. Every trajectory starts
at its true rotation, translation and scale, with the latent of one of

* ``mean``: the test's initial latent (the latent table's mean,
  :func:`estimation.initial_estimate.initial_estimate`);
* ``fitted``: that latent after ``--latent-steps`` Adam steps on the latent alone at the true pose,
  through supplement A.4's objective on the trajectory's views — the best shape these views give
  DeepDDF when the pose is right;
* ``true``: the chair's own row of DeepDDF's latent table (known chairs only: ``--test-instances
  val`` or ``train``),

and then ``--steps`` Adam steps on the pose alone (:func:`estimation.pose_refinement.adam_phase`,
the shipped refinement's objective and learning rate). Where the pose ends is the floor a refinement
with that latent can reach; a drift away from the truth means the objective's minimum is elsewhere
with that shape. Per latent it reports the final rotation error's median, the fractions within 3°
and 5°, the translation's median error and, unless ``--no-shape``, S (mean Chamfer ×10⁻³ of
DeepDDF's fused shape at the latent).
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

import torch

import shapes.rendering  # noqa: F401  (selects the EGL platform before anything imports PyOpenGL)
from benchmarks.convergence_basin import (
    add_test_set_arguments,
    check_test_set_arguments,
    load_module_and_test_batches,
)
from benchmarks.timing import machine_description
from estimation.classical import autograd_copies
from estimation.pose_refinement import PoseRefinement, adam_phase, pose_and_latent_masks
from estimation.shape_inference import sample_surface
from lightning_modules.frozen_deepddf import check_latent_data, load_frozen_deepddf
from lightning_modules.transposer_evaluation import batch_symmetry_labels
from metrics.functional.rotation import rotation_error
from metrics.functional.translation import translation_error
from networks.estimate import Estimate
from reports.files import write_text_atomic
from reports.tables import markdown_table

LATENTS = ("mean", "fitted", "true")


def use_deepddf(module, checkpoint: Path) -> None:
    """Put the DeepDDF of ``checkpoint`` (a DeepDDF module's) and its latent table in ``module``'s
    place.

    Raises:
        ValueError: when its latents were trained on other shapes than the module's, naming both.
    """
    deepddf, latents, identity = load_frozen_deepddf(checkpoint)
    check_latent_data(module.deepddf_data, identity, checkpoint)
    if len(latents) != len(module.latent_table):
        raise ValueError(
            f"--deepddf {checkpoint}: {len(latents)} latents, the checkpoint's DeepDDF "
            f"{len(module.latent_table)}: train it on the same shapes"
        )
    module.deepddf = deepddf.requires_grad_(False).eval()
    module.latent_table = latents


def start_at_truth(
    module,
    batch: dict,
    latent: str,
    latent_steps: int,
    latent_lr: float,
    rays: int | None,
    seed: int,
) -> tuple[Estimate, object]:
    """``(estimate, views)``: the batch's true pose with the latent named by ``latent`` (module
    docstring), and its views as autograd-enabled copies."""
    views = module.views(batch)
    initial = module.initial_estimate(batch, fixed=True)
    z = module.target(batch)["latent"] if latent == "true" else initial.z
    start = Estimate.from_pose(batch["rotation"], batch["scale"], batch["translation"], z)
    copies, start = autograd_copies(views, start)
    if latent == "fitted":
        _, moving = pose_and_latent_masks(z.shape[1], like=start.p)
        start = adam_phase(
            module.deepddf, copies, start, moving, latent_steps, latent_lr, rays, seed + 1
        )
    return start, copies


def measure_latent(
    module, data, batches: list[dict], latent: str, args: argparse.Namespace
) -> dict:
    """The final errors of the pose refined from the truth with ``latent`` (module docstring), over
    all batches."""
    rays = None if args.rays == "all" else int(args.rays)
    final = {"R": [], "t": [], "S": []}
    with torch.inference_mode(False), torch.enable_grad():
        for batch in batches:
            start, views = start_at_truth(
                module, batch, latent, args.latent_steps, args.latent_lr, rays, args.seed
            )
            moving, _ = pose_and_latent_masks(start.z.shape[1], like=start.p)
            last = adam_phase(
                module.deepddf, views, start, moving, args.steps, args.lr, rays, args.seed
            )
            labels = batch_symmetry_labels(batch)
            final["R"].append(
                rotation_error(
                    last.rotation(), batch["rotation"], labels, degrees=True, reduction="none"
                )
            )
            final["t"].append(translation_error(last.p, batch["translation"], "euclidean", "none"))
            if not args.no_shape:
                truth = [
                    sample_surface(
                        data.test_mesh(int(i)), module.shape_evaluation.chamfer_points, seed=int(i)
                    )
                    for i in batch["instance"]
                ]
                with torch.no_grad():
                    final["S"].append(module.shape_error(start.z.detach(), truth))
    rotation, distance = (torch.cat(final[name]).double().detach() for name in ("R", "t"))
    row = {
        "R_median_deg": float(rotation.quantile(0.5)),
        "R_mean_deg": float(rotation.mean()),
        "R_within_3deg": float((rotation <= 3.0).double().mean()),
        "R_within_5deg": float((rotation <= 5.0).double().mean()),
        "t_median_cm": 100 * float(distance.quantile(0.5)),
    }
    if final["S"]:
        shape = torch.cat(final["S"]).double()
        row["S"] = float(shape[torch.isfinite(shape)].mean()) / 1e-3
    return row


def table(rows: dict[str, dict]) -> str:
    """The floor as a markdown table, one row per latent."""
    return markdown_table(
        ["latent", "median R (°)", "mean R (°)", "R ≤ 3°", "R ≤ 5°", "median t (cm)", "S"],
        [
            [
                latent,
                f"{row['R_median_deg']:.1f}",
                f"{row['R_mean_deg']:.1f}",
                f"{row['R_within_3deg']:.0%}",
                f"{row['R_within_5deg']:.0%}",
                f"{row['t_median_cm']:.1f}",
                f"{row['S']:.2f}" if "S" in row else "—",
            ]
            for latent, row in rows.items()
        ],
    )


def main(argv: list[str] | None = None) -> dict:
    """Measure every latent, print the table, write ``--json``; returns the JSON's content."""
    arguments = sys.argv[1:] if argv is None else argv
    args = parse_arguments(arguments)
    module, data, batches = load_module_and_test_batches(args)
    if args.deepddf is not None:
        use_deepddf(module, args.deepddf)
    rows = {}
    for latent in args.latents:
        rows[latent] = measure_latent(module, data, batches, latent, args)
        print(
            f"latent {latent}: median R {rows[latent]['R_median_deg']:.1f}°, within 5° "
            f"{rows[latent]['R_within_5deg']:.0%}",
            flush=True,
        )
    result = {
        "command": "python -m benchmarks.refinement_floor " + shlex.join(arguments),
        "machine": machine_description(),
        "checkpoint": str(args.checkpoint),
        "deepddf": None if args.deepddf is None else str(args.deepddf),
        "trajectories": sum(len(batch["depth"]) for batch in batches),
        "test_instances": args.test_instances,
        "steps": args.steps,
        "lr": args.lr,
        "rays_per_view": args.rays,
        "latent_steps": args.latent_steps,
        "latent_lr": args.latent_lr,
        "latents": rows,
        "units": "R in degrees (symmetry-aware), t in cm (Euclidean), S: Chamfer x1e-3; "
        "success rates are fractions of trajectories",
    }
    print(table(rows), end="")
    if args.json is not None:
        write_text_atomic(args.json, json.dumps(result, indent=2) + "\n")
    return result


def parse_arguments(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.refinement_floor", description=__doc__.splitlines()[0]
    )
    add_test_set_arguments(parser)
    parser.add_argument("--latents", nargs="+", choices=LATENTS, default=["mean", "fitted"])
    parser.add_argument("--steps", type=int, default=200, help="Adam steps on the pose")
    parser.add_argument("--lr", type=float, default=PoseRefinement.lr)
    parser.add_argument(
        "--rays",
        default=str(PoseRefinement.rays_per_view),
        help="rays per view, drawn once per phase, or 'all' (every pixel)",
    )
    parser.add_argument(
        "--latent-steps", type=int, default=200, help="the 'fitted' latent's Adam steps"
    )
    parser.add_argument("--latent-lr", type=float, default=PoseRefinement.latent_lr)
    parser.add_argument(
        "--seed", type=int, default=PoseRefinement.seed, help="seeds the rays drawn"
    )
    parser.add_argument(
        "--deepddf",
        type=Path,
        default=None,
        help="a DeepDDF checkpoint of the same training shapes in place of the checkpoint's",
    )
    parser.add_argument(
        "--no-shape", action="store_true", help="skip S (DeepDDF's shape fusion, the slow part)"
    )
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    if "true" in args.latents and args.test_instances == "test":
        parser.error("--latents true needs the chairs' own latents: --test-instances val or train")
    if args.rays != "all" and (not args.rays.isdigit() or int(args.rays) < 1):
        parser.error(f"--rays must be a positive count or 'all', got {args.rays!r}")
    if args.steps < 1 or args.latent_steps < 0:
        parser.error("--steps must be at least 1 and --latent-steps not negative")
    if args.deepddf is not None and not args.deepddf.is_file():
        parser.error(f"--deepddf: no file {args.deepddf}")
    check_test_set_arguments(parser, args)
    return args


if __name__ == "__main__":
    main()
