"""Command-line entry point.

    python cli.py demo --out outputs/demo        # the main job: the shipped tiny models tested, in
    one report python cli.py ablation_sweep --config configs/transposer_tiny.yaml   # Table 3 and
    the B.6 ablations, one category python cli.py predict_folder --checkpoint C --folder F --out O
    # one object from a folder of depth frames python cli.py fit --config configs/....yaml  #
    LightningCLI subcommands: fit, validate, test, predict

Extra subcommands (``demo``, ``ablation_sweep``, ``predict_folder``) are plain functions whose
signatures jsonargparse turns into options; every other command goes to LightningCLI with OmegaConf
interpolation in configs.
"""

from __future__ import annotations

import signal
import sys
from pathlib import Path
from typing import Literal

import shapes.rendering  # noqa: F401  (selects the EGL platform before anything imports PyOpenGL)
from app.demo_stages import (
    data_overrides,
    remove_earlier_report,
    shipped_provenance,
    shipped_weights,
    stage,
    trajectory_figures,
    write_contact_sheet,
)
from app.folder_prediction import command_line, predict_folder
from app.lightning_cli import finish_wandb_run, transposer_cli
from app.run_folders import RunFolderInUse, UsageError, run_evidence
from app.sweep_outputs import KNOWN_SHAPES, write_ablation_table, write_slurm_array

CONFIG_DIR = Path(__file__).resolve().with_name("configs")
"""The configs shipped with the package (found from here, not from the working directory)."""
DEEPDDF_DEMO_CONFIG = CONFIG_DIR / "deepddf_tiny.yaml"
TRANSPOSER_DEMO_CONFIG = CONFIG_DIR / "transposer_tiny.yaml"
TRANSPOSER_RECIPE = CONFIG_DIR / "recipes" / "bounded_starts.yaml"
"""The training recipe of the shipped TransPoser and baseline, added to their config for ``fit``
only (their tests start from the config's Haar-uniform rotation)."""


SHIPPED_WEIGHTS = {
    "deepddf": "deepddf_tiny.ckpt",
    "transposer": "transposer_tiny.ckpt",
    "baseline": "baseline_ma_tiny.ckpt",
}
"""The demo's three models: the file of each in the shipped weights folder (``make reproduce``
writes them)."""
DEMO_CONFIGS = {
    "deepddf": (DEEPDDF_DEMO_CONFIG,),
    "transposer": (TRANSPOSER_DEMO_CONFIG,),
    "baseline": (TRANSPOSER_DEMO_CONFIG, CONFIG_DIR / "ablations" / "baseline_ma.yaml"),
}
"""The configs each of them was trained with and is tested with (the baseline: TransPoser's plus the
ablation)."""
DEMO_METHODS = {"transposer": "TransPoser", "baseline": "Baseline based on Ma et al."}
DEMO_TESTS = {
    "deepddf": (("test", "2 to 4 minutes"), ("validate", "1 to 2 minutes")),
    "transposer": (("test", "2 to 3 minutes"),),
    "baseline": (("test", "2 to 3 minutes"),),
}
"""The shipped demo's Lightning stages per model, ``(subcommand, expected time)`` (the times
measured: docs/benchmarks.md, "The shipped tiny models")."""
DEMO_TRAJECTORIES = 3
"""Test trajectories (of different chairs) shown iteration by iteration in the demo report."""


