"""Deterministic train/val/test splits by instance.

An instance's split depends only on its key (e.g. ``"shapenet/03001627/<model_id>"`` or
``"procedural/chair/00042/seed0"``) and the fractions, never on which other instances are present,
so a split stays the same when a dataset grows or is listed in another order.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable

SPLITS = ("train", "val", "test")
DEFAULT_FRACTIONS = (0.8, 0.1, 0.1)


def _unit_interval(key: str, salt: str) -> float:
    digest = hashlib.sha256(f"{salt}\0{key}".encode()).digest()
    return int.from_bytes(digest[:8], "big") / 2.0**64


def split_of(
    key: str, fractions: tuple[float, float, float] = DEFAULT_FRACTIONS, salt: str = "splits-v1"
) -> str:
    """The split (``"train"``, ``"val"`` or ``"test"``) of the instance ``key``.

    Raises:
        ValueError: if the fractions are negative or do not sum to 1.
    """
    if len(fractions) != 3 or min(fractions) < 0 or abs(sum(fractions) - 1.0) > 1e-9:
        raise ValueError(
            f"split fractions must be three non-negative numbers summing to 1, got {fractions}"
        )
    value = _unit_interval(key, salt)
    if value < fractions[0]:
        return "train"
    if value < fractions[0] + fractions[1]:
        return "val"
    return "test"


def select_split(
    keys: Iterable[str],
    split: str,
    fractions: tuple[float, float, float] = DEFAULT_FRACTIONS,
    salt: str = "splits-v1",
) -> list[str]:
    """The keys that fall in ``split``, in their given order."""
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; expected one of {SPLITS}")
    return [key for key in keys if split_of(key, fractions, salt) == split]
