"""Does a trained TransPoser's update depend on what it observes? Its first update with the
observation-derived inputs zeroed or swapped between trajectories.

    python -m benchmarks.update_sensitivity --checkpoint C [--config configs/transposer_tiny.yaml]
        [--start 30] [--trajectories 32] [--threads 1] [--json OUT]

An optimiser's step is a function of the residual between what it sees and what its estimate
predicts: at the truth the observed and rendered surface maps agree and the step should vanish, away
from it the step should point at the truth. A regressor's step depends on the view, not on the
residual. For each test trajectory (``benchmarks.convergence_basin``'s trajectories and starts: the
truth turned by exactly ``--start`` degrees, or ``haar``) this builds the first iteration's inputs
(:func:`estimation.loop.prepare_step`, the first view) and runs the network on

* ``as observed``: the inputs as the loop builds them;
* ``difference zeroed``: the difference image (observed − predicted and the XOR mask) set to 0;
* ``difference swapped``: each trajectory gets the next trajectory's difference image (a real
  residual of another object and pose);
* ``observation swapped``: the observed surface map and the difference both from the next trajectory
  (what the network sees of the scene is another's; its own estimate's rendering kept).

Reported per input, medians over the trajectories: the rotation error after the step (degrees;
before it: the start), how far the step turns the estimate, and how far the resulting rotation lies
from the ``as observed`` step's (0 for a network that ignores that input). Trajectories are batched
by ``--batch-size`` (≥ 2, so there is a next trajectory to swap with; the last of a batch takes the
first's).
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

import torch

import cli
import shapes.rendering  # noqa: F401  (selects the EGL platform before anything imports PyOpenGL)
from benchmarks.convergence_basin import (
    NAMED_STARTS,
    initial_estimates,
    load_module_and_test_batches,
)
from estimation.loop import StepInputs, active_views, prepare_step
from geometry.rotations import geodesic_angle
from lightning_modules.transposer_evaluation import batch_symmetry_labels
from lightning_modules.transposer_module import TransPoserModule
from metrics.functional.rotation import rotation_error
from networks.estimate import Estimate, apply_update
from reports.files import write_text_atomic
from reports.tables import markdown_table

VARIANTS = ("as observed", "difference zeroed", "difference swapped", "observation swapped")


def variant_inputs(inputs: StepInputs, variant: str) -> StepInputs:
    """The first iteration's inputs with the observation-derived images changed as ``variant``
    says."""

    def swapped(images: torch.Tensor) -> torch.Tensor:
        return images.roll(-1, dims=0)

    if variant == "as observed":
        return inputs
    if variant == "difference zeroed":
        return StepInputs(
            inputs.observed,
            inputs.predicted,
            torch.zeros_like(inputs.difference),
            inputs.condition,
            inputs.view_mask,
        )
    if variant == "difference swapped":
        return StepInputs(
            inputs.observed,
            inputs.predicted,
            swapped(inputs.difference),
            inputs.condition,
            inputs.view_mask,
        )
    if variant == "observation swapped":
        return StepInputs(
            swapped(inputs.observed),
            inputs.predicted,
            swapped(inputs.difference),
            inputs.condition,
            inputs.view_mask,
        )
    raise ValueError(f"unknown variant {variant!r}; one of {VARIANTS}")


def first_steps(
    module: TransPoserModule, batch: dict, start: str
) -> tuple[Estimate, dict[str, Estimate]]:
    """``(initial, {variant: the estimate after the network's first step on that variant's
    inputs})``."""
    views = module.views(batch)
    initial = initial_estimates(module, batch, start)
    active = active_views(views, 0, module.schedule.views_every)
    inputs = prepare_step(
        module.deepddf, initial, views, active, module.crop_size, module.config.use_nocs
    )
    stepped = {}
    for variant in VARIANTS:
        changed = variant_inputs(inputs, variant)
        output = module.net(
            changed.observed,
            changed.predicted,
            changed.difference,
            changed.condition,
            active,
            initial,
        )
        stepped[variant] = apply_update(initial, output.update)
    return initial, stepped


def measure(
    module: TransPoserModule, batches: list[dict], start: str
) -> dict[str, dict[str, float]]:
    """Per variant the medians of the module docstring, in degrees."""
    errors = {variant: [] for variant in VARIANTS}
    turns = {variant: [] for variant in VARIANTS}
    apart = {variant: [] for variant in VARIANTS}
    with torch.inference_mode():
        for batch in batches:
            initial, stepped = first_steps(module, batch, start)
            labels = batch_symmetry_labels(batch)
            reference = stepped["as observed"].rotation()
            for variant, estimate in stepped.items():
                rotation = estimate.rotation()
                errors[variant].append(
                    rotation_error(
                        rotation, batch["rotation"], labels, degrees=True, reduction="none"
                    )
                )
                turns[variant].append(geodesic_angle(rotation, initial.rotation()).rad2deg())
                apart[variant].append(geodesic_angle(rotation, reference).rad2deg())
    return {
        variant: {
            "R_after_deg": float(torch.cat(errors[variant]).double().quantile(0.5)),
            "step_deg": float(torch.cat(turns[variant]).double().quantile(0.5)),
            "apart_from_observed_step_deg": float(torch.cat(apart[variant]).double().quantile(0.5)),
        }
        for variant in VARIANTS
    }


def table(rows: dict[str, dict[str, float]], start: str) -> str:
    return markdown_table(
        [
            f"inputs (start {start})",
            "median R after the step (°)",
            "median step (°)",
            "median distance to the as-observed step's rotation (°)",
        ],
        [
            [
                variant,
                f"{row['R_after_deg']:.1f}",
                f"{row['step_deg']:.1f}",
                f"{row['apart_from_observed_step_deg']:.1f}",
            ]
            for variant, row in rows.items()
        ],
    )


def main(argv: list[str] | None = None) -> dict:
    arguments = sys.argv[1:] if argv is None else argv
    args = parse_arguments(arguments)
    module, _, batches = load_module_and_test_batches(args)
    rows = measure(module, batches, args.start)
    result = {
        "command": "python -m benchmarks.update_sensitivity " + shlex.join(arguments),
        "checkpoint": str(args.checkpoint),
        "start": args.start,
        "trajectories": sum(len(b["depth"]) for b in batches),
        "variants": rows,
    }
    print(table(rows, args.start), end="")
    if args.json is not None:
        import json

        write_text_atomic(args.json, json.dumps(result, indent=2) + "\n")
    return result


def parse_arguments(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.update_sensitivity", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--config", type=Path, default=cli.TRANSPOSER_DEMO_CONFIG)
    parser.add_argument("--start", default="30", help="an angle in degrees (0 … 180) or 'haar'")
    parser.add_argument("--trajectories", type=int, default=32)
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument(
        "--test-instances",
        choices=("test", "val", "train"),
        default="test",
        help="unseen test chairs, or known ones",
    )
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    if args.start not in NAMED_STARTS:
        try:
            if not 0.0 <= float(args.start) <= 180.0:
                parser.error(f"--start: {args.start}° lies outside [0, 180]")
        except ValueError:
            parser.error(
                f"--start: {args.start!r} is neither an angle in degrees nor one of {NAMED_STARTS}"
            )
    if args.batch_size < 2 or args.trajectories < 2:
        parser.error(
            "--batch-size and --trajectories must be at least 2 (a trajectory is swapped with the "
            "next)"
        )
    if not args.checkpoint.is_file():
        parser.error(f"--checkpoint: no file {args.checkpoint}")
    return args


if __name__ == "__main__":
    main()
