"""Time to accuracy: error against wall-clock time of the trained TransPoser, the trained Ma-et-al.
baseline and classical optimisation through the same trained DeepDDF, on the same test trajectories.

    python -m benchmarks.time_to_accuracy [--weights weights/tiny] [--config
        configs/transposer_tiny.yaml] [--trajectories N] [--iterations T] [--classical-iterations C]
        [--batch-size B] [--threads 1] [--device cpu|cuda] [--classical NAME ...] [--out
        outputs/time_to_accuracy]

``benchmarks.classical_speed`` measures seconds per iteration with untrained networks; this measures
how long each method takes to reach a given accuracy with the shipped trained models (``--weights``:
``cli.SHIPPED_WEIGHTS``, each checked against the folder's ``SHA256SUMS`` first).

**Inputs, shared by every method.** The test trajectories of ``--config``'s data, with the data
settings stored in the TransPoser checkpoint on top (those it was trained and tested with, as
``cli.py demo`` tests it): 3 views of 64², DeepDDF's unseen test chairs. ``--trajectories N`` takes
the first N items in the order "trajectory 0 of every chair, then trajectory 1 of every chair, ..."
(so a subset spreads over the chairs); default all. They are rendered first and batched by
``--batch-size`` (default the config's). For each batch the observations are checked once
(:meth:`TransPoserModule.views`) and the initial estimate is the test's fixed, seeded one
(:meth:`TransPoserModule.initial_estimate` with ``fixed=True``); every method starts from that same
estimate on those same views, a view added every ``views_every`` iterations
(:func:`estimation.loop.active_views`).

**Methods.** TransPoser and the baseline: :func:`estimation.loop.estimate_shape_and_pose` with the
trained network under ``torch.inference_mode``, ``--iterations`` iterations (default the
checkpoint's, 6). Classical: :func:`estimation.classical.optimise_shape_and_pose` through the
DeepDDF of ``deepddf_tiny.ckpt`` (checked equal to the one frozen inside both learned checkpoints)
with the settings of ``configs/classical_adam_tiny.yaml`` (Adam lr 0.01, 8 steps per iteration,
every pixel; and "Adam, 256 px per view", the same on 256 rays per view, drawn once per run) and
``configs/classical_lm_tiny.yaml`` (Levenberg–Marquardt, 2 steps per iteration, 256 rays per view),
``--classical-iterations`` iterations (default 4 × ``--iterations``, so that they run to convergence
or well past the learned methods' time); ``--classical`` runs a subset (:data:`CLASSICAL`'s names).

**What is timed.** The estimation call only, per batch: the clock is read before it and in its
``on_iteration`` callback after every iteration (:func:`benchmarks.timing.now`, wall clock; on CUDA
after ``torch.cuda.synchronize()``), so iteration t's time is the cumulative time from the start of
the call to the end of iteration t; t = 0 (the initial estimate) is at 0 s. This process's CPU time
is read with it (``cpu_seconds`` in the JSON, "CPU / wall" in the summary: near 1 with one thread on
an idle CPU, lower when other processes took the core, meaningless on CUDA); the comparisons use the
wall clock. The methods run one after another in this process, batch by batch (each batch through
every method in turn, so that a change in the machine's load hits all methods alike), after one
untimed warm-up run of each method (2 iterations on the first batch: first-call costs). The time
axis is **seconds per trajectory**: a method's cumulative time at iteration t summed over the
batches, divided by the number of trajectories (trajectories are estimated ``--batch-size`` at a
time, as in ``cli.py test``).

**Errors**, computed afterwards from the stored per-iteration estimates (not timed) with the test's
own metrics: :class:`lightning_modules.transposer_evaluation.TransPoserEvaluation` (T = translation
MSE ×10⁻², R = symmetry-aware Riemannian distance ×10⁻¹ rad, S = squared Chamfer ×10⁻³ of DeepDDF's
fused point cloud, :meth:`TransPoserModule.shape_error`, against points sampled on the true mesh as
in ``test_step``): the mean over the trajectories after each iteration. Since every method starts
from the same estimate, their t = 0 errors are equal.

**Time to accuracy** (:func:`time_to_reach`): the cumulative time of the **first iteration** whose
mean error is at or below a level — no interpolation between iterations: a method can only be
stopped after an iteration. For each learned method L, classical method C and metric: the time L
needs to reach C's final error and the time C needs to reach it (at most C's total time), and the
converse at L's final error; ``C / L`` is the ratio of the two times (L's speed-up at that
accuracy). "not reached": the method's curve never gets there; "0 s": the initial estimate is
already at that level (the other method's final error is no better than the initial estimate's), so
no ratio.

Outputs in ``--out``: ``time_to_accuracy.json`` (every curve, the comparisons, the machine and the
command), ``time_to_accuracy.png`` (T, R, S against seconds per trajectory, symmetric-log time axis:
linear below the first iteration's time, so that t = 0 shows), ``time_to_accuracy.md`` (the tables);
the summary and the comparisons are printed.
"""

