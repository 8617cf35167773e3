"""Files written whole or not at all (:func:`atomic_file`): to ``<name>.tmp`` beside the target,
then renamed over it, so a process killed while writing leaves the previous complete file (and at
most a stale ``<name>.tmp``); figures as PNGs the same way."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path


@contextlib.contextmanager
def atomic_file(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` (``<name>.tmp``) to write; on success it replaces
    ``path`` (one rename, after an fsync), on an exception it is removed and ``path`` is left as it
    was. The parent folder is created when missing."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(path.name + ".tmp")
    try:
        yield temporary
        with temporary.open("rb") as stream:
            os.fsync(stream.fileno())
        os.replace(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise


def write_text_atomic(path: str | Path, text: str) -> Path:
    """``Path(path).write_text(text)``, whole or not at all (:func:`atomic_file`)."""
    with atomic_file(path) as temporary:
        temporary.write_text(text)
    return Path(path)


def save_figure_atomic(figure, path: str | Path, **kwargs) -> Path:
    """``figure.savefig(path, **kwargs)`` as a PNG, whole or not at all (:func:`atomic_file`)."""
    with atomic_file(path) as temporary:
        figure.savefig(temporary, format="png", **kwargs)
    return Path(path)


@contextlib.contextmanager
def written_figure(path: str | Path, dpi: int = 100, **figure_settings) -> Iterator:
    """A matplotlib figure (``pyplot.figure(**figure_settings)``, Agg backend) for the block to draw
    into (e.g. ``axes = figure.subplots(1, 3)``); when the block ends the figure is written to
    ``path`` as a PNG (:func:`save_figure_atomic`: whole or not at all) and closed; when it raises,
    closed without writing."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure = plt.figure(**figure_settings)
    try:
        yield figure
        save_figure_atomic(figure, path, dpi=dpi)
    finally:
        plt.close(figure)
