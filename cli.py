"""Command-line entry point.

    python cli.py demo --out outputs/demo        # the main job: contact sheet, tiny DeepDDF, tiny TransPoser
    python cli.py ablation_sweep --config configs/transposer_tiny.yaml   # Table 3 and the B.6 ablations, one category
    python cli.py predict_folder --checkpoint C --folder F --out O   # one object from a folder of depth frames
    python cli.py fit --config configs/....yaml  # LightningCLI subcommands: fit, validate, test, predict

Extra subcommands (``demo``, ``ablation_sweep``, ``predict_folder``) are plain functions whose signatures
jsonargparse turns into options; every other command goes to LightningCLI with OmegaConf interpolation in configs.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import shapes.rendering  # noqa: F401  (selects the EGL platform before anything imports PyOpenGL)
from lightning_modules.folder_prediction import predict_folder
from lightning_modules.run_folders import (
    RunFolderInUse,
    UsageError,
    as_list,
    check_data_source,
    is_rank_zero,
    prepare_run_folder,
    run_evidence,
)

CONFIG_DIR = Path(__file__).resolve().with_name("configs")
"""The configs shipped with the package (found from here, not from the working directory)."""
DEEPDDF_DEMO_CONFIG = CONFIG_DIR / "deepddf_tiny.yaml"
TRANSPOSER_DEMO_CONFIG = CONFIG_DIR / "transposer_tiny.yaml"


def demo(out: Path = Path("outputs/demo"), instances: int = 6, size: int = 160, seed: int = 0,
         train: bool = True, deepddf_epochs: int | None = None, transposer_epochs: int | None = None,
         overwrite: bool = False) -> Path:
    """The main job on the embedded data: the dataset's contact sheet, then the whole pipeline on the
    procedural chairs: the tiny DeepDDF trained and tested (shape inference + Chamfer), then the tiny
    TransPoser trained on its latents and tested (per-iteration errors and the convergence plot).

    Args:
        out: output folder: ``contact_sheet.png`` and ``instances.json``; the DeepDDF run in
            ``deepddf_tiny/`` (checkpoints, ``summary/`` with depth/normal images, the latent PCA plot and
            ``test_chamfer.json``, reconstructions as PLY, wandb offline logs); the TransPoser run in
            ``transposer_tiny/`` (checkpoints, ``summary/`` with ``test_convergence.{md,png}``,
            ``test_errors.json``, ``test_attended_views.png``, ``val_history.jsonl``, wandb offline logs).
        instances: instances per category on the contact sheet. size: its image size in pixels.
        seed: dataset seed.
        train: False stops after the contact sheet.
        deepddf_epochs, transposer_epochs: override the tiny configs' ``max_epochs``.
        overwrite: start over where ``deepddf_tiny/`` or ``transposer_tiny/`` holds an earlier run (deleting
            its checkpoints and summary); without it such a demo is refused before anything runs.

    Returns:
        The path of the contact sheet.
    """
    from shapes.contact_sheet import render_showcase, write_contact_sheet
    from shapes.furniture import CATEGORIES, generate

    out = Path(out)
    if train:
        _check_run_folders([out / "deepddf_tiny", out / "transposer_tiny"], overwrite, "demo")
    out.mkdir(parents=True, exist_ok=True)
    rows, records = [], []
    for category in CATEGORIES:
        items = [generate(category, index, seed) for index in range(instances)]
        rows.append((category, [render_showcase(item.mesh(), size) for item in items]))
        records += [{"key": i.key, "synset_id": i.synset_id, "symmetry": i.symmetry, "params": dict(i.params)}
                    for i in items]
    sheet = write_contact_sheet(rows, out / "contact_sheet.png")
    (out / "instances.json").write_text(json.dumps(records, indent=1))
    print(f"wrote {sheet} and {out / 'instances.json'} ({len(records)} instances)")
    if train:
        deepddf = _fit_and_test(DEEPDDF_DEMO_CONFIG, out / "deepddf_tiny", deepddf_epochs, overwrite=overwrite)
        print(f"DeepDDF: {deepddf}; images and test_chamfer.json in {out / 'deepddf_tiny' / 'summary'}")
        transposer = _fit_and_test(TRANSPOSER_DEMO_CONFIG, out / "transposer_tiny", transposer_epochs,
                                   f"--model.init_args.deepddf_checkpoint={deepddf}", overwrite=overwrite)
        print(f"TransPoser: {transposer}; per-iteration test errors (0 = the initial estimate):\n")
        print((out / "transposer_tiny" / "summary" / "test_convergence.md").read_text())
    return sheet


def _check_run_folders(runs: list[Path], overwrite: bool, command: str) -> None:
    """Refuse (:class:`RunFolderInUse`) before anything runs when one of ``runs`` holds a run, unless
    ``overwrite`` (then each fit clears its folder)."""
    used = [run for run in runs if run_evidence(run, [run / "checkpoints"])]
    if used and not overwrite:
        raise RunFolderInUse(
            f"{', '.join(map(str, used))} already hold{'s' if len(used) == 1 else ''} a run: pass --overwrite true "
            f"to {command} to start over (deletes the checkpoints, summary/, predictions/ and config*.yaml there), "
            f"or choose another --out")


def _fit_and_test(config: Path, run: Path, epochs: int | None, *overrides: str, overwrite: bool = False) -> Path:
    """``fit`` then ``test`` of ``config`` in the run folder ``run``; returns the tested checkpoint: the one
    with the best validation score (the paper: "the one with the minimum validation loss";
    ``best-epoch=N.ckpt``) or, when no validation ran, ``last.ckpt``. ``overwrite``: the fit starts over
    where ``run`` holds an earlier run."""
    common = ["--config", str(config), *overrides, f"--trainer.default_root_dir={run}"]
    main(["fit", *common, *([f"--trainer.max_epochs={epochs}"] if epochs is not None else []),
          *(["--overwrite=true"] if overwrite else [])])
    best = sorted((run / "checkpoints").glob("best-*.ckpt"), key=lambda path: path.stat().st_mtime)
    checkpoint = best[-1] if best else run / "checkpoints" / "last.ckpt"
    main(["test", *common, f"--ckpt_path={checkpoint}"])
    return checkpoint


def ablation_names(folder: Path = CONFIG_DIR / "ablations") -> dict[str, str]:
    """``{variant: table name}``: ``transposer`` (the full model), then every ``<variant>.yaml`` of ``folder``,
    named by its first line, ``# <table name> — <description>``."""
    names = {"transposer": "TransPoser"}
    for path in sorted(folder.glob("*.yaml")):
        first = path.read_text().splitlines()[0] if path.read_text().strip() else ""
        if not first.startswith("# ") or " — " not in first:
            raise ValueError(f"{path}: the first line must be '# <table name> — <description>', got {first!r}")
        names[path.stem] = first[2:].split(" — ", 1)[0].strip()
    return names