from __future__ import annotations

import argparse
import datetime
import shlex
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
import yaml
from torch.utils.data import Subset

import cli
import shapes.rendering  # noqa: F401  (selects the EGL platform before anything imports PyOpenGL)
from app.demo_stages import checkpoint_data_settings, shipped_weights
from benchmarks.time_to_accuracy_report import (
    comparison_table,
    curves_table,
    summary_table,
    write_json,
    write_plot,
)
from benchmarks.timing import machine_description, now, synchronizer
from datamodules.loaders import rendering_loader
from datamodules.trajectories import TrajectoryDataModule
from estimation.classical import ClassicalSettings, optimise_shape_and_pose
from estimation.loop import Views, estimate_shape_and_pose
from estimation.shape_inference import sample_surface
from lightning_modules.frozen_deepddf import load_frozen_deepddf
from lightning_modules.transposer_evaluation import TransPoserEvaluation
from lightning_modules.transposer_module import TransPoserModule
from networks.deepddf import DeepDDF
from networks.estimate import Estimate
from reports.figures import METRICS
from reports.files import write_text_atomic

LEARNED = {"TransPoser": "transposer", "Baseline (Ma et al.)": "baseline"}
"""The learned methods: their keys in ``cli.SHIPPED_WEIGHTS``."""
CLASSICAL = {
    "Adam": (cli.CONFIG_DIR / "classical_adam_tiny.yaml", {}),
    "Adam, 256 px per view": (
        cli.CONFIG_DIR / "classical_adam_tiny.yaml",
        {"pixels_per_view": 256},
    ),
    "Levenberg–Marquardt": (cli.CONFIG_DIR / "classical_lm_tiny.yaml", {}),
}
"""The classical methods: the config whose ``model.init_args.settings`` each runs with, and what it
changes of them (Adam on every pixel, as the config, and on 256 rays per view: one costs about what
a TransPoser iteration does)."""
WARMUP_ITERATIONS = 2
TIME_AXES = ("seconds", "cpu_seconds")
"""The curves' time axes: wall clock, and this process's CPU time (a check on other processes' load:
with one thread and an idle machine the two agree)."""
RESULT_NAME = "time_to_accuracy"

Run = Callable[[Views, Estimate, int, Callable[[int, Estimate], None]], list[Estimate]]
"""One method: ``(views, initial estimate, iterations T, on_iteration) → the T + 1 estimates``, the
initial one first; ``on_iteration(t, estimate)`` is called after each iteration t = 0 … T − 1."""


@dataclass
class Method:
    """A method as measured: its iterations, how it runs, and what it is (its settings, for the
    JSON)."""

    iterations: int
    run: Run
    description: dict


# ------------------------------------------------------------------------------------ time to
# accuracy