def demo(
    out: Path = Path("outputs/demo"),
    weights: Path = Path("weights/tiny"),
    train: bool = False,
    instances: int = 6,
    size: int = 160,
    seed: int = 0,
    deepddf_epochs: int | None = None,
    transposer_epochs: int | None = None,
    overwrite: bool = False,
) -> Path:
    """The main job on the embedded data, as a one-page report (``out/report.md``): the dataset's
    contact sheet, then the tiny DeepDDF, the tiny TransPoser and the tiny Ma-et-al. baseline on the
    procedural chairs, by default from the trained weights shipped in ``weights`` (their sha256
    checked first):

    1. the contact sheet (``contact_sheet.png``, ``instances.json``);
    2. ``test`` of the DeepDDF (shape inference from one view per test chair + Chamfer) and
       ``validate`` of it (depth and normal images of training chairs, the latent PCA plot);
    3. ``test`` of TransPoser and of the baseline on the same test trajectories (per-iteration T, R,
       S);
    4. three test trajectories iteration by iteration (observed | DeepDDF at the estimate |
       difference), and the online estimator run frame by frame on one of them, printing each
       frame's estimate and the truth;
    5. the report: the DeepDDF numbers and plots, both methods' per-iteration errors side by side
       and in one convergence plot, the trajectory figures and the online estimates, with each
       stage's measured time.

    Each stage prints a line with its expected time first; the Lightning stages show their progress
    bars.

    Args:
        out: output folder: ``report.md``, ``convergence.png``, ``figures/trajectory_*.png``, the
            contact sheet; the runs in ``deepddf_tiny/``, ``transposer_tiny/``,
            ``baseline_ma_tiny/`` (``summary/`` with the test reports: ``test_chamfer.json`` and
            reconstructions as PLY, ``test_errors.json`` and ``test_convergence.{md,png}``; wandb
            offline logs; with ``train``, the checkpoints).
        weights: the shipped weights: ``deepddf_tiny.ckpt``, ``transposer_tiny.ckpt``,
            ``baseline_ma_tiny.ckpt`` and their ``SHA256SUMS`` (``make reproduce`` makes them); not
            read with ``train``.
        train: train the three models from scratch first (fit + test of each, a few hours on 2 CPU
            cores at the tiny configs' epochs), then report on the checkpoints just trained.
        instances: instances per category on the contact sheet. size: its image size in pixels.
        seed: the contact sheet's dataset seed.
        deepddf_epochs, transposer_epochs: with ``train``, override the tiny configs' ``max_epochs``
            (the transposer one for TransPoser and the baseline).
        overwrite: start over where a run folder holds an earlier run (deleting its checkpoints,
            summary/ and config*.yaml, each just before that run is tested or fitted); without it
            such a demo is refused before anything runs. An earlier ``report.md``,
            ``convergence.png`` and ``figures/`` are deleted before any run changes, so a demo
            killed midway leaves no report pointing at deleted results.

    Returns:
        The path of the report.
    """
    from app.demo_report import comparison_table, read_test_errors, write_demo_report
    from app.run_folders import clear_run

    out, weights = Path(out), Path(weights)
    if size < 16 or instances < 1:
        raise UsageError(
            f"demo: --size must be at least 16 pixels and --instances at least 1, got {size} and "
            f"{instances}"
        )
    runs = {
        "deepddf": out / "deepddf_tiny",
        "transposer": out / "transposer_tiny",
        "baseline": out / "baseline_ma_tiny",
    }
    _check_run_folders(list(runs.values()), overwrite, "demo")
    checkpoints = None if train else shipped_weights(weights, SHIPPED_WEIGHTS)
    remove_earlier_report(out)  # it links to the runs' results, which are replaced from here on
    stages: list[tuple[str, float]] = []
    with stage("contact sheet", "under a minute", stages):
        write_contact_sheet(out, instances, size, seed)
    if train:
        checkpoints = _train_demo_models(runs, deepddf_epochs, transposer_epochs, overwrite, stages)
        provenance = [
            "Trained from scratch by this run (`python cli.py demo --train true`): "
            + ", ".join(f"`{path}`" for path in checkpoints.values())
            + "."
        ]
    else:
        provenance = shipped_provenance(weights, checkpoints)
        for model, subcommands in DEMO_TESTS.items():
            if overwrite:  # no fit runs here to clear it; each run just before its own tests
                clear_run(runs[model], [runs[model] / "checkpoints"])
            for subcommand, expected in subcommands:
                with stage(f"{subcommand} {model} ({checkpoints[model].name})", expected, stages):
                    main(
                        [
                            subcommand,
                            *[a for c in DEMO_CONFIGS[model] for a in ("--config", str(c))],
                            f"--ckpt_path={checkpoints[model]}",
                            f"--trainer.default_root_dir={runs[model]}",
                            f"--run_name={runs[model].name}",
                            *data_overrides(checkpoints[model]),
                        ]
                    )
    with stage(
        f"{DEMO_TRAJECTORIES} test trajectories iteration by iteration, then online",
        "under a minute",
        stages,
    ):
        figures, online = trajectory_figures(
            checkpoints["transposer"], out / "figures", TRANSPOSER_DEMO_CONFIG, DEMO_TRAJECTORIES
        )
    methods = {DEMO_METHODS[model]: runs[model] for model in DEMO_METHODS}
    report = write_demo_report(out, runs["deepddf"], methods, online, figures, provenance, stages)
    print(
        f"\nwrote {report}; per-iteration test errors (0 = the initial estimate; T ×10⁻² m², R "
        "×10⁻¹ rad, S ×10⁻³):\n"
    )
    print(
        comparison_table(
            {name: read_test_errors(run)["per_iteration"] for name, run in methods.items()}
        )
    )
    return report


