"""Markdown tables, the one helper every report and benchmark table is built with."""

from __future__ import annotations

from collections.abc import Iterable, Sequence


def markdown_table(header: Sequence[str], rows: Iterable[Sequence[object]]) -> str:
    """A Markdown table: the ``header`` cells, the separator, one line per row of cells (each cell's
    ``str``), ending in a newline.

    Example:
        >>> rows = [["0°", "5.0"], ["90°", "4.1"]]
        >>> print(markdown_table(["start", "median R (°)"], rows), end="")
        | start | median R (°) |
        |---|---|
        | 0° | 5.0 |
        | 90° | 4.1 |
    """
    lines = ["| " + " | ".join(header) + " |", "|---" * len(header) + "|"]
    lines += ["| " + " | ".join(str(cell) for cell in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"
