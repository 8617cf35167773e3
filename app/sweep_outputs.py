"""What ``python cli.py ablation_sweep`` writes besides the runs: the SLURM job array and the
ablation table (mean ± std over the seeds, per iteration)."""

from __future__ import annotations

import json
import shlex
from pathlib import Path

import yaml

from lightning_modules.error_distributions import rotation_degrees
from reports.figures import METRICS
from reports.tables import markdown_table

KNOWN_SHAPES = "known_shapes"
"""The sub-folder of a sweep run where its known-shape test (the validation chairs) writes its
reports."""


def write_slurm_array(
    cli_path: Path,
    config: Path,
    out: Path,
    runs: list[tuple[str, int, Path]],
    epochs: int | None,
    overrides: tuple[str, ...],
    overwrite: bool,
    resume: bool = False,
    known_shapes: bool = False,
) -> Path:
    """``out/sweep.sbatch``: a job array whose task i runs ``python <cli_path> ablation_sweep`` for
    the i-th (variant, seed), with the sweep's ``overwrite``, ``resume`` and ``known_shapes``."""
    tasks = []
    for variant, seed, _ in runs:
        arguments = [
            "python",
            str(cli_path),
            "ablation_sweep",
            f"--config={config}",
            f"--out={out}",
            f"--variants=[{variant}]",
            f"--seeds=[{seed}]",
            *([f"--epochs={epochs}"] if epochs is not None else []),
            *(
                [f"--overrides=[{', '.join(json.dumps(o) for o in overrides)}]"]
                if overrides
                else []
            ),
            f"--overwrite={str(overwrite).lower()}",
            f"--resume={str(resume).lower()}",
            f"--known_shapes={str(known_shapes).lower()}",
        ]
        tasks.append(" ".join(shlex.quote(a) for a in arguments))
    script = "\n".join(
        [
            "#!/bin/bash",
            f"#SBATCH --job-name={out.name}",
            f"#SBATCH --array=0-{len(tasks) - 1}",
            f"#SBATCH --output={out.resolve()}/slurm-%A_%a.out",
            "# one (variant, seed) per task; add your cluster's --partition/--gres/--time lines "
            "here.",
            f"# when all tasks have finished: python cli.py ablation_sweep --config={config} "
            f"--out={out} --known_shapes={str(known_shapes).lower()} --launcher=collect (with the "
            "same --variants/--seeds)",
            "set -euo pipefail",
            f"cd {shlex.quote(str(cli_path.parent))}",
            "TASKS=(",
            *[f"  {shlex.quote(task)}" for task in tasks],
            ")",
            'eval "${TASKS[$SLURM_ARRAY_TASK_ID]}"',
            "",
        ]
    )
    out.mkdir(parents=True, exist_ok=True)
    path = out / "sweep.sbatch"
    path.write_text(script)
    print(f"wrote {path}: sbatch {path}  ({len(tasks)} tasks)")
    return path


def shown_path(path: Path) -> str:
    """``path`` relative to the working directory when it lies inside it (as a user would type it),
    else as is."""
    resolved = Path(path).resolve()
    return (
        str(resolved.relative_to(Path.cwd())) if resolved.is_relative_to(Path.cwd()) else str(path)
    )


def tested_checkpoint(run: Path) -> str:
    """The ``ckpt_path`` the run's test used (from ``config_test.yaml``), or ``-``."""
    path = run / "config_test.yaml"
    return (
        str((yaml.safe_load(path.read_text()) or {}).get("ckpt_path") or "-")
        if path.is_file()
        else "-"
    )


def mean_std(values: list[float], factor: float = 1.0, digits: int = 2) -> str:
    """``mean ± sample std`` of ``values`` × ``factor`` with ``digits`` decimals (the mean alone for
    one value)."""
    values = [v * factor for v in values]
    mean = sum(values) / len(values)
    if len(values) == 1:
        return f"{mean:.{digits}f}"
    std = (sum((v - mean) ** 2 for v in values) / (len(values) - 1)) ** 0.5
    return f"{mean:.{digits}f} ± {std:.{digits}f}"