def _train_demo_models(
    runs: dict[str, Path],
    deepddf_epochs: int | None,
    transposer_epochs: int | None,
    overwrite: bool,
    stages: list[tuple[str, float]],
) -> dict[str, Path]:
    """Fit and test the demo's three models from scratch in ``runs``; returns their tested
    checkpoints."""
    with stage("fit + test DeepDDF", "about 35 minutes at the config's 100 epochs", stages):
        deepddf = _fit_and_test(
            DEEPDDF_DEMO_CONFIG,
            runs["deepddf"],
            deepddf_epochs,
            overwrite=overwrite,
            run_name=runs["deepddf"].name,
        )
    checkpoints = {"deepddf": deepddf}
    for model in DEMO_METHODS:
        with stage(
            f"fit + test {DEMO_METHODS[model]}",
            "about 50 minutes at the config's 30 epochs",
            stages,
        ):
            checkpoints[model] = _fit_and_test(
                DEMO_CONFIGS[model][0],
                runs[model],
                transposer_epochs,
                *[a for c in DEMO_CONFIGS[model][1:] for a in ("--config", str(c))],
                f"--model.init_args.deepddf_checkpoint={deepddf}",
                overwrite=overwrite,
                run_name=runs[model].name,
                fit_only=("--config", str(TRANSPOSER_RECIPE)),
            )
    return checkpoints


def _check_run_folders(
    runs: list[Path], overwrite: bool, command: str, alternative: str = ""
) -> None:
    """Refuse (:class:`RunFolderInUse`) before anything runs when one of ``runs`` holds a run,
    unless ``overwrite`` (then each fit clears its folder); ``alternative``: another way out the
    message names."""
    used = [run for run in runs if run_evidence(run, [run / "checkpoints"])]
    if used and not overwrite:
        raise RunFolderInUse(
            f"{', '.join(map(str, used))} already hold{'s' if len(used) == 1 else ''} a run: pass "
            f"--overwrite true to {command} to start over (deletes the checkpoints, summary/, "
            f"predictions/ and config*.yaml there), {alternative}, or choose another --out"
        )


def _fit_and_test(
    config: Path,
    run: Path,
    epochs: int | None,
    *overrides: str,
    overwrite: bool = False,
    run_name: str | None = None,
    run_group: str | None = None,
    resume: bool = False,
    fit_only: tuple[str, ...] = (),
) -> Path:
    """``fit`` then ``test`` of ``config`` in the run folder ``run``; returns the tested checkpoint
    (:func:`best_checkpoint`). ``overwrite``: the fit starts over where ``run`` holds an earlier
    run; ``resume``: the fit continues from ``run/checkpoints/last.ckpt`` where there is one.
    ``run_name``/``run_group``: the wandb runs are ``<run_name>-fit`` and ``<run_name>-test`` in
    ``run_group`` (``--run_name``, ``--run_group``). ``fit_only``: arguments for the fit and not the
    test (a training recipe)."""
    common = [
        "--config",
        str(config),
        *overrides,
        f"--trainer.default_root_dir={run}",
        *_wandb_naming(run_name, run_group),
    ]
    last = run / "checkpoints" / "last.ckpt"
    continued = [f"--ckpt_path={last}"] if resume and last.is_file() else []
    main(
        [
            "fit",
            *common,
            *fit_only,
            *([f"--trainer.max_epochs={epochs}"] if epochs is not None else []),
            *(["--overwrite=true"] if overwrite else []),
            *continued,
        ]
    )
    checkpoint = best_checkpoint(run)
    main(["test", *common, f"--ckpt_path={checkpoint}"])
    return checkpoint


def _wandb_naming(run_name: str | None, run_group: str | None) -> list[str]:
    return [
        *([f"--run_name={run_name}"] if run_name else []),
        *([f"--run_group={run_group}"] if run_group else []),
    ]