def time_to_reach(seconds: list[float], errors: list[float], level: float) -> float | None:
    """The cumulative time of the first iteration whose error is at or below ``level``
    (``seconds[t]``, ``errors[t]``, t = 0 … T; no interpolation between iterations); None when none
    is (NaN errors never are).

    >>> time_to_reach([0.0, 1.0, 2.0, 3.0], [4.0, 3.0, 2.0, 1.0], 2.5)
    2.0
    >>> time_to_reach([0.0, 1.0], [4.0, 3.0], 2.0) is None
    True
    """
    if len(seconds) != len(errors):
        raise ValueError(f"{len(seconds)} times for {len(errors)} errors")
    return next((s for s, e in zip(seconds, errors, strict=True) if e <= level), None)


def compare(learned: str, classical: str, curves: dict[str, dict[str, list[float]]]) -> list[dict]:
    """For each metric, at the ``classical`` method's final error and then at the ``learned`` one's:
    the level, both methods' :func:`time_to_reach` (None: not reached) and ``ratio`` = classical
    time / learned time (None when either is not reached or the learned one is 0 s)."""
    rows = []
    for metric in METRICS:
        for owner in (classical, learned):
            level = curves[owner][metric][-1]
            times = {
                name: time_to_reach(curves[name]["seconds"], curves[name][metric], level)
                for name in (learned, classical)
            }
            ratio = None
            if times[learned] and times[classical] is not None:
                ratio = times[classical] / times[learned]
            rows.append(
                {
                    "learned": learned,
                    "classical": classical,
                    "metric": metric,
                    "level_of": owner,
                    "level": level,
                    "learned_seconds": times[learned],
                    "classical_seconds": times[classical],
                    "ratio": ratio,
                }
            )
    return rows


# ------------------------------------------------------------------------------------ models and
# data


def load_models(
    weights: Path, device: torch.device
) -> tuple[dict[str, TransPoserModule], DeepDDF, dict]:
    """``({learned method: module}, DeepDDF, {model: checkpoint path})`` from the shipped
    ``weights`` (checksums checked). The DeepDDF of ``deepddf_tiny.ckpt`` must equal the one frozen
    inside each learned checkpoint."""
    checkpoints = shipped_weights(weights, cli.SHIPPED_WEIGHTS)
    deepddf = load_frozen_deepddf(checkpoints["deepddf"])[0].requires_grad_(False).eval().to(device)
    modules = {}
    for name, model in LEARNED.items():
        module = (
            TransPoserModule.load_from_checkpoint(checkpoints[model], map_location="cpu")
            .eval()
            .to(device)
        )
        frozen = module.deepddf.state_dict()
        if frozen.keys() != deepddf.state_dict().keys() or not all(
            torch.equal(value, frozen[key]) for key, value in deepddf.state_dict().items()
        ):
            raise ValueError(
                f"{checkpoints[model]}: its frozen DeepDDF differs from {checkpoints['deepddf']}"
            )
        modules[name] = module
    return modules, deepddf, checkpoints


