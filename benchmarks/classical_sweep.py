"""A small sweep of a classical optimiser's settings, on known chairs, so that the comparisons run
it at its best.

    python -m benchmarks.classical_sweep [--config configs/classical_lm_tiny.yaml] [--checkpoint C]
        [--trajectories 8] [--iterations 24] [--threads 1] [--json out.json]
        [--vary steps_per_iteration=1,2,4 pixels_per_view=128,256,512 damping=0.1,1,10 ...]

The settings are chosen on the validation chairs (``--test-instances val`` of
:mod:`benchmarks.convergence_basin`: known shapes, their test-style trajectories), never on the test
chairs the comparisons report. Starting from ``--config``'s ``model.init_args.settings``, each
``--vary NAME=V1,V2,...`` changes one setting at a time (a coordinate sweep around the config, not a
full grid: 1 + Σ (values − 1) runs). Every run starts from the TransPoser checkpoint's fixed initial
estimates (``--checkpoint``, default the shipped one: its data settings and its test start, as
``benchmarks.time_to_accuracy`` uses them) and runs ``--iterations`` iterations through that
checkpoint's frozen DeepDDF, a view added every ``views_every`` iterations.

Per run, after the last iteration: the median rotation error (degrees, symmetry-aware), the
fractions within 15°, the median translation error (cm) and the fraction within 5 cm, the fraction
within both (the success a robot needs,
:data:`lightning_modules.error_distributions.SCORED_SUCCESS`) and this process's CPU seconds per
trajectory. Runs are ranked by that joint success, then by the median rotation error; the best is
printed with the command line that sets it.
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from dataclasses import asdict, fields, replace
from pathlib import Path

import torch
import yaml

import cli
import shapes.rendering  # noqa: F401  (selects the EGL platform before anything imports PyOpenGL)
from benchmarks.time_to_accuracy import load_test_batches
from benchmarks.timing import machine_description
from estimation.classical import ClassicalSettings, optimise_shape_and_pose
from lightning_modules.error_distributions import SCORED_SUCCESS, SUCCESS_THRESHOLDS
from lightning_modules.transposer_evaluation import batch_symmetry_labels
from lightning_modules.transposer_module import TransPoserModule
from metrics.functional.rotation import rotation_error
from metrics.functional.translation import translation_error
from reports.files import write_text_atomic
from reports.tables import markdown_table

DEFAULT_VARY = (
    "steps_per_iteration=1,2,4",
    "pixels_per_view=128,256,512",
    "damping=0.1,1,10",
    "damping_floor=0,0.1,1",
    "residual_floor=0.003,0.01,0.03",
)
"""Levenberg–Marquardt's settings around ``configs/classical_lm_tiny.yaml``."""
ROTATION_SUCCESS, TRANSLATION_SUCCESS = SCORED_SUCCESS
"""The joint success's parts (R within 15°, t within 5 cm: their thresholds from
``SUCCESS_THRESHOLDS``)."""


def parse_variations(items: list[str]) -> dict[str, list]:
    """``{"damping": [0.1, 1.0, 10.0], ...}`` from ``NAME=V1,V2,...`` items, each value converted to
    the type of :class:`ClassicalSettings`' field (``none`` for a None ``pixels_per_view``).

    >>> parse_variations(["steps_per_iteration=1,2", "pixels_per_view=64,none"])
    {'steps_per_iteration': [1, 2], 'pixels_per_view': [64, None]}
    """
    types = {field.name: field.type for field in fields(ClassicalSettings)}
    variations = {}
    for item in items:
        name, _, values = item.partition("=")
        if name not in types or name == "method" or not values:
            raise ValueError(
                f"--vary {item!r}: expected NAME=V1,V2,... with NAME one of "
                f"{sorted(set(types) - {'method'})}"
            )
        convert = float if types[name] == "float" else int
        variations[name] = [
            None if value.lower() == "none" else convert(value) for value in values.split(",")
        ]
    return variations


def sweep_settings(
    base: ClassicalSettings, variations: dict[str, list]
) -> list[tuple[str, ClassicalSettings]]:
    """``[(label, settings)]``: ``base`` first (label ``"config"``), then each variation's other
    values alone."""
    runs = [("config", base)]
    for name, values in variations.items():
        runs += [
            (f"{name}={value}", replace(base, **{name: value}))
            for value in values
            if value != getattr(base, name)
        ]
    return runs


