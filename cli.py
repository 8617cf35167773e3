"""Command-line entry point.

    python cli.py demo --out outputs/demo        # the embedded dataset, rendered: a contact sheet
    python cli.py fit --config configs/....yaml  # LightningCLI subcommands: fit, validate, test, predict

Extra subcommands (``demo``) are plain functions whose signatures jsonargparse turns into options; every
other command goes to LightningCLI with OmegaConf interpolation in configs.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import shapes.rendering  # noqa: F401  (selects the EGL platform before anything imports PyOpenGL)

DEEPDDF_DEMO_CONFIG = Path(__file__).with_name("configs") / "deepddf_tiny.yaml"


def demo(out: Path = Path("outputs/demo"), instances: int = 6, size: int = 160, seed: int = 0,
         train: bool = True, epochs: int | None = None) -> Path:
    """The main job on the embedded data: the dataset's contact sheet, then the tiny DeepDDF trained on the
    procedural chairs and tested (shape inference + Chamfer).

    Args:
        out: output folder: ``contact_sheet.png`` and ``instances.json``; the DeepDDF run in
            ``deepddf_tiny/`` (checkpoints, ``summary/`` with depth/normal images, the latent PCA plot and
            ``test_chamfer.json``, reconstructions as PLY, wandb offline logs).
        instances: instances per category on the contact sheet. size: its image size in pixels.
        seed: dataset seed.
        train: False stops after the contact sheet.
        epochs: override the tiny config's ``max_epochs``.

    Returns:
        The path of the contact sheet.
    """
    from shapes.contact_sheet import render_showcase, write_contact_sheet
    from shapes.furniture import CATEGORIES, generate

    out = Path(out)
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
        run = out / "deepddf_tiny"
        common = ["--config", str(DEEPDDF_DEMO_CONFIG), f"--trainer.default_root_dir={run}"]
        main(["fit", *common, *([f"--trainer.max_epochs={epochs}"] if epochs is not None else [])])
        main(["test", *common, f"--ckpt_path={run / 'checkpoints' / 'last.ckpt'}"])
        print(f"DeepDDF run: {run}; images and test_chamfer.json in {run / 'summary'}")
    return sheet


EXTRA_COMMANDS = {"demo": demo}


def _as_list(value) -> list:
    if value is None or isinstance(value, bool):
        return []
    return list(value) if isinstance(value, list) else [value]


def _cli_class():
    from lightning.pytorch.cli import LightningCLI

    class _TransPoserCLI(LightningCLI):
        """LightningCLI whose loggers and checkpoints go under ``trainer.default_root_dir`` unless a config
        says otherwise (``save_dir`` of loggers, ``dirpath`` of ModelCheckpoint: ``<root>/checkpoints``), and
        which may rewrite its ``config.yaml`` when a run folder is reused (fit, then test)."""

        def __init__(self, *args, **kwargs):
            omegaconf = {"parser_mode": "omegaconf"}  # ${...} interpolation and resolvers such as oc.env
            kwargs.setdefault("parser_kwargs", {**omegaconf, **{name: omegaconf for name in self.subcommands()}})
            super().__init__(*args, save_config_kwargs={"overwrite": True}, **kwargs)

        def before_instantiate_classes(self) -> None:
            config = self.config[self.subcommand] if self.subcommand else self.config
            trainer = config["trainer"]
            root = Path(trainer["default_root_dir"] or ".")
            for logger in _as_list(trainer.get("logger")):
                init_args = getattr(logger, "init_args", None)
                if init_args is not None and "save_dir" in init_args and init_args["save_dir"] in (None, "."):
                    init_args["save_dir"] = str(root)
            for callback in _as_list(trainer.get("callbacks")):
                init_args = getattr(callback, "init_args", None)
                if callback.class_path.endswith("ModelCheckpoint") and init_args.get("dirpath") is None:
                    init_args["dirpath"] = str(root / "checkpoints")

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
    main()