def load_test_batches(
    config: Path,
    checkpoint: Path,
    trajectories: int | None,
    batch_size: int | None,
    device: torch.device,
    test_instances: str = "test",
) -> tuple[TrajectoryDataModule, list[dict]]:
    """The datamodule (``config``'s data settings, ``checkpoint``'s stored ones on top,
    ``test_instances`` the test chairs: ``"test"`` unseen, ``"val"``/``"train"`` known ones with
    latents) and its first ``trajectories`` test items (module docstring: trajectory 0 of every
    chair first), rendered, batched and on ``device``."""
    settings = checkpoint_data_settings(config, checkpoint) | {"test_instances": test_instances}
    data = TrajectoryDataModule(**settings)
    data.setup("test")
    per_instance = data.test_set.trajectories_per_instance
    order = sorted(range(len(data.test_set)), key=lambda i: (i % per_instance, i // per_instance))
    if trajectories is not None:
        if not 1 <= trajectories <= len(order):
            raise ValueError(
                f"--trajectories must lie in 1 … {len(order)} (the test split), got {trajectories}"
            )
        order = order[:trajectories]
    loader = rendering_loader(Subset(data.test_set, order), batch_size or settings["batch_size"], 0)
    return data, [
        {k: v.to(device) if torch.is_tensor(v) else v for k, v in batch.items()} for batch in loader
    ]


def build_methods(
    modules: dict[str, TransPoserModule],
    deepddf: DeepDDF,
    iterations: int,
    classical_iterations: int,
    classical: list[str],
) -> dict[str, Method]:
    """The learned methods (under ``torch.inference_mode``) and the ``classical`` ones (names in
    :data:`CLASSICAL`), by name."""
    views_every = next(iter(modules.values())).schedule.views_every
    methods = {}
    for name, module in modules.items():

        def learned(views, initial, count, on_iteration, module=module):
            with torch.inference_mode():
                return estimate_shape_and_pose(
                    module.net,
                    module.deepddf,
                    views,
                    initial,
                    count,
                    views_every,
                    module.crop_size,
                    on_iteration,
                ).estimates

        methods[name] = Method(
            iterations,
            learned,
            {"mode": module.mode, "network": asdict(module.config), "crop_size": module.crop_size},
        )
    for name in classical:
        config, changes = CLASSICAL[name]
        settings = ClassicalSettings(
            **yaml.safe_load(config.read_text())["model"]["init_args"]["settings"] | changes
        )

        def classical(views, initial, count, on_iteration, settings=settings):
            return optimise_shape_and_pose(
                deepddf, views, initial, count, views_every, settings, on_iteration
            ).estimates

        methods[name] = Method(
            classical_iterations,
            classical,
            {
                "config": config.relative_to(cli.CONFIG_DIR.parent).as_posix(),
                "changed": changes,
                "settings": asdict(settings),
            },
        )
    return methods


# ------------------------------------------------------------------------------------ measurement


def timed_run(
    method: Method, views: Views, initial: Estimate, iterations: int, device: torch.device
) -> tuple[list[Estimate], list[float], list[float]]:
    """``(estimates, seconds, cpu_seconds)``: the method's ``iterations`` + 1 estimates and the
    cumulative seconds at each (0 for the initial one), read before the call and in its
    ``on_iteration`` callback (module docstring), on the wall clock (:func:`benchmarks.timing.now`)
    and as this process's CPU time."""
    synchronize = synchronizer(device)
    stamps = []

    def stamp(t: int, estimate: Estimate) -> None:
        synchronize()
        stamps.append((now(), time.process_time()))

    synchronize()
    start = (now(), time.process_time())
    estimates = method.run(views, initial, iterations, stamp)
    if len(estimates) != iterations + 1 or len(stamps) != iterations:
        raise RuntimeError(
            f"{len(estimates)} estimates and {len(stamps)} timed iterations, expected "
            f"{iterations + 1} and {iterations}"
        )
    return (
        estimates,
        *([0.0] + [stamp[clock] - start[clock] for stamp in stamps] for clock in (0, 1)),
    )


def measure(
    methods: dict[str, Method],
    reference: TransPoserModule,
    batches: list[dict],
    device: torch.device,
) -> tuple[dict[str, list[list[Estimate]]], dict[str, dict[str, list[float]]]]:
    """Every method on every batch from the ``reference`` module's views and fixed initial estimates
    (module docstring: an untimed warm-up, then batch by batch, each method in turn): ``({method:
    per batch its estimates}, {method: {"seconds", "cpu_seconds"}})``, the times per trajectory at t
    = 0 … T."""
    inputs = [
        (reference.views(batch), reference.initial_estimate(batch, fixed=True)) for batch in batches
    ]
    for method in methods.values():
        timed_run(method, *inputs[0], min(WARMUP_ITERATIONS, method.iterations), device)
    estimates = {name: [] for name in methods}
    totals = {
        name: {clock: [0.0] * (method.iterations + 1) for clock in TIME_AXES}
        for name, method in methods.items()
    }
    for index, (views, initial) in enumerate(inputs):
        for name, method in methods.items():
            batch_estimates, *times = timed_run(method, views, initial, method.iterations, device)
            estimates[name].append(batch_estimates)
            for clock, seconds in zip(TIME_AXES, times, strict=True):
                totals[name][clock] = [
                    total + value for total, value in zip(totals[name][clock], seconds, strict=True)
                ]
        print(
            f"batch {index + 1}/{len(inputs)} estimated; so far: "
            + ", ".join(f"{name} {values['seconds'][-1]:.1f} s" for name, values in totals.items()),
            flush=True,
        )
    count = sum(len(batch["depth"]) for batch in batches)
    return estimates, {
        name: {clock: [total / count for total in values] for clock, values in clocks.items()}
        for name, clocks in totals.items()
    }


def evaluate(
    estimates: dict[str, list[list[Estimate]]],
    reference: TransPoserModule,
    data: TrajectoryDataModule,
    batches: list[dict],
) -> dict[str, dict]:
    """``{method: {"T", "R", "S", "S_missing", "R_median", "R_within_15deg", "t_within_5cm"}}``: the
    test's per-iteration mean errors of the stored estimates
    (:class:`TransPoserEvaluation`, S by the ``reference`` module's
    :meth:`~TransPoserModule.shape_error` against ``test_step``'s points on the true mesh) and per
    iteration the trajectories left out of S (no surface)."""
    points = reference.shape_evaluation.chamfer_points
    truths = [
        [sample_surface(data.test_mesh(int(i)), points, seed=int(i)) for i in batch["instance"]]
        for batch in batches
    ]
    results = {}
    with torch.inference_mode():
        for name, per_batch in estimates.items():
            evaluation = TransPoserEvaluation(len(per_batch[0]) - 1, reference.schedule.views_every)
            evaluation = evaluation.to(batches[0]["depth"].device)
            for batch, truth, batch_estimates in zip(batches, truths, per_batch, strict=True):
                shape_errors = [
                    reference.shape_error(estimate.z, truth) for estimate in batch_estimates
                ]
                evaluation.update_test(
                    batch_estimates, shape_errors, batch, reference.target(batch), None
                )
            summary = evaluation.test_summary()
            results[name] = {
                **summary["per_iteration"],
                "S_missing": summary["S_missing_per_iteration"],
                "R_median": summary["median_per_iteration"]["R"],
                "R_within_15deg": summary["success_per_iteration"]["R_within_15deg"],
                "t_within_5cm": summary["success_per_iteration"]["t_within_5cm"],
            }
    return results


# ------------------------------------------------------------------------------------ command line


def main(argv: list[str] | None = None) -> dict:
    """Measure, evaluate, write the JSON, the plot and the tables into ``--out``, print the tables;
    returns the JSON's content."""
    arguments = sys.argv[1:] if argv is None else argv
    args = parse_arguments(arguments)
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    started = time.perf_counter()
    modules, deepddf, checkpoints = load_models(args.weights, device)
    reference = modules["TransPoser"]
    iterations = args.iterations or reference.schedule.iterations
    classical_iterations = args.classical_iterations or 4 * iterations
    data, batches = load_test_batches(
        args.config, checkpoints["transposer"], args.trajectories, args.batch_size, device
    )
    methods = build_methods(modules, deepddf, iterations, classical_iterations, args.classical)
    count = sum(len(batch["depth"]) for batch in batches)
    print(
        f"{count} test trajectories in {len(batches)} batches; {', '.join(methods)}; "
        f"{args.threads} thread(s) on {device}",
        flush=True,
    )
    estimates, seconds = measure(methods, reference, batches, device)
    evaluation_started = time.perf_counter()
    errors = evaluate(estimates, reference, data, batches)
    curves = {name: {**seconds[name], **errors[name]} for name in methods}
    comparisons = [
        row
        for learned in LEARNED
        for classical in args.classical
        for row in compare(learned, classical, curves)
    ]
    command = "python -m benchmarks.time_to_accuracy " + shlex.join(arguments)
    machine = machine_description() + (
        f"; GPU {torch.cuda.get_device_name(device)}" if device.type == "cuda" else ""
    )
    date = datetime.datetime.now().astimezone().isoformat(timespec="seconds")
    result = {
        "command": command,
        "date": date,
        "machine": machine,
        "device": str(device),
        "arguments": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
        "trajectories": count,
        "items": [
            f"{k} trajectory {int(t)}"
            for batch in batches
            for k, t in zip(batch["key"], batch["trajectory"], strict=True)
        ],
        "units": "seconds, cpu_seconds: cumulative wall-clock and CPU seconds per trajectory of "
        "the "
        "estimation; T: translation MSE x1e-2, R: Riemannian distance x1e-1 rad, S: Chamfer x1e-3",
        "methods": {
            name: {"iterations": method.iterations, **method.description}
            for name, method in methods.items()
        },
        "curves": curves,
        "comparisons": comparisons,
        "evaluation_seconds": time.perf_counter() - evaluation_started,
        "total_seconds": time.perf_counter() - started,
    }
    out = Path(args.out)
    write_json(out / f"{RESULT_NAME}.json", result)
    title = f"time to accuracy, {count} test trajectories, {args.threads} thread(s), {device}"
    write_plot(out / f"{RESULT_NAME}.png", curves, title)
    tables = (
        f"### Summary\n\n{summary_table(curves)}\n### Time to "
        f"accuracy\n\n{comparison_table(comparisons)}"
    )
    header = (
        f"# Time to accuracy\n\n    {command}\n\n{date}; {machine}; {count} test trajectories "
        f"(batches of {len(batches[0]['depth'])}). Seconds: cumulative wall-clock seconds per "
        "trajectory of the estimation alone; T ×10⁻², R ×10⁻¹ rad, S ×10⁻³ (means over the "
        "trajectories); iteration 0 is the shared initial estimate.\n\n![time to "
        f"accuracy]({RESULT_NAME}.png)\n\n"
    )
    write_text_atomic(
        out / f"{RESULT_NAME}.md", header + tables + f"\n### Curves\n\n{curves_table(curves)}"
    )
    print(tables, end="")
    print(f"wrote {out / RESULT_NAME}.{{json,png,md}} ({result['total_seconds']:.0f} s in all)")
    return result


def parse_arguments(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.time_to_accuracy", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--weights", type=Path, default=Path("weights/tiny"))
    parser.add_argument(
        "--config",
        type=Path,
        default=cli.TRANSPOSER_DEMO_CONFIG,
        help="whose data settings (under the checkpoint's stored ones) give the test trajectories",
    )
    parser.add_argument(
        "--trajectories", type=int, default=None, help="the first N test items (default all)"
    )
    parser.add_argument(
        "--iterations", type=int, default=None, help="learned methods (default the checkpoint's)"
    )
    parser.add_argument(
        "--classical-iterations", type=int, default=None, help="default 4 × --iterations"
    )
    parser.add_argument("--batch-size", type=int, default=None, help="default the config's")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    parser.add_argument(
        "--classical",
        nargs="+",
        choices=list(CLASSICAL),
        default=list(CLASSICAL),
        help="the classical methods to run (default all)",
    )
    parser.add_argument("--out", type=Path, default=Path("outputs/time_to_accuracy"))
    args = parser.parse_args(argv)
    for name in ("iterations", "classical_iterations", "batch_size", "threads"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be at least 1")
    if args.device == "cuda" and not torch.cuda.is_available():
        parser.error("--device cuda: no CUDA device")
    return args


if __name__ == "__main__":
    main()
