"""The main job's one-page report (``python cli.py demo``): what the tested runs show, with their
figures.

- :func:`write_trajectory_figure`: one test trajectory through a trained TransPoser (or the
  baseline), one row per iteration: the newest view it used, observed depth | the estimate's DeepDDF
  rendering | difference (the overlays of :func:`app.folder_prediction.write_overlay`, stacked);
- :func:`online_estimates`: the same network frame by frame
  (:class:`estimation.online.OnlineEstimator`), one printed line per frame with the estimate and the
  true pose;
- :func:`write_convergence_comparison`: the per-iteration test errors of several methods in one
  plot;
- :func:`write_demo_report`: ``report.md`` linking all of it with the contact sheet and the DeepDDF
  test.

Every file is written whole or not at all (:func:`reports.files.atomic_file`).
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

import torch
from torch.utils.data import default_collate

from app.folder_prediction import render_estimate, write_overlay
from estimation.estimate_score import estimate_score
from estimation.loop import active_views, prepare_step
from estimation.online import OnlineEstimate
from geometry.rotations import geodesic_angle
from lightning_modules.error_distributions import rotation_degrees
from lightning_modules.transposer_module import TransPoserModule
from reports.figures import METRICS, write_metric_panels
from reports.files import atomic_file, write_text_atomic
from reports.tables import markdown_table


def _vector(values: torch.Tensor) -> str:
    """``(+x.xxx, +y.yyy, …)``: a short vector for a printed line."""
    return "(" + ", ".join(f"{float(v):+.3f}" for v in values) + ")"


# ------------------------------------------------------------------------------------ figures from
# a network


def write_trajectory_figure(module: TransPoserModule, item: dict, path: Path) -> Path:
    """One test trajectory from the test's fixed initial estimate (:meth:`TransPoserModule.run`): a
    row per iteration t = 0 … T (0 = the initial estimate), showing the newest view the estimate has
    used, observed depth | the estimate's DeepDDF depth in that camera | |difference| in metres,
    titled with the view, the iteration and the silhouette mismatch of that view (as the online
    estimator reports it). ``item``: a trajectory dataset item. Written to ``path`` as one PNG
    (atomically)."""
    from PIL import Image

    batch = default_collate([item])
    views = module.views(batch)
    schedule = module.schedule
    with torch.no_grad():
        estimates = module.run(
            batch, fixed=True, iterations=schedule.iterations, views=views
        ).estimates
    with tempfile.TemporaryDirectory() as scratch:
        rows = []
        for t, estimate in enumerate(estimates):
            # the views iteration t used
            active = active_views(views, max(t - 1, 0), schedule.views_every)
            newest = int(active[0].nonzero().max())
            with torch.no_grad():
                inputs = prepare_step(
                    module.deepddf,
                    estimate,
                    views,
                    active,
                    module.crop_size,
                    module.config.use_nocs,
                )
            mismatch = inputs.difference[0, active[0], -1].flatten(1).mean(1)
            score = float(estimate_score(module.deepddf, estimate, views, active)[0])
            shown = OnlineEstimate(
                estimate.p[0],
                estimate.rotation()[0],
                estimate.s[0],
                estimate.z[0],
                mismatch,
                score,
                int(active.sum()),
                t,
            )
            depth, mask, intrinsics, world_from_camera = (
                batch[key][0, newest] for key in ("depth", "mask", "intrinsics", "cam_to_world")
            )
            rendered = render_estimate(
                module.deepddf, shown, intrinsics, world_from_camera, *depth.shape
            )
            label = f"{newest}, iteration {t}" + (" (initial)" if t == 0 else "")
            rows.append(
                write_overlay(
                    Path(scratch) / f"{t}.png", label, depth.numpy(), mask.numpy(), *rendered, shown
                )
            )
        images = [Image.open(row).convert("RGB") for row in rows]
        sheet = Image.new(
            "RGB", (max(i.width for i in images), sum(i.height for i in images)), "white"
        )
        top = 0
        for image in images:
            sheet.paste(image, (0, top))
            top += image.height
    with atomic_file(path) as temporary:
        sheet.save(temporary, format="PNG")
    return Path(path)


def online_estimates(
    module: TransPoserModule, item: dict, echo: Callable[[str], None] = print
) -> list[str]:
    """Feed a trajectory's views one by one to :meth:`TransPoserModule.online_estimator` (its own
    default start: the first frame's median point, upright, scale 1, the mean latent); after each
    frame a line with the estimate (translation and its error in metres, per-axis scale, rotation
    error, silhouette mismatch per frame so far). The lines are passed to ``echo`` as they come and
    returned, the first two naming the trajectory and the true pose (in the trajectory's world
    frame, the first camera)."""
    estimator = module.online_estimator()
    valid = item.get("view_valid", torch.ones(len(item["depth"]), dtype=torch.bool))
    lines = [
        f"online estimator on {item['key']} trajectory {int(item['trajectory'])}: "
        f"{estimator.iterations_per_frame} iterations per frame",
        f"true pose: translation {_vector(item['translation'])} m, scale {_vector(item['scale'])}",
    ]
    for line in lines:
        echo(line)
    for k in range(len(item["depth"])):
        if not valid[k]:
            continue
        estimate = estimator.add_frame(
            item["depth"][k], item["mask"][k], item["intrinsics"][k], item["cam_to_world"][k]
        )
        error = float((estimate.translation - item["translation"]).norm())
        angle = math.degrees(float(geodesic_angle(estimate.rotation, item["rotation"])))
        mismatch = ", ".join(f"{float(m):.2f}" for m in estimate.silhouette_mismatch)
        line = (
            f"frame {k}: translation {_vector(estimate.translation)} m (error {error:.3f} m), "
            f"scale {_vector(estimate.scale)}, rotation error {angle:.1f}°, silhouette mismatch "
            f"[{mismatch}]"
        )
        echo(line)
        lines.append(line)
    return lines


# ------------------------------------------------------------------------------------ from the
# runs' files


def read_test_errors(run: Path) -> dict:
    """The TransPoser test report of ``run`` (``summary/test_errors.json``); a missing one names the
    file."""
    path = Path(run) / "summary" / "test_errors.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no test report (the test of {run} has not run)")
    return json.loads(path.read_text())


def write_convergence_comparison(
    path: Path, curves: dict[str, dict[str, list[float]]], title: str
) -> Path:
    """Three panels, T, R and S against the iteration (0 = the initial estimate), one line per
    method. ``curves``: ``{method: {"T": [...], "R": [...], "S": [...]}}`` in the test report's
    units."""

    def draw(axis, metric: str) -> None:
        for (method, values), marker in zip(curves.items(), "osd^v", strict=False):
            axis.plot(range(len(values[metric])), values[metric], marker=marker, label=method)
        axis.set_xticks(range(max(len(values[metric]) for values in curves.values())))
        axis.set_xlabel("iteration (0 = initial estimate)")
        axis.ticklabel_format(axis="y", useOffset=False)

    return write_metric_panels(path, title, (13, 3.6), draw)


def comparison_table(curves: dict[str, dict[str, list[float]]]) -> str:
    """Markdown: a row per iteration, for each metric one column per method (3 decimals)."""
    methods = list(curves)
    steps = max(len(values["T"]) for values in curves.values())
    header = [f"{metric} {method}" for metric in METRICS for method in methods]
    rows = [
        [
            t,
            *(
                f"{curves[m][metric][t]:.3f}" if t < len(curves[m][metric]) else "-"
                for metric in METRICS
                for m in methods
            ),
        ]
        for t in range(steps)
    ]
    return markdown_table(["iteration", *header], rows)


def success_table(reports: dict[str, dict]) -> str:
    """After the last iteration, per method: the median rotation error in degrees and the fractions
    of test trajectories within 5°/15°/30° and 2/5 cm (``test_errors.json``'s distributions; methods
    whose report predates them are left out). Empty when no report has them."""
    rates = ("R_within_5deg", "R_within_15deg", "R_within_30deg", "t_within_2cm", "t_within_5cm")
    rows = [
        [
            name,
            f"{rotation_degrees(report['median_per_iteration']['R'][-1]):.1f}°",
            *(f"{report['success_per_iteration'][rate][-1]:.0%}" for rate in rates),
        ]
        for name, report in reports.items()
        if "success_per_iteration" in report
    ]
    if not rows:
        return ""
    return markdown_table(
        ["method", "median R", "R ≤ 5°", "R ≤ 15°", "R ≤ 30°", "t ≤ 2 cm", "t ≤ 5 cm"], rows
    )


def start_description(start: dict | None) -> str:
    """The initial rotation of a test, in words, from ``test_errors.json``'s ``start`` (None: not
    recorded)."""
    if start is None:
        return "a random rotation"
    mode = start["init_rotation"]
    words = {
        "haar": "a uniformly random rotation",
        "axis_angle": f"the true rotation turned by up to {start['init_rotation_max_deg']:g}° "
        "about a random axis",
        "yaw": "upright, with a random yaw",
    }.get(mode, mode)
    starts = start.get("multi_start", {}).get("starts", 1)
    return words + (f", {starts} starts per trajectory, the best-scored kept" if starts > 1 else "")


def confidence_table(reports: dict[str, dict]) -> str:
    """Per method: the score's AUROC for its success definition and the recommended threshold (the
    largest score at which ≥ 90 % of the estimates below it succeed), from ``test_errors.json``'s
    ``score_calibration`` (methods whose report predates it are left out), and its AUROC for the
    rotation within 30° (``score_auroc_coarse``; "—" where the report predates it). Empty when no
    report has it."""
    rows = []
    for name, report in reports.items():
        calibration = report.get("score_calibration")
        if calibration is None:
            continue
        threshold = calibration["threshold"]
        kept = (
            "—"
            if threshold is None
            else (
                f"score ≤ {threshold['score']:.3f}: {threshold['precision']:.0%} succeed, "
                f"{threshold['accepted']:.0%} of estimates kept"
            )
        )
        coarse = report.get("score_auroc_coarse")
        coarse = "—" if coarse is None else f"{coarse:.2f}"
        rows.append(
            [
                name,
                f"{calibration['auroc']:.2f}",
                coarse,
                f"{calibration['success_rate']:.0%}",
                kept,
            ]
        )
    if not rows:
        return ""
    success = next(
        r["score_calibration"]["success"] for r in reports.values() if "score_calibration" in r
    )
    return markdown_table(
        [
            "method",
            f"score AUROC ({success})",
            "AUROC (R_within_30deg)",
            "success rate",
            "recommended threshold",
        ],
        rows,
    )


def _link(path: Path, out: Path) -> str:
    """``path`` relative to the report's folder ``out``, with forward slashes (a Markdown link
    target)."""
    return Path(os.path.relpath(path, out)).as_posix()


def _deepddf_section(run: Path, out: Path) -> list[str]:
    """The report's DeepDDF lines from the run folder ``run``: test Chamfer, reconstructions, and
    what a validation wrote (its last errors, the latent PCA plot, two views) where one ran."""
    summary = Path(run) / "summary"
    path = summary / "test_chamfer.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no DeepDDF test report (the test of {run} has not run)")
    chamfer = json.loads(path.read_text())
    lines = [
        "## DeepDDF: shape inference from one view",
        "",
        "Each test chair's latent is inferred from one depth view, then 6 DeepDDF views of it "
        "are fused into a point cloud and compared with the true mesh: mean squared Chamfer "
        f"distance **{chamfer['mean'] / 1e-3:.2f} ×10⁻³** over {len(chamfer['per_instance'])} "
        "test chairs (normalised by the true bounding-box diagonal; the paper's Table 2 unit). "
        f"Per chair: [{_link(path, out)}]({_link(path, out)}).",
        "",
    ]
    reconstructions = sorted((summary / "reconstructions").glob("*.ply"))
    if reconstructions:
        lines += [
            "Reconstructions (PLY point clouds, canonical frame): "
            + ", ".join(f"[{p.name}]({_link(p, out)})" for p in reconstructions)
            + ".",
            "",
        ]
    history = summary / "val_history.jsonl"
    if history.is_file() and history.read_text().strip():
        last = json.loads(history.read_text().strip().splitlines()[-1])
        lines += [
            "Validation (held-out views of training chairs, rendered with their learned "
            f"latents): mean inverse-distance error {last['val/inverse_depth_l1']:.4f} with the "
            f"learned latents vs {last['val/inverse_depth_l1_mean_shape']:.4f} with the mean "
            f"latent; normals {last['val/normal_error_deg']:.1f}° off.",
            "",
        ]
    pca = summary / "latent_pca.png"
    if pca.is_file():
        drawn_by = (
            " Drawn by a `validate` of the tested checkpoint, so its title counts that run's "
            "epochs (0), not the training's."
            if (Path(run) / "config_validate.yaml").is_file()
            else ""
        )
        lines += [
            "The learned latent codes, one point per training chair (numbered by latent row), on "
            "their first two principal components, each labelled with its share of the codes' "
            "variance: codes still near their random start share it out evenly, a few per cent "
            "per component; shape variation DeepDDF has learned gathers it in the first "
            f"components.{drawn_by}",
            "",
            f"![latent PCA]({_link(pca, out)})",
            "",
        ]
    else:
        lines += ["(No latent PCA plot: no validation ran.)", ""]
    views = sorted(summary.glob("val_views_*.png"))[:2]
    if views:
        lines += [
            "Held-out views of two training chairs, ground truth (left) and DeepDDF with the "
            "learned latent (right), depth above and normals below:",
            "",
            " ".join(
                f'<img src="{_link(view, out)}" width="256" alt="truth | DeepDDF">'
                for view in views
            ),
            "",
        ]
    return lines


def write_demo_report(
    out: Path,
    deepddf_run: Path,
    methods: dict[str, Path],
    online_lines: list[str],
    trajectory_figures: list[Path],
    provenance: list[str],
    stages: list[tuple[str, float]],
) -> Path:
    """Write ``out/report.md`` (and ``out/convergence.png``): one page with the contact sheet, the
    DeepDDF test, the TransPoser methods' per-iteration test errors side by side and in one plot,
    the trajectory figures and the online estimator's lines. Links are relative to ``out``.

    Args:
        out: the demo folder (holds ``contact_sheet.png``).
        deepddf_run: the DeepDDF run folder (``summary/test_chamfer.json``, reconstructions,
            validation plots).
        methods: ``{name: run folder}`` of the tested TransPoser runs
            (``summary/test_errors.json``), in table order (e.g. TransPoser, then the baseline).
        online_lines: :func:`online_estimates`' lines. trajectory_figures:
            :func:`write_trajectory_figure`'s PNGs.
        provenance: Markdown lines saying where the checkpoints came from (shipped with their
            sha256, or trained).
        stages: ``(stage, seconds)`` as measured.
    """
    out = Path(out)
    reports = {name: read_test_errors(run) for name, run in methods.items()}
    curves = {name: report["per_iteration"] for name, report in reports.items()}
    category = next(iter(reports.values()))["category"]
    plot = write_convergence_comparison(
        out / "convergence.png",
        curves,
        f"{category} test trajectories: mean error after each iteration",
    )
    sheet = out / "contact_sheet.png"
    successes = success_table(reports)
    lead = (
        [
            "## How often the estimate is right",
            "",
            "After the last iteration on the unseen test trajectories (from the test's initial "
            f"estimates: {start_description(next(iter(reports.values())).get('start'))}, the true "
            "translation plus noise): the median rotation error and the fraction of trajectories "
            "whose rotation (symmetry-aware) and translation lie within each bound. An estimate "
            "is useful to a robot only within such bounds; the means below hide how many are.",
            "",
            successes,
        ]
        if successes
        else []
    )
    confidence = confidence_table(reports)
    if confidence:
        figures = [
            f"![{name}: score "
            f"reliability]({_link(run / 'summary' / 'test_score_reliability.png', out)})"
            for name, run in methods.items()
            if (run / "summary" / "test_score_reliability.png").is_file()
        ]
        lead += [
            "## Can an estimate be trusted?",
            "",
            "Every estimate carries a score computed from the observations alone: how well "
            "DeepDDF's rendering at the estimate explains the observed depth and silhouettes (0 "
            "best, 1 worst; docs/confidence.md). The AUROC says how well it separates right "
            "estimates from wrong ones (0.5 chance, 1 perfect).",
            "",
            confidence,
            *figures,
            "",
        ]
    lines = [
        "# TransPoser + DeepDDF: the main job",
        "",
        *provenance,
        "",
        *lead,
        *markdown_table(
            ["stage", "time"], [[name, f"{seconds:.0f} s"] for name, seconds in stages]
        ).splitlines(),
        "",
        "## The data",
        "",
        "The embedded procedural dataset: rendered depth and normal images of each category's "
        f"instances ([instances.json]({_link(out / 'instances.json', out)}) lists their keys and "
        "parameters).",
        "",
        f"![contact sheet]({_link(sheet, out)})",
        "",
        *_deepddf_section(deepddf_run, out),
        "## TransPoser and the baseline on the test trajectories",
        "",
        "Every test trajectory starts from the same initial estimate for every method (iteration "
        "0: the true translation plus noise, a random rotation, random scale, the mean shape); "
        "each iteration refines it, with a new view of the trajectory every few iterations. T = "
        "translation MSE (×10⁻² m²), R = rotation error, symmetry-aware (×10⁻¹ rad), S = squared "
        "Chamfer distance of the estimated shape (×10⁻³). Per run: "
        + ", ".join(
            f"[{name}]({_link(run / 'summary' / 'test_errors.json', out)})"
            for name, run in methods.items()
        )
        + ".",
        "",
        comparison_table(curves),
        f"![convergence]({_link(plot, out)})",
        "",
    ]
    if trajectory_figures:
        lines += [
            "## Test trajectories, iteration by iteration",
            "",
            f"{next(iter(methods))} on {len(trajectory_figures)} test trajectories. Each row is "
            "one iteration (row 0: the initial estimate): the newest view the estimate has used, "
            "its observed depth | the estimate's DeepDDF depth rendered in that camera | their "
            "absolute difference (grey: only one silhouette covers the pixel; the mismatch is "
            "the fraction of the crop where the silhouettes disagree). Colour bars in metres.",
            "",
        ]
        lines += [
            f"![trajectory {index}]({_link(path, out)})\n"
            for index, path in enumerate(trajectory_figures)
        ]
    if online_lines:
        lines += [
            "## Online estimation, frame by frame",
            "",
            f"{next(iter(methods))} as `OnlineEstimator` (estimation/online.py) runs it on a live "
            "sequence: a frame in, the estimate out, starting from the first frame's median "
            "point, upright, scale 1 (not from the test's initial estimate). Rotation error not "
            "symmetry-aware.",
            "",
            "```",
            *online_lines,
            "```",
            "",
        ]
    return write_text_atomic(out / "report.md", "\n".join(lines))