ABLATION_NAMES = ablation_names()
ABLATIONS = tuple(ABLATION_NAMES)


def ablation_sweep(config: Path = TRANSPOSER_DEMO_CONFIG, out: Path = Path("outputs/ablations"),
                   variants: tuple[str, ...] = ABLATIONS, epochs: int | None = None,
                   overrides: tuple[str, ...] = (), overwrite: bool = False) -> Path:
    """Train and test every TransPoser variant on the same data, budget and seed; write the ablation table.

    Each variant is ``config`` plus ``configs/ablations/<variant>.yaml`` (none for ``transposer``), run in
    ``out/<variant>/`` and tested with its best validation checkpoint. The table (``out/ablation_table.md``,
    the layout of the paper's Table 3: T = translation MSE ×10⁻², R = Riemannian distance ×10⁻¹, S = Chamfer
    ×10⁻³ after the last iteration) lists each run's config files, the tested checkpoint and the wandb runs
    of its fit and test.

    Args:
        config: the base TransPoser config (its trainer settings are every variant's budget).
        out: the sweep folder. variants: a subset of the ablations. epochs: override ``max_epochs``.
        overrides: more command-line arguments for every run, e.g. ``--model.init_args.deepddf_checkpoint=…``.
        overwrite: start over in variant folders that hold an earlier run (deleting their checkpoints and
            summaries); without it such a sweep is refused before the first variant runs.
    """
    out = Path(out)
    rows = []
    for variant in variants:
        if variant not in ABLATIONS:
            raise ValueError(f"unknown variant {variant!r}; expected some of {ABLATIONS}")
    _check_run_folders([out / variant for variant in variants], overwrite, "ablation_sweep")
    for variant in variants:
        ablation = [] if variant == "transposer" else [str(CONFIG_DIR / "ablations" / f"{variant}.yaml")]
        configs = [str(config), *ablation]
        run = out / variant
        checkpoint = _fit_and_test(Path(config), run, epochs, *[a for c in configs[1:] for a in ("--config", c)],
                                   *overrides, overwrite=overwrite)
        report = json.loads((run / "summary" / "test_errors.json").read_text())
        wandb_runs = [path.name.rsplit("-", 1)[-1] for path in sorted((run / "wandb").glob("offline-run-*"))]
        rows.append((variant, report, configs, checkpoint.name, " / ".join(wandb_runs[-2:]) or "-"))
    category = rows[0][1]["category"] if rows else "?"
    lines = [f"| Model | {category} T | {category} R | {category} S | configs | checkpoint | wandb runs (fit / test) |",
             "|---" * 7 + "|"]
    for variant, report, configs, checkpoint, wandb_runs in rows:
        errors = {m: values[-1] for m, values in report["per_iteration"].items()}
        lines.append(f"| {ABLATION_NAMES[variant]} | {errors['T']:.2f} | {errors['R']:.2f} | {errors['S']:.2f} | "
                     f"{' + '.join(configs)} | {checkpoint} | {wandb_runs} |")
    if rows:
        initial = {m: values[0] for m, values in rows[0][1]["per_iteration"].items()}
        lines.append(f"| (initial estimate) | {initial['T']:.2f} | {initial['R']:.2f} | {initial['S']:.2f} | | | |")
    table = out / "ablation_table.md"
    out.mkdir(parents=True, exist_ok=True)
    table.write_text("\n".join(lines) + "\n")
    print(table.read_text())
    return table


