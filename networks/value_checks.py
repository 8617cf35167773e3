"""One switch for the value checks inside the per-iteration path (a network's inputs finite, every
sample with a view): each reads a value back from the device, every iteration, although the
observations were checked once where they entered (:mod:`estimation.observation_checks`). Off by
default; on with the environment variable ``TRANSPOSER_VALUE_CHECKS=1`` (the test suite sets it,
``tests/conftest.py``). Shape checks always run, and the estimate after every update is always
checked once (:func:`estimation.guards.guarded`), so a NaN is never silent: with the switch off it
is reported one step later, naming the iteration instead of the input.
"""

from __future__ import annotations

import os

VARIABLE = "TRANSPOSER_VALUE_CHECKS"


def value_checks_enabled() -> bool:
    """Whether ``TRANSPOSER_VALUE_CHECKS`` is ``1`` (read each call: a test or a debugging session
    may set it)."""
    return os.environ.get(VARIABLE) == "1"
