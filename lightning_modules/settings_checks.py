"""Checks of a module's numeric settings at construction, so a bad value stops the run before
anything is built, naming the setting (a negative learning rate otherwise trains uphill and is saved
in the checkpoint)."""

from __future__ import annotations

import math


def check_learning_rates(**rates: float) -> None:
    """Refuse any of ``rates`` (name → value) that is not a finite positive number, naming it.

    Example:
        >>> check_learning_rates(lr=1e-4)
        >>> check_learning_rates(lr=-1e-3)
        Traceback (most recent call last):
        ...
        ValueError: lr must be a positive, finite learning rate, got -0.001
    """
    for name, value in rates.items():
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a positive, finite learning rate, got {value}")


def check_per_iteration_strategy(strategy, stage: str) -> None:
    """Refuse plain DDP for a fit that steps the optimiser after every iteration (TransPoser's): the
    first iteration uses no decoder-token projection, so some parameters get no gradient in a
    step."""
    from lightning.pytorch.strategies import DDPStrategy

    if (
        stage == "fit"
        and isinstance(strategy, DDPStrategy)
        and not getattr(strategy, "_ddp_kwargs", {}).get("find_unused_parameters", False)
    ):
        raise ValueError(
            "TransPoser steps the optimiser after every iteration, and the first iteration uses "
            "no decoder-token projection: train it with "
            "--trainer.strategy=ddp_find_unused_parameters_true (validate, test and predict run "
            "with plain ddp)"
        )