def read_reports(runs: list[tuple[str, int, Path]], folder: str = "") -> dict[str, list[dict]]:
    """``{variant: [test_errors.json of each seed]}`` from ``<run>/<folder>/summary/`` (a missing
    one is an error naming it)."""
    reports: dict[str, list[dict]] = {}
    for variant, seed, run in runs:
        path = run / folder / "summary" / "test_errors.json"
        if not path.is_file():
            raise FileNotFoundError(
                f"{path}: the run {variant} seed {seed} has not finished (no test report)"
            )
        reports.setdefault(variant, []).append(json.loads(path.read_text()))
    return reports


def by_iteration(series: list[list[float]]) -> list[list[float]]:
    """Per-seed curves ``[[value per iteration] of each seed]`` → ``[[value of each seed] per
    iteration]``."""
    return [list(values) for values in zip(*series, strict=True)]


def seed_curves(reports: list[dict]) -> dict[str, list[list[float]]]:
    """``{metric: [[value of each seed] per iteration]}`` (iteration 0 = the initial estimate)."""
    return {m: by_iteration([r["per_iteration"][m] for r in reports]) for m in METRICS}


def per_iteration_lines(
    title: str, curves: dict[str, list[list[float]]], names: dict[str, str], digits: int = 2
) -> list[str]:
    """A markdown table of ``curves`` (``{variant: [[value of each seed] per iteration]}``): mean ±
    std per iteration (``digits`` decimals), one row per variant, after a ``title`` line."""
    steps = len(next(iter(curves.values())))
    return [
        "",
        title,
        "",
        *markdown_table(
            ["Model", *(str(t) for t in range(steps))],
            [
                [names[variant], *(mean_std(values, digits=digits) for values in curve)]
                for variant, curve in curves.items()
            ],
        ).splitlines(),
    ]


def distribution_lines(
    reports: dict[str, list[dict]], names: dict[str, str]
) -> tuple[list[str], dict]:
    """After the last iteration, per variant (mean ± std over the seeds): the median rotation error
    in degrees and the success rates of ``test_errors.json`` (reports written before they existed
    are left out)."""
    rates = ("R_within_5deg", "R_within_15deg", "R_within_30deg", "t_within_5cm")
    lines = [
        "",
        "After the last iteration: median R (degrees) and the fractions of trajectories within "
        "5°, 15°, 30° and 5 cm (mean ± std over the seeds):",
        "",
    ]
    rows, numbers = [], {}
    for variant, runs in reports.items():
        if not all("success_per_iteration" in r for r in runs):
            continue
        median = [rotation_degrees(r["median_per_iteration"]["R"][-1]) for r in runs]
        numbers[variant] = {
            "R_median_deg": median,
            **{rate: [r["success_per_iteration"][rate][-1] for r in runs] for rate in rates},
        }
        rows.append(
            [
                names[variant],
                mean_std(median, digits=1),
                *(f"{mean_std(numbers[variant][rate], 100, 0)} %" for rate in rates),
                len(runs),
            ]
        )
    header = ["Model", "median R (°)", "R ≤ 5°", "R ≤ 15°", "R ≤ 30°", "t ≤ 5 cm", "seeds"]
    lines += markdown_table(header, rows).splitlines()
    return (lines if numbers else []), numbers


