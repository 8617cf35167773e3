"""The time-to-accuracy benchmark's outputs (:mod:`benchmarks.time_to_accuracy`): the plot, the
markdown tables and the JSON. ``curves``: ``{method: {"seconds": [...], "cpu_seconds": [...], "T":
[...], "R": [...], "S": [...]}}`` per iteration (0 = the initial estimate); comparisons: the rows of
:func:`benchmarks.time_to_accuracy.compare`."""

from __future__ import annotations

import json
import math
from pathlib import Path

from reports.figures import METRICS, write_metric_panels
from reports.files import write_text_atomic
from reports.tables import markdown_table


def seconds_text(seconds: float | None) -> str:
    """``not reached``, ``0 s (initial estimate)`` or the seconds to 3 significant digits."""
    if seconds is None:
        return "not reached"
    return "0 s (initial estimate)" if seconds == 0 else f"{seconds:.3g} s"


def ratio_text(row: dict) -> str:
    """The ratio to 3 significant digits followed by ×, or why there is none."""
    if row["ratio"] is not None:
        return f"{row['ratio']:.3g}×"
    if row["learned_seconds"] is None or row["classical_seconds"] is None:
        return "—"
    return "— (already at the initial estimate)"


def write_plot(path: Path, curves: dict[str, dict], title: str) -> Path:
    """Three panels, T, R and S against seconds per trajectory, one line per method: a marker per
    iteration and steps (an iteration's error holds until the next iteration ends: the rule of
    :func:`benchmarks.time_to_accuracy.time_to_reach`), the time axis symmetric-log (linear below
    the earliest first-iteration time, so t = 0 shows), an error axis logarithmic where its errors
    span more than 3× (a diverging method does not flatten the others' curves)."""
    import matplotlib.ticker

    threshold = min(values["seconds"][1] for values in curves.values())
    longest = max(values["seconds"][-1] for values in curves.values())
    ticks = [0.0] + [
        10.0**k for k in range(math.ceil(math.log10(threshold)), math.ceil(math.log10(longest)) + 1)
    ]

    def draw(axis, metric: str) -> None:
        for (method, values), marker in zip(curves.items(), "osd^v", strict=False):
            axis.plot(
                values["seconds"],
                values[metric],
                marker=marker,
                markersize=3,
                drawstyle="steps-post",
                label=method,
            )
        axis.set_xscale("symlog", linthresh=threshold)
        axis.set_xticks(ticks)
        axis.xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda x, _: f"{x:g}"))
        axis.set_xlim(left=0)
        errors = [e for values in curves.values() for e in values[metric] if math.isfinite(e)]
        # e.g. a diverging method: the others' curves stay readable
        if max(errors) > 3 * min(errors) > 0:
            axis.set_yscale("log")
            axis.yaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda y, _: f"{y:g}"))
            axis.yaxis.set_minor_formatter(
                matplotlib.ticker.FuncFormatter(
                    lambda y, _: f"{y:g}" if f"{y:g}"[0] in "25" else ""
                )
            )
        axis.set_xlabel(f"seconds per trajectory (symlog, linear below {threshold:.2g} s)")

    return write_metric_panels(path, title, (14, 4), draw)


def summary_table(curves: dict[str, dict]) -> str:
    """Markdown: per method its iterations, total seconds per trajectory (wall clock), CPU time over
    wall time, T, R, S initial → final (means), and the final median R and fractions within 15° and
    5 cm where measured."""
    rows = []
    for method, values in curves.items():
        iterations, total = len(values["seconds"]) - 1, values["seconds"][-1]
        errors = [f"{values[m][0]:.3g} → **{values[m][-1]:.3g}**" for m in METRICS]
        spread = (
            [
                f"{values['R_median'][-1]:.3g}",
                f"{values['R_within_15deg'][-1]:.0%}",
                f"{values['t_within_5cm'][-1]:.0%}",
            ]
            if "R_median" in values
            else ["—"] * 3
        )
        rows.append(
            [
                method,
                iterations,
                f"{total:.3g}",
                f"{total / iterations:.3g}",
                f"{values['cpu_seconds'][-1] / total:.2f}",
                *errors,
                *spread,
            ]
        )
    return markdown_table(
        [
            "method",
            "iterations",
            "s per trajectory",
            "s per iteration",
            "CPU / wall",
            "T",
            "R",
            "S",
            "median R",
            "R ≤ 15°",
            "t ≤ 5 cm",
        ],
        rows,
    )


def comparison_table(comparisons: list[dict]) -> str:
    """Markdown: one row per comparison (:func:`compare`)."""
    return markdown_table(
        [
            "learned",
            "classical",
            "metric",
            "accuracy level",
            "learned reaches it",
            "classical reaches it",
            "classical / learned",
        ],
        [
            [
                row["learned"],
                row["classical"],
                row["metric"],
                f"{row['level_of']}'s final, {row['level']:.3g}",
                seconds_text(row["learned_seconds"]),
                seconds_text(row["classical_seconds"]),
                ratio_text(row),
            ]
            for row in comparisons
        ],
    )


def curves_table(curves: dict[str, dict]) -> str:
    """Markdown: a row per method and iteration, its cumulative seconds per trajectory and T, R,
    S."""
    return markdown_table(
        ["method", "iteration", "s per trajectory", "T", "R", "S"],
        [
            [method, t, f"{seconds:.3g}", *(f"{values[m][t]:.3g}" for m in METRICS)]
            for method, values in curves.items()
            for t, seconds in enumerate(values["seconds"])
        ],
    )


def write_json(path: Path, content: dict) -> Path:
    """``content`` as indented JSON (UTF-8 kept), whole or not at all."""
    return write_text_atomic(path, json.dumps(content, indent=1, ensure_ascii=False) + "\n")
