"""Markdown tables, the one helper every report and benchmark table is built with."""

from __future__ import annotations

from collections.abc import Iterable, Sequence


def markdown_table(header: Sequence[str], rows: Iterable[Sequence[object]], align: str = "") -> str:
    """A Markdown table: the ``header`` cells, the separator, one line per row of cells (each cell's
    ``str``), ending in a newline. ``align`` gives a column's alignment by its letter (``l``
    left, the default for columns it does not reach; ``r`` right).

    Example:
        >>> rows = [["0°", "5.0"], ["90°", "4.1"]]
        >>> print(markdown_table(["start", "median R (°)"], rows), end="")
        | start | median R (°) |
        |---|---|
        | 0° | 5.0 |
        | 90° | 4.1 |
        >>> print(markdown_table(["class", "accuracy"], [["chair", "51.2 %"]], align="lr"), end="")
        | class | accuracy |
        |---|---:|
        | chair | 51.2 % |
    """
    if set(align) - {"l", "r"}:
        raise ValueError(f"align: one letter per column, l or r; got {align!r}")
    rules = [
        "---:" if column < len(align) and align[column] == "r" else "---"
        for column in range(len(header))
    ]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(rules) + "|"]
    lines += ["| " + " | ".join(str(cell) for cell in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"
