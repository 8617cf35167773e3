"""The project's LightningCLI: run folders, loggers and checkpoints under
``trainer.default_root_dir``, the ablation switches' aliases, OmegaConf interpolation in configs,
and the checks that refuse a bad command before any work.

``cli.py`` hands it every command that is not one of its own (``fit``, ``validate``, ``test``,
``predict``); tests build it with ``transposer_cli()(args=[...], run=False)``.
"""

from __future__ import annotations

import sys
from pathlib import Path

from app.cli_aliases import resolve_aliases
from app.run_folders import (
    UsageError,
    as_list,
    check_data_source,
    check_scan2cad_paths,
    is_rank_zero,
    prepare_run_folder,
)
from app.subcommand_checks import check_subcommand


def transposer_cli() -> type:
    from lightning.pytorch.cli import LightningCLI

    from app.run_config import RunConfigCallback

    class _TransPoserCLI(LightningCLI):
        """LightningCLI whose loggers and checkpoints go under ``trainer.default_root_dir`` unless a
        config says otherwise (``save_dir`` of loggers, ``dirpath`` of ModelCheckpoint:
        ``<root>/checkpoints``), and whose run folders hold one run each
        (:func:`prepare_run_folder`; ``--overwrite true`` starts over). ``config.yaml`` is the fit's
        config; ``test``/``validate``/``predict`` save theirs beside it as
        ``config_<subcommand>.yaml`` (rewritten by each run), so a run folder can be fit then
        tested. A fit that fails before its first checkpoint or validation record takes its
        ``config.yaml`` back (:class:`RunConfigCallback`), so a refusal in a module's setup leaves
        the folder free for the corrected run."""

        def __init__(self, *args, **kwargs):
            # ${...} interpolation and resolvers such as oc.env
            omegaconf = {"parser_mode": "omegaconf"}
            kwargs.setdefault(
                "parser_kwargs", {**omegaconf, **{name: omegaconf for name in self.subcommands()}}
            )
            kwargs.setdefault("save_config_callback", RunConfigCallback)
            super().__init__(*args, save_config_kwargs={"overwrite": True}, **kwargs)

        def add_arguments_to_parser(self, parser) -> None:
            parser.add_argument(
                "--run_name",
                type=str | None,
                default=None,
                help="names this command's Weights & Biases run <run_name>-<subcommand> (e.g. "
                "no_decoder-seed1-fit; "
                "default: the logger's own name). Every fit, validate, test or predict is its own "
                "wandb run.",
            )
            parser.add_argument(
                "--run_group",
                type=str | None,
                default=None,
                help="the wandb group of this command's run (e.g. the sweep folder), so a sweep's "
                "runs appear together",
            )
            parser.add_argument(
                "--overwrite",
                type=bool,
                default=False,
                help="fit only: start over in a trainer.default_root_dir that holds another run, "
                "deleting its "
                "checkpoints, summary/, predictions/ and config*.yaml (without it such a fit is "
                "refused; "
                "--ckpt_path <root>/checkpoints/last.ckpt resumes instead). Saved as false in "
                "config.yaml.",
            )

        def parse_arguments(self, parser, args) -> None:
            """The ablation switches' aliases resolved (:func:`resolve_aliases`) before LightningCLI
            parses."""
            # a dict or Namespace: no command-line spellings
            if args is not None and not isinstance(args, list):
                super().parse_arguments(parser, args)
                return
            try:
                resolved = resolve_aliases(sys.argv[1:] if args is None else list(args))
            except ValueError as error:
                parser.error(str(error))
            self.config = parser.parse_args(resolved)

        def before_fit(self) -> None:
            """Every fit checkpoints the random states, so a resumed run repeats the uninterrupted
            one."""
            from app.random_state import RandomStateCheckpoint

            self.trainer.callbacks.append(RandomStateCheckpoint())

        def before_instantiate_classes(self) -> None:
            config = self.config[self.subcommand] if self.subcommand else self.config
            trainer = config["trainer"]
            root = Path(trainer["default_root_dir"] or ".")
            for logger in as_list(trainer.get("logger")):
                init_args = getattr(logger, "init_args", None)
                if (
                    init_args is not None
                    and "save_dir" in init_args
                    and init_args["save_dir"] in (None, ".")
                ):
                    init_args["save_dir"] = str(root)
                if getattr(logger, "class_path", "").endswith("WandbLogger"):
                    name_wandb_run(
                        logger, config.get("run_name"), config.get("run_group"), self.subcommand
                    )
            for callback in as_list(trainer.get("callbacks")):
                init_args = getattr(callback, "init_args", None)
                if (
                    callback.class_path.endswith("ModelCheckpoint")
                    and init_args.get("dirpath") is None
                ):
                    init_args["dirpath"] = str(root / "checkpoints")
            check_data_source(config.get("data"))
            check_scan2cad_paths(config.get("model"), config.get("data"))
            check_subcommand(config["model"]["class_path"], self.subcommand)
            overwrite = bool(config.get("overwrite", False))
            config["overwrite"] = (
                False  # never saved as true: a saved config re-run must not delete anything
            )
            if overwrite and self.subcommand != "fit":
                raise UsageError(
                    "--overwrite applies to fit only (got it with "
                    f"{self.subcommand or 'no subcommand'})"
                )
            if self.subcommand not in (None, "fit"):
                self.save_config_kwargs = {
                    **self.save_config_kwargs,
                    "config_filename": f"config_{self.subcommand}.yaml",
                }
            if self.subcommand == "fit" and is_rank_zero():
                prepare_run_folder(trainer, config.get("ckpt_path"), overwrite)

    return _TransPoserCLI


def name_wandb_run(
    logger, run_name: str | None, run_group: str | None, subcommand: str | None
) -> None:
    """Set a WandbLogger config's run name to ``<run_name>-<subcommand>`` and its wandb ``group``
    and ``job_type`` (passed to ``wandb.init`` through the logger's ``dict_kwargs``); None leaves
    them alone."""
    if run_name is not None:
        logger.init_args["name"] = f"{run_name}-{subcommand}" if subcommand else run_name
    extra = dict(getattr(logger, "dict_kwargs", None) or {})
    if run_group is not None:
        extra["group"] = run_group
    if subcommand is not None:
        extra.setdefault("job_type", subcommand)
    logger["dict_kwargs"] = extra


def finish_wandb_run() -> None:
    """End the process's active wandb run, if any: the next command in the same process (``demo``, a
    sweep) starts its own run instead of logging into this one."""
    wandb = sys.modules.get("wandb")
    if wandb is not None and getattr(wandb, "run", None) is not None:
        wandb.finish()
