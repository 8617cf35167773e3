"""Multi-start against one start: accuracy, the score's calibration and the cost, side by side in
one run.

    python -m benchmarks.multi_start --checkpoint C [--config configs/transposer_tiny.yaml]
        [--init-rotations haar yaw] [--starts 1 4 8 16] [--schedules 2:2 end] [--trajectories N]
        [--batch-size B] [--threads 1] [--json out.json] [--plot out.png]

For each initial rotation mode (``haar``: anywhere on SO(3); ``yaw``: upright, the yaw unknown;
``yaw_kept_up``: the same starts, each hypothesis keeping its start's up axis through the
iterations, ``MultiStart.keep_up``), each count H
of starts and each schedule (``k:m``: every start runs k iterations, the m best-scored per
trajectory go on; ``end``: every start runs to the end, one pick there;
:class:`estimation.multi_start.MultiStart`), the checkpoint runs on the same unseen test
trajectories as ``benchmarks.convergence_basin`` (the test's fixed starts: H = 1 is the test's own
start, the others add H − 1 starts spread about it). Reported per row: the final median rotation
error (°, symmetry-aware) and the fractions within 15° and 30°, the median translation error (cm),
the score's AUROC for "R within 15° and t within 5 cm"
(:mod:`metrics.functional.score_calibration`), and the CPU seconds per estimate (one thread; this
process's CPU time, robust to other load) with their ratio to H = 1 of the same mode, measured in
this run. ``--json`` writes every row (with the score's reliability table); ``--plot`` draws the
median error and the 15° success rate against H.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from dataclasses import replace
from pathlib import Path

import torch

import shapes.rendering  # noqa: F401  (selects the EGL platform before anything imports PyOpenGL)
from benchmarks.convergence_basin import (
    add_test_set_arguments,
    check_test_set_arguments,
    load_module_and_test_batches,
)
from benchmarks.timing import machine_description
from estimation.multi_start import MultiStart
from lightning_modules.error_distributions import ErrorDistributions, rotation_degrees
from lightning_modules.transposer_evaluation import batch_symmetry_labels
from lightning_modules.transposer_module import TransPoserModule
from reports.files import write_text_atomic, written_figure
from reports.tables import markdown_table

KEPT_UP = "_kept_up"
"""The suffix of an ``--init-rotations`` mode whose hypotheses keep their start's up axis."""


def parse_schedule(text: str) -> tuple[int | None, int]:
    """``"k:m"`` → (k, m); ``"end"`` → (None, 1)."""
    if text == "end":
        return None, 1
    first, _, kept = text.partition(":")
    return int(first), int(kept)


def measure(
    module: TransPoserModule, batches: list[dict], mode: str, starts: int, schedule: str
) -> dict:
    """One row (module docstring): ``module`` runs ``starts`` starts drawn by ``mode`` under
    ``schedule``."""
    scored_after, kept = parse_schedule(schedule)
    module.initialisation = replace(module.initialisation, rotation=mode.removesuffix(KEPT_UP))
    module.multi_start = MultiStart(starts, scored_after, kept, keep_up=mode.endswith(KEPT_UP))
    distributions = ErrorDistributions(module.schedule.iterations + 1)
    seconds = 0.0
    with torch.inference_mode():
        for batch in batches:
            views = module.views(batch)
            started = time.process_time()
            scored = module.scored_run(batch, views)
            seconds += time.process_time() - started
            distributions.update(
                scored.result.estimates, batch, batch_symmetry_labels(batch), score=scored.score
            )
    count = sum(len(batch["depth"]) for batch in batches)
    summary = distributions.summary()
    rotation = [rotation_degrees(r) for r in summary["median_per_iteration"]["R"]]
    translation = summary["median_per_iteration"]["T"]
    success = summary["success_per_iteration"]
    return {
        "init_rotation": mode,
        "starts": starts,
        "schedule": schedule,
        "R_median_deg": rotation[-1],
        "R_within_15deg": success["R_within_15deg"][-1],
        "R_within_30deg": success["R_within_30deg"][-1],
        "t_within_5cm": success["t_within_5cm"][-1],
        "T_median": translation[-1],
        "score_auroc": summary["score_auroc"],
        "score_auroc_coarse": summary["score_auroc_coarse"],
        "score_calibration": summary["score_calibration"],
        "cpu_seconds_per_estimate": seconds / count,
    }


