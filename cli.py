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


def demo(out: Path = Path("outputs/demo"), instances: int = 6, size: int = 160, seed: int = 0) -> Path:
    """Generate the embedded procedural dataset and write a contact sheet of rendered depth and normals.

    Args:
        out: output folder; gets ``contact_sheet.png`` and ``instances.json``.
        instances: instances per category (columns of the sheet).
        size: rendered image size in pixels.
        seed: dataset seed.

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
    return sheet


EXTRA_COMMANDS = {"demo": demo}


def _cli_class():
    from lightning.pytorch.cli import LightningCLI

    class _TransPoserCLI(LightningCLI):
        """LightningCLI whose loggers write under ``trainer.default_root_dir`` unless told otherwise."""

        def before_instantiate_classes(self) -> None:
            config = self.config[self.subcommand] if self.subcommand else self.config
            trainer = config["trainer"]
            loggers = trainer.get("logger")
            for logger in loggers if isinstance(loggers, list) else [loggers]:
                init_args = getattr(logger, "init_args", None)
                if init_args is not None and "save_dir" in init_args and init_args["save_dir"] in (None, "."):
                    init_args["save_dir"] = trainer["default_root_dir"] or "."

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
        parser_kwargs={"parser_mode": "omegaconf"},
    )


if __name__ == "__main__":
    main()