EXTRA_COMMANDS = {"demo": demo, "ablation_sweep": ablation_sweep, "predict_folder": predict_folder}

ABLATION_SWITCHES = ("use_decoder", "use_nocs", "use_camera_pe", "use_current_view_token")
"""TransPoser's ablation switches: set in ``model.init_args.network`` (:class:`TransPoserConfig`), the one
place they live; ``--model.<switch>`` and ``--model.init_args.<switch>`` are accepted as aliases."""


def resolve_aliases(argv: list[str]) -> list[str]:
    """``argv`` with every alias of an ablation switch (``--model.use_decoder false``,
    ``--model.init_args.use_decoder=false``) rewritten to ``--model.init_args.network.use_decoder``.

    Raises:
        ValueError: when one switch is given twice with different values, in any spelling, e.g.
            ``--model.use_decoder false --model.init_args.network.use_decoder true`` (the CLI reports it as a
            usage error).
    """
    canonical = {f"--model.{p}{name}": f"--model.init_args.network.{name}" for name in ABLATION_SWITCHES
                 for p in ("", "init_args.", "init_args.network.")}
    out, seen, index = [], {}, 0
    while index < len(argv):
        token = argv[index]
        key, has_value, value = token.partition("=")
        if key not in canonical:
            out.append(token)
            index += 1
            continue
        if not has_value:
            if index + 1 >= len(argv):
                raise ValueError(f"{key} needs a value (true or false)")
            value, index = argv[index + 1], index + 1
        target = canonical[key]
        normalised = value.strip().lower()
        if target in seen and seen[target][1] != normalised:
            raise ValueError(f"conflicting values for {target}: {seen[target][0]} {seen[target][1]} and "
                             f"{key} {value}")
        seen[target] = (key, normalised)
        out.append(f"{target}={value}")
        index += 1
    return out