def table(rows: list[dict]) -> str:
    """The rows as a markdown table, with each row's cost against H = 1 of its mode."""
    single = {
        row["init_rotation"]: row["cpu_seconds_per_estimate"] for row in rows if row["starts"] == 1
    }
    cells = []
    for row in rows:
        base = single.get(row["init_rotation"])
        cells.append(
            [
                row["init_rotation"],
                row["starts"],
                row["schedule"],
                f"{row['R_median_deg']:.1f}",
                f"{row['R_within_15deg']:.0%}",
                f"{row['R_within_30deg']:.0%}",
                f"{row['t_within_5cm']:.0%}",
                f"{row['score_auroc']:.2f}",
                f"{row['score_auroc_coarse']:.2f}",
                f"{row['cpu_seconds_per_estimate']:.2f}",
                f"{row['cpu_seconds_per_estimate'] / base:.1f}×" if base else "—",
            ]
        )
    return markdown_table(
        [
            "start",
            "H",
            "schedule",
            "median R (°)",
            "R ≤ 15°",
            "R ≤ 30°",
            "t ≤ 5 cm",
            "score AUROC",
            "AUROC (R ≤ 30°)",
            "CPU s per estimate",
            "× one start",
        ],
        cells,
    )


def plot(rows: list[dict], path: Path, title: str) -> Path:
    """Median final rotation error and the 15° success rate against H, one line per mode and
    schedule."""
    with written_figure(path, dpi=110, figsize=(10, 4)) as figure:
        left, right = figure.subplots(1, 2)
        groups = sorted({(row["init_rotation"], row["schedule"]) for row in rows})
        for mode, schedule in groups:
            chosen = [
                row
                for row in rows
                if row["init_rotation"] == mode
                and (row["schedule"] == schedule or row["starts"] == 1)
            ]
            chosen.sort(key=lambda row: row["starts"])
            label = f"{mode}, {schedule}"
            left.plot(
                [r["starts"] for r in chosen],
                [r["R_median_deg"] for r in chosen],
                "o-",
                label=label,
            )
            right.plot(
                [r["starts"] for r in chosen],
                [r["R_within_15deg"] for r in chosen],
                "o-",
                label=label,
            )
        ticks = [1, 2, 4, 8, 16, 24]
        left.set(
            xlabel="starts H", ylabel="median final rotation error (°)", xscale="log", xticks=ticks
        )
        right.set(
            xlabel="starts H", ylabel="fraction within 15°", ylim=(0, 1), xscale="log", xticks=ticks
        )
        for axis in (left, right):
            axis.set_xticklabels([str(t) for t in axis.get_xticks()])
            axis.grid(alpha=0.3)
            axis.legend(fontsize=8)
        figure.suptitle(title, fontsize=10)
        figure.tight_layout()
    return path


def main(argv: list[str] | None = None) -> dict:
    """Measure every row, print the table, write ``--json`` and ``--plot``; returns the JSON's
    content."""
    arguments = sys.argv[1:] if argv is None else argv
    args = parse_arguments(arguments)
    module, _, batches = load_module_and_test_batches(args)
    rows = []
    for mode in args.init_rotations:
        for starts in args.starts:
            for schedule in ["end"] if starts == 1 else args.schedules:
                rows.append(measure(module, batches, mode, starts, schedule))
                row = rows[-1]
                print(
                    f"{mode} H={starts} {schedule}: median R {row['R_median_deg']:.1f}°, within "
                    f"15° {row['R_within_15deg']:.0%}, AUROC {row['score_auroc']:.2f}, "
                    f"{row['cpu_seconds_per_estimate']:.2f} CPU s per estimate",
                    flush=True,
                )
    count = sum(len(batch["depth"]) for batch in batches)
    result = {
        "command": "python -m benchmarks.multi_start " + shlex.join(arguments),
        "machine": machine_description(),
        "checkpoint": str(args.checkpoint),
        "trajectories": count,
        "iterations": module.schedule.iterations,
        "rows": rows,
        "units": "R in degrees (symmetry-aware), T: median translation MSE x1e-2, success rates "
        "and the "
        "score's AUROC over trajectories, CPU seconds per estimate with one thread",
    }
    print(table(rows), end="")
    if args.json is not None:
        write_text_atomic(args.json, json.dumps(result, indent=2) + "\n")
    if args.plot is not None:
        plot(rows, args.plot, f"{args.checkpoint.name}: {count} unseen test trajectories")
    return result


def parse_arguments(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.multi_start", description=__doc__.splitlines()[0]
    )
    add_test_set_arguments(parser)
    parser.add_argument(
        "--init-rotations",
        nargs="+",
        default=["haar", "yaw"],
        choices=["haar", "yaw", "axis_angle", "yaw" + KEPT_UP],
    )
    parser.add_argument("--starts", nargs="+", type=int, default=[1, 4, 8, 16])
    parser.add_argument(
        "--schedules",
        nargs="+",
        default=["2:2", "end"],
        help="k:m (prune after k iterations to the m best) or end",
    )
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--plot", type=Path, default=None)
    args = parser.parse_args(argv)
    for schedule in args.schedules:
        try:
            MultiStart(2, *parse_schedule(schedule))
        except ValueError as error:
            parser.error(f"--schedules: {schedule!r}: {error}")
    if min(args.starts) < 1:
        parser.error("--starts must be at least 1")
    check_test_set_arguments(parser, args)
    return args


if __name__ == "__main__":
    main()