def measure(
    settings: ClassicalSettings, module: TransPoserModule, batches: list[dict], iterations: int
) -> dict:
    """The final errors of ``settings`` on ``batches`` from the module's fixed initial estimates
    (module docstring)."""
    rotations, distances, seconds = [], [], 0.0
    for batch in batches:
        views, initial = module.views(batch), module.initial_estimate(batch, fixed=True)
        started = time.process_time()
        last = optimise_shape_and_pose(
            module.deepddf, views, initial, iterations, module.schedule.views_every, settings
        ).estimates[-1]
        seconds += time.process_time() - started
        rotations.append(
            rotation_error(
                last.rotation(),
                batch["rotation"],
                batch_symmetry_labels(batch),
                degrees=True,
                reduction="none",
            )
        )
        distances.append(translation_error(last.p, batch["translation"], "euclidean", "none"))
    rotation, distance = torch.cat(rotations).double(), torch.cat(distances).double()
    # the thresholds in their own units (radians, metres), as ErrorDistributions compares them
    within = {
        "R": torch.deg2rad(rotation) <= SUCCESS_THRESHOLDS[ROTATION_SUCCESS][1],
        "t": distance <= SUCCESS_THRESHOLDS[TRANSLATION_SUCCESS][1],
    }
    return {
        "R_median_deg": float(rotation.quantile(0.5)),
        ROTATION_SUCCESS: float(within["R"].double().mean()),
        "t_median_cm": 100 * float(distance.quantile(0.5)),
        TRANSLATION_SUCCESS: float(within["t"].double().mean()),
        "success": float((within["R"] & within["t"]).double().mean()),
        "cpu_seconds_per_trajectory": seconds / len(rotation),
    }


def ranked(rows: dict[str, dict]) -> list[str]:
    """The labels, best first: highest joint success, then lowest median rotation error."""
    return sorted(rows, key=lambda label: (-rows[label]["success"], rows[label]["R_median_deg"]))


def table(rows: dict[str, dict]) -> str:
    return markdown_table(
        [
            "settings",
            "median R (°)",
            "R ≤ 15°",
            "median t (cm)",
            "t ≤ 5 cm",
            "both",
            "CPU s per trajectory",
        ],
        [
            [
                label,
                f"{rows[label]['R_median_deg']:.1f}",
                f"{rows[label]['R_within_15deg']:.0%}",
                f"{rows[label]['t_median_cm']:.1f}",
                f"{rows[label]['t_within_5cm']:.0%}",
                f"{rows[label]['success']:.0%}",
                f"{rows[label]['cpu_seconds_per_trajectory']:.2f}",
            ]
            for label in ranked(rows)
        ],
    )


def main(argv: list[str] | None = None) -> dict:
    """Run the sweep, print the table and the best settings, write ``--json``; returns the JSON's
    content."""
    arguments = sys.argv[1:] if argv is None else argv
    args = parse_arguments(arguments)
    torch.set_num_threads(args.threads)
    base = ClassicalSettings(
        **yaml.safe_load(args.config.read_text())["model"]["init_args"]["settings"]
    )
    module = TransPoserModule.load_from_checkpoint(args.checkpoint, map_location="cpu").eval()
    _, batches = load_test_batches(
        cli.TRANSPOSER_DEMO_CONFIG,
        args.checkpoint,
        args.trajectories,
        None,
        torch.device("cpu"),
        "val",
    )
    rows, settings = {}, {}
    for label, run in sweep_settings(base, args.vary):
        rows[label], settings[label] = measure(run, module, batches, args.iterations), asdict(run)
        print(
            f"{label}: median R {rows[label]['R_median_deg']:.1f}°, both within "
            f"{rows[label]['success']:.0%}",
            flush=True,
        )
    best = ranked(rows)[0]
    changed = {
        name: value for name, value in settings[best].items() if value != getattr(base, name)
    }
    print(table(rows), end="")
    print(
        f"best: {best} ("
        + (
            " ".join(f"--model.init_args.settings.{k}={v}" for k, v in changed.items())
            or "the config as it is"
        )
        + ")"
    )
    result = {
        "command": "python -m benchmarks.classical_sweep " + shlex.join(arguments),
        "machine": machine_description(),
        "config": str(args.config),
        "checkpoint": str(args.checkpoint),
        "trajectories": sum(len(batch["depth"]) for batch in batches),
        "iterations": args.iterations,
        "runs": rows,
        "settings": settings,
        "best": best,
        "best_changes": changed,
        "units": "R in degrees, t in cm, success: fractions of trajectories (within 15 deg and 5 "
        "cm)",
    }
    if args.json is not None:
        import json

        write_text_atomic(args.json, json.dumps(result, indent=2) + "\n")
    return result


def parse_arguments(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.classical_sweep", description=__doc__.splitlines()[0]
    )
    parser.add_argument(
        "--config",
        type=Path,
        default=cli.CONFIG_DIR / "classical_lm_tiny.yaml",
        help="a classical config: the settings swept around",
    )
    parser.add_argument(
        "--checkpoint",
        type=Path,
        default=Path("weights/tiny") / cli.SHIPPED_WEIGHTS["transposer"],
        help="the TransPoser checkpoint whose DeepDDF, data and initial estimates are used",
    )
    parser.add_argument(
        "--trajectories", type=int, default=8, help="the first N validation-chair trajectories"
    )
    parser.add_argument("--iterations", type=int, default=24)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument(
        "--vary", nargs="+", default=list(DEFAULT_VARY), help="NAME=V1,V2,... (module docstring)"
    )
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    for name in ("trajectories", "iterations", "threads"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be at least 1")
    for name in ("config", "checkpoint"):
        if not getattr(args, name).is_file():
            parser.error(f"--{name}: no file {getattr(args, name)}")
    try:
        args.vary = parse_variations(args.vary)
    except ValueError as error:
        parser.error(str(error))
    return args


if __name__ == "__main__":
    main()