def known_shape_lines(
    reports: dict[str, list[dict]], names: dict[str, str]
) -> tuple[list[str], dict]:
    """The known-shape part of the table: per variant S initial → last against the true latents' S
    (the floor), the gap closed ``(S₀ − S_T) / (S₀ − S_true)`` and the latent MSE initial → last
    (mean ± std over the seeds), then the latent MSE per iteration."""
    lines = [
        "",
        "Known shapes (the validation chairs: DeepDDF training shapes, unseen by TransPoser; "
        "S_true = S of the true latents, the floor DeepDDF sets; gap closed = (S_0 - S_T) / (S_0 "
        "- S_true)):",
        "",
    ]
    rows, numbers = [], {}
    for variant, runs in reports.items():
        curves = seed_curves(runs)
        floor = [r["S_true_latent"] for r in runs]
        gap = [
            (first - last) / (first - f)
            for first, last, f in zip(curves["S"][0], curves["S"][-1], floor, strict=True)
        ]
        latent = by_iteration([r["latent_mse_per_iteration"] for r in runs])
        numbers[variant] = {
            "last": {m: curves[m][-1] for m in METRICS},
            "S_true_latent": floor,
            "gap_closed": gap,
            "latent_mse_per_iteration": latent,
        }
        rows.append(
            [
                names[variant],
                mean_std(curves["T"][-1]),
                mean_std(curves["R"][-1]),
                f"{mean_std(curves['S'][0])} → {mean_std(curves['S'][-1])}",
                mean_std(floor),
                f"{mean_std(gap, 100)} %",
                f"{mean_std(latent[0], digits=4)} → {mean_std(latent[-1], digits=4)}",
                len(runs),
            ]
        )
    header = ["Model", "T", "R", "S_0 → S_T", "S_true", "gap closed", "latent MSE 0 → T", "seeds"]
    lines += markdown_table(header, rows).splitlines()
    lines += per_iteration_lines(
        "Known shapes: latent MSE per iteration (raw units; mean ± std over the seeds):",
        {v: n["latent_mse_per_iteration"] for v, n in numbers.items()},
        names,
        digits=4,
    )
    return lines, numbers


def write_ablation_table(
    config: Path,
    out: Path,
    variants: tuple[str, ...],
    runs: list[tuple[str, int, Path]],
    names: dict[str, str],
    known_shapes: bool = False,
) -> Path:
    """The sweep's table (``out/ablation_table.md`` and ``.json``) from the runs'
    ``summary/test_errors.json`` (a missing one is an error naming it) and, with ``known_shapes``,
    ``known_shapes/summary/test_errors.json``; ``names``: each variant's table name."""
    reports = read_reports(runs)
    details: dict[str, list[str]] = {variant: [] for variant in variants}
    for variant, seed, run in runs:
        wandb_runs = [
            p.name.rsplit("-", 1)[-1] for p in sorted((run / "wandb").glob("offline-run-*"))
        ]
        details[variant].append(
            f"seed {seed}: {Path(tested_checkpoint(run)).name} {' / '.join(wandb_runs[-2:]) or '-'}"
        )
    category = next(iter(reports.values()))[0]["category"] if runs else "?"
    header = ["Model", *(f"{category} {m}" for m in METRICS), "seeds", "configs"]
    header += ["checkpoint, wandb runs (fit / test)"]
    rows, summary = [], {}
    for variant in reports:
        curves = seed_curves(reports[variant])
        summary[variant] = {"last": {m: curves[m][-1] for m in METRICS}, "per_iteration": curves}
        configs = [shown_path(config)] + (
            [] if variant == "transposer" else [f"configs/ablations/{variant}.yaml"]
        )
        rows.append(
            [
                names[variant],
                *(mean_std(curves[m][-1]) for m in METRICS),
                len(reports[variant]),
                " + ".join(configs),
                "; ".join(details[variant]),
            ]
        )
    if runs:
        first = reports[variants[0]][0]["per_iteration"]
        initial = [f"{first[m][0]:.2f}" for m in METRICS]
        rows.append(["(initial estimate)", *initial, "", "", ""])
    lines = markdown_table(header, rows).splitlines()
    if runs:
        for metric in METRICS:
            lines += per_iteration_lines(
                f"{metric} per iteration (0 = the initial estimate; mean ± std over the seeds):",
                {v: summary[v]["per_iteration"][metric] for v in summary},
                names,
            )
    distributions, summary["distributions"] = distribution_lines(reports, names)
    lines += distributions
    if known_shapes and runs:
        known_lines, summary["known_shapes"] = known_shape_lines(
            read_reports(runs, KNOWN_SHAPES), names
        )
        lines += known_lines
    out.mkdir(parents=True, exist_ok=True)
    (out / "ablation_table.json").write_text(json.dumps(summary, indent=1))
    table = out / "ablation_table.md"
    table.write_text("\n".join(lines) + "\n")
    print(table.read_text())
    return table