def best_checkpoint(run: Path) -> Path:
    """The checkpoint a run is tested with: the one with the best validation score (the paper: "the
    one with the minimum validation loss"; the newest ``best-epoch=N.ckpt``) or, when no validation
    ran, ``last.ckpt``."""
    best = sorted((run / "checkpoints").glob("best-*.ckpt"), key=lambda path: path.stat().st_mtime)
    return best[-1] if best else run / "checkpoints" / "last.ckpt"


def _sweep_run(
    config: Path,
    run: Path,
    epochs: int | None,
    overrides: list[str],
    overwrite: bool,
    resume: bool,
    known_shapes: bool,
    run_name: str,
    run_group: str,
) -> None:
    """One (variant, seed) of :func:`ablation_sweep`: fit + test, then with ``known_shapes`` a
    second test of the same checkpoint on the validation chairs (``test_instances=val``: DeepDDF
    training shapes TransPoser never trained on) in ``run/known_shapes/``. With ``resume``, what has
    already been written is kept: a run with its test report is not fitted again, and one with its
    known-shape report too is skipped."""
    unseen = run / "summary" / "test_errors.json"
    known = run / KNOWN_SHAPES / "summary" / "test_errors.json"
    if resume and unseen.is_file() and (known.is_file() or not known_shapes):
        print(f"{run}: finished earlier (its test reports exist), kept")
        return
    if resume and unseen.is_file():
        checkpoint = best_checkpoint(run)
    else:
        checkpoint = _fit_and_test(
            config,
            run,
            epochs,
            *overrides,
            overwrite=overwrite,
            run_name=run_name,
            run_group=run_group,
            resume=resume,
        )
    if known_shapes:
        main(
            [
                "test",
                "--config",
                str(config),
                *overrides,
                f"--trainer.default_root_dir={run / KNOWN_SHAPES}",
                "--data.init_args.test_instances=val",
                f"--ckpt_path={checkpoint}",
                *_wandb_naming(f"{run_name}-{KNOWN_SHAPES}", run_group),
            ]
        )


def ablation_names(folder: Path = CONFIG_DIR / "ablations") -> dict[str, str]:
    """``{variant: table name}``: ``transposer`` (the full model), then every ``<variant>.yaml`` of
    ``folder``, named by its first line, ``# <table name> — <description>``."""
    names = {"transposer": "TransPoser"}
    for path in sorted(folder.glob("*.yaml")):
        first = path.read_text().splitlines()[0] if path.read_text().strip() else ""
        if not first.startswith("# ") or " — " not in first:
            raise ValueError(
                f"{path}: the first line must be '# <table name> — <description>', got {first!r}"
            )
        names[path.stem] = first[2:].split(" — ", 1)[0].strip()
    return names


ABLATION_NAMES = ablation_names()
ABLATIONS = tuple(ABLATION_NAMES)


