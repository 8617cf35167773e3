"""Learning curves of TransPoser runs from their validation histories: where does more compute stop
helping?

    python -m benchmarks.learning_curves --runs R1 [R2 ...] [--names A B ...] --plot curves.png
    [--json out.json]

Each run folder's ``summary/val_history.jsonl`` (one record per validation of ``fit``) gives,
against the optimiser steps taken so far: the median rotation error after the last iteration
(degrees), the fraction of validation trajectories within 15° and 30°, and the validation loss. The
validation trajectories start as the run's ``init_rotation`` says (the recipe: within 90° of the
truth), so the curves show how a run learns from its own kind of start;
``benchmarks.convergence_basin`` tests a checkpoint from every start.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from lightning_modules.error_distributions import rotation_degrees
from reports.files import write_text_atomic, written_figure

CURVES = {
    "R_median_deg": "median R after the last iteration (°)",
    "R_within_15deg": "fraction within 15°",
    "R_within_30deg": "fraction within 30°",
    "loss": "validation loss",
}


def read_curves(run: Path) -> dict[str, list[float]]:
    """``{"step", "epoch", *CURVES}`` per validation record of ``run/summary/val_history.jsonl``, in
    file order; records written before the distributions existed are left out.

    Raises:
        FileNotFoundError: naming the missing history.
    """
    path = Path(run) / "summary" / "val_history.jsonl"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no validation history (has the run validated yet?)")
    curves: dict[str, list[float]] = {"step": [], "epoch": [], **{name: [] for name in CURVES}}
    for line in path.read_text().splitlines():
        record = json.loads(line)
        if "success_per_iteration" not in record:
            continue
        curves["step"].append(record["step"])
        curves["epoch"].append(record["epoch"])
        curves["R_median_deg"].append(rotation_degrees(record["median_per_iteration"]["R"][-1]))
        for name in ("R_within_15deg", "R_within_30deg"):
            curves[name].append(record["success_per_iteration"][name][-1])
        curves["loss"].append(record["loss"])
    return curves


def plot(curves: dict[str, dict[str, list[float]]], path: Path) -> Path:
    """One panel per quantity of :data:`CURVES` against the optimiser steps, one line per run."""
    with written_figure(path, dpi=110, figsize=(4 * len(CURVES), 3.6)) as figure:
        axes = figure.subplots(1, len(CURVES))
        for axis, (name, label) in zip(axes, CURVES.items(), strict=True):
            for run, values in curves.items():
                axis.plot(values["step"], values[name], "o-", markersize=3, label=run)
            axis.set(xlabel="optimiser steps", ylabel=label)
            axis.grid(alpha=0.3)
        axes[0].legend(fontsize=8)
        figure.tight_layout()
    return path


def main(argv: list[str] | None = None) -> dict:
    args = parse_arguments(sys.argv[1:] if argv is None else argv)
    names = args.names or [run.name for run in args.runs]
    curves = {name: read_curves(run) for name, run in zip(names, args.runs, strict=True)}
    for name, values in curves.items():
        if values["step"]:
            print(
                f"{name}: {len(values['step'])} validations, last at step {values['step'][-1]}: "
                f"median R {values['R_median_deg'][-1]:.1f}°, within 15° "
                f"{values['R_within_15deg'][-1]:.0%}"
            )
    plot(curves, args.plot)
    if args.json is not None:
        write_text_atomic(args.json, json.dumps(curves, indent=1) + "\n")
    return curves


def parse_arguments(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.learning_curves", description=__doc__.splitlines()[0]
    )
    parser.add_argument(
        "--runs", type=Path, nargs="+", required=True, help="run folders (trainer.default_root_dir)"
    )
    parser.add_argument(
        "--names", nargs="+", default=None, help="one label per run (default: the folder names)"
    )
    parser.add_argument("--plot", type=Path, required=True)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    if args.names is not None and len(args.names) != len(args.runs):
        parser.error(f"--names: {len(args.names)} names for {len(args.runs)} runs")
    return args


if __name__ == "__main__":
    main()
