"""Which ``cli.py`` subcommands a LightningModule can run, checked before anything is built.

``fit``, ``validate``, ``test`` and ``predict`` need the module to define ``training_step``,
``validation_step``, ``test_step`` and ``predict_step``. Without this check Lightning stops with a
``MisconfigurationException`` traceback after the trainer and the data are built; here the command
is refused at once, naming the module and what it supports (e.g. ``DeepSDFModule``: fit and
validate, its testing is ``benchmarks/shape_reconstruction.py``; ``ClassicalModule``: test and
predict, it has nothing to train).
"""

from __future__ import annotations

from importlib import import_module

from app.run_folders import UsageError

STEPS = {
    "fit": "training_step",
    "validate": "validation_step",
    "test": "test_step",
    "predict": "predict_step",
}
"""The step each subcommand calls."""


def supported_subcommands(module_class: type) -> list[str]:
    """Each subcommand of :data:`STEPS` whose step ``module_class`` overrides."""
    from lightning.pytorch import LightningModule

    return [
        name
        for name, step in STEPS.items()
        if getattr(module_class, step) is not getattr(LightningModule, step)
    ]


def check_subcommand(class_path: str, subcommand: str | None) -> None:
    """Raise :class:`UsageError` if the module at ``class_path`` cannot run ``subcommand`` (module
    docstring)."""
    if subcommand not in STEPS:
        return
    module_name, _, class_name = class_path.rpartition(".")
    supported = supported_subcommands(getattr(import_module(module_name), class_name))
    if subcommand not in supported:
        raise UsageError(
            f"{class_name} defines no {STEPS[subcommand]}(), so `{subcommand}` cannot run it; it "
            f"supports {', '.join(supported)} (model.class_path {class_path})"
        )