def ablation_sweep(
    config: Path = TRANSPOSER_DEMO_CONFIG,
    out: Path = Path("outputs/ablations"),
    variants: tuple[str, ...] = ABLATIONS,
    seeds: tuple[int, ...] = (0,),
    epochs: int | None = None,
    overrides: tuple[str, ...] = (),
    overwrite: bool = False,
    resume: bool = False,
    known_shapes: bool = False,
    launcher: Literal["local", "slurm", "collect"] = "local",
) -> Path:
    """Train and test every (variant, seed) of TransPoser on the same data and budget; write the
    ablation table.

    Each variant is ``config`` plus ``configs/ablations/<variant>.yaml`` (none for ``transposer``),
    run with ``--seed_everything=<seed>`` (the data, the validation/test trajectories and their
    initial estimates stay the same across seeds) in ``out/<variant>/seed<seed>/`` and tested with
    its best validation checkpoint. Every fit and test is its own wandb run,
    ``<variant>-seed<seed>-fit`` / ``-test``, grouped as ``out``'s name. The table
    (``out/ablation_table.md``, the layout of the paper's Table 3: T = translation MSE ×10⁻², R =
    Riemannian distance ×10⁻¹, S = Chamfer ×10⁻³ after the last iteration; mean ± std over the
    seeds, then the same per iteration) lists each run's configs, tested checkpoints and wandb runs;
    ``ablation_table.json`` holds the numbers.

    Args:
        config: the base TransPoser config (its trainer settings are every variant's budget).
        out: the sweep folder. variants: a subset of the ablations. seeds: training seeds. epochs:
            override ``max_epochs``.
        overrides: more command-line arguments for every run, e.g.
            ``--model.init_args.deepddf_checkpoint=…``.
        overwrite: start over in run folders that hold an earlier run (deleting their checkpoints
            and summaries); without it (and without ``resume``) such a sweep is refused before the
            first run.
        resume: continue an interrupted sweep: runs whose test reports exist are kept, a run with
            ``checkpoints/last.ckpt`` continues its fit from there, the others start.
        known_shapes: also test each run on the validation chairs (DeepDDF training shapes, unseen
            by TransPoser), in ``<run>/known_shapes/``; the table then has a second part with the
            true latents' S (the floor), the part of the gap to it that the last iteration closes,
            and the latent error.
        launcher: ``local`` runs everything here, one run after another, then writes the table;
            ``slurm`` runs nothing and writes ``out/sweep.sbatch``, a SLURM job array with one
            (variant, seed) per task (each task runs this command for its pair), to submit with
            ``sbatch``; ``collect`` writes the table from the finished runs.
    """
    out = Path(out)
    for variant in variants:
        if variant not in ABLATIONS:
            raise UsageError(
                f"ablation_sweep: unknown variant {variant!r} in --variants; expected some of "
                f"{list(ABLATIONS)}"
            )
    if overwrite and resume:
        raise UsageError(
            "ablation_sweep: --overwrite true starts the runs over, --resume true continues them: "
            "pass one of them"
        )
    runs = [
        (variant, seed, out / variant / f"seed{seed}") for variant in variants for seed in seeds
    ]
    if launcher == "slurm":
        return write_slurm_array(
            Path(__file__).resolve(),
            config,
            out,
            runs,
            epochs,
            overrides,
            overwrite,
            resume,
            known_shapes,
        )
    if launcher == "local":
        if not resume:
            _check_run_folders(
                [run for _, _, run in runs],
                overwrite,
                "ablation_sweep",
                ", --resume true to continue it",
            )
        for variant, seed, run in runs:
            ablation = (
                []
                if variant == "transposer"
                else [str(CONFIG_DIR / "ablations" / f"{variant}.yaml")]
            )
            _sweep_run(
                Path(config),
                run,
                epochs,
                [
                    *[a for c in ablation for a in ("--config", c)],
                    f"--seed_everything={seed}",
                    *overrides,
                ],
                overwrite,
                resume,
                known_shapes,
                run_name=f"{variant}-seed{seed}",
                run_group=out.name,
            )
    elif launcher != "collect":
        raise ValueError(f"launcher must be local, slurm or collect, got {launcher!r}")
    return write_ablation_table(config, out, variants, runs, ABLATION_NAMES, known_shapes)


EXTRA_COMMANDS = {"demo": demo, "ablation_sweep": ablation_sweep, "predict_folder": predict_folder}
EXTRA_SPELLINGS = {"predict_folder": command_line}
"""Command-line spellings jsonargparse does not read, rewritten first (``predict_folder --up X Y
Z``)."""


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] in EXTRA_COMMANDS:
        from jsonargparse import CLI

        CLI(EXTRA_COMMANDS[argv[0]], args=EXTRA_SPELLINGS.get(argv[0], list)(argv[1:]))
        return
    try:
        transposer_cli()(
            subclass_mode_model=True,
            subclass_mode_data=True,
            args=argv,
        )
    finally:
        finish_wandb_run()


def exit_on_sigterm(signum: int, frame) -> None:
    """SIGTERM (a job scheduler's time limit, ``timeout``, ``kill``) ends the command at once with
    exit status 128 + 15. Lightning's own handler only flags the signal and stops after the current
    batch, with status 0 — a test batch of a real scan runs for minutes — so it is chained before
    this one (Lightning keeps a handler it finds: its notifier still forwards the signal to DDP
    children first). The last ``last.ckpt`` stays the point to resume from; on SLURM, Lightning's
    requeue on SIGUSR1 saves its ``hpc_ckpt`` before the SIGTERM."""
    raise SystemExit(128 + signum)


if __name__ == "__main__":
    signal.signal(signal.SIGTERM, exit_on_sigterm)
    try:
        main()
    except UsageError as error:
        sys.exit(f"error: {error}")