def _cli_class():
    from lightning.pytorch.cli import LightningCLI

    class _TransPoserCLI(LightningCLI):
        """LightningCLI whose loggers and checkpoints go under ``trainer.default_root_dir`` unless a config
        says otherwise (``save_dir`` of loggers, ``dirpath`` of ModelCheckpoint: ``<root>/checkpoints``), and
        whose run folders hold one run each (:func:`prepare_run_folder`; ``--overwrite true`` starts over).
        ``config.yaml`` is the fit's config; ``test``/``validate``/``predict`` save theirs beside it as
        ``config_<subcommand>.yaml`` (rewritten by each run), so a run folder can be fit then tested."""

        def __init__(self, *args, **kwargs):
            omegaconf = {"parser_mode": "omegaconf"}  # ${...} interpolation and resolvers such as oc.env
            kwargs.setdefault("parser_kwargs", {**omegaconf, **{name: omegaconf for name in self.subcommands()}})
            super().__init__(*args, save_config_kwargs={"overwrite": True}, **kwargs)

        def add_arguments_to_parser(self, parser) -> None:
            parser.add_argument(
                "--overwrite", type=bool, default=False,
                help="fit only: start over in a trainer.default_root_dir that holds another run, deleting its "
                     "checkpoints, summary/, predictions/ and config*.yaml (without it such a fit is refused; "
                     "--ckpt_path <root>/checkpoints/last.ckpt resumes instead). Saved as false in config.yaml.")

        def parse_arguments(self, parser, args) -> None:
            """The ablation switches' aliases resolved (:func:`resolve_aliases`) before LightningCLI parses."""
            if args is not None and not isinstance(args, list):  # a dict or Namespace: no command-line spellings
                super().parse_arguments(parser, args)
                return
            try:
                resolved = resolve_aliases(sys.argv[1:] if args is None else list(args))
            except ValueError as error:
                parser.error(str(error))
            self.config = parser.parse_args(resolved)

        def before_instantiate_classes(self) -> None:
            config = self.config[self.subcommand] if self.subcommand else self.config
            trainer = config["trainer"]
            root = Path(trainer["default_root_dir"] or ".")
            for logger in as_list(trainer.get("logger")):
                init_args = getattr(logger, "init_args", None)
                if init_args is not None and "save_dir" in init_args and init_args["save_dir"] in (None, "."):
                    init_args["save_dir"] = str(root)
            for callback in as_list(trainer.get("callbacks")):
                init_args = getattr(callback, "init_args", None)
                if callback.class_path.endswith("ModelCheckpoint") and init_args.get("dirpath") is None:
                    init_args["dirpath"] = str(root / "checkpoints")
            check_data_source(config.get("data"))
            overwrite = bool(config.get("overwrite", False))
            config["overwrite"] = False  # never saved as true: a saved config re-run must not delete anything
            if overwrite and self.subcommand != "fit":
                raise UsageError(f"--overwrite applies to fit only (got it with {self.subcommand or 'no subcommand'})")
            if self.subcommand not in (None, "fit"):
                self.save_config_kwargs = {**self.save_config_kwargs,
                                           "config_filename": f"config_{self.subcommand}.yaml"}
            if self.subcommand == "fit" and is_rank_zero():
                prepare_run_folder(trainer, config.get("ckpt_path"), overwrite)

    return _TransPoserCLI


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] in EXTRA_COMMANDS:
        from jsonargparse import CLI

        CLI(EXTRA_COMMANDS[argv[0]], args=argv[1:])
        return
    _cli_class()(
        subclass_mode_model=True,
        subclass_mode_data=True,
        args=argv,
    )


if __name__ == "__main__":
    try:
        main()
    except UsageError as error:
        sys.exit(f"error: {error}")
