"""The per-category configs, written from the chair's: one source per setting.

``configs/{deepddf,transposer,finetune_scan2cad}_<category>.yaml`` are the chair's file of their
family with every "chair" replaced by the category's name and the paper's per-category settings
(:data:`PAPER_DIFFERENCES`) set; nothing else may differ. They are committed, so every documented
command names one file, and this module writes them::

    python -m app.category_configs          # exit 1, naming each file that differs from its source
    python -m app.category_configs --write  # rewrite them after the chair's file changed

Adding a category: its name in :data:`shapes.furniture.CATEGORIES` (and its Scan2CAD class), its
settings here if the paper gives it any, then ``--write`` (docs/design_notes.md, "How to change
things").
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from shapes.furniture import CATEGORIES

ROOT = Path(__file__).resolve().parents[1]
FAMILIES = ("deepddf", "transposer", "finetune_scan2cad")
"""The config families that have one file per category."""
SOURCE_CATEGORY = "chair"
"""The category whose files the others are written from."""
PAPER_DIFFERENCES: dict[tuple[str, str], dict[str, tuple[str, str]]] = {
    ("deepddf", "table"): {"trainer.max_epochs": ("3000", "")},  # A.2: 3,000 epochs for tables
    ("transposer", "table"): {
        "model.init_args.lambda_r": ("0.1", "supplement B: λ_r 0.1 for tables")
    },
    ("finetune_scan2cad", "table"): {
        "model.init_args.lambda_r": ("0.1", "supplement B: λ_r 0.1 for tables")
    },
    ("finetune_scan2cad", "cabinet"): {"model.init_args.lr": ("5.0e-6", "")},
    ("finetune_scan2cad", "display"): {"model.init_args.lr": ("5.0e-6", "")},
}
"""(family, category) → {dotted key: (YAML value, comment for a key the chair's file lacks)}: the
supplement's per-category settings (A.2: 3,000 DeepDDF epochs for tables; B: λ_r 0.1 for tables;
real data: Adam 5·10⁻⁶ for cabinets and displays). A key the chair's file has keeps its comment."""


def _indent(line: str) -> int:
    return len(line) - len(line.lstrip(" "))


def _content(line: str) -> bool:
    """A line that holds a key or a list item (not blank, not a comment)."""
    return bool(line.strip()) and not line.lstrip().startswith("#")


def with_setting(text: str, dotted: str, value: str, comment: str = "") -> str:
    """``text`` (a YAML config) with the mapping key ``dotted`` set to ``value``: on its own line,
    keeping that line's comment, or appended to its parent block with ``comment``.

    Raises:
        KeyError: a parent of ``dotted`` is not in ``text``.
    """
    lines = text.split("\n")
    start, end, indent = 0, len(lines), 0
    names = dotted.split(".")
    for depth, name in enumerate(names):
        key = re.compile(rf"^{' ' * indent}{re.escape(name)}:(?=\s|$)")
        found = next((i for i in range(start, end) if key.match(lines[i])), None)
        last = depth == len(names) - 1
        if found is None and not last:
            raise KeyError(f"{dotted}: no {name!r} in the config")
        if found is None:
            at = max(i for i in range(start, end) if lines[i].strip()) + 1
            lines.insert(
                at, f"{' ' * indent}{name}: {value}" + (f"  # {comment}" if comment else "")
            )
            return "\n".join(lines)
        if last:
            kept = re.match(rf"^(\s*{re.escape(name)}:\s*)([^#]*?)(\s*#.*)?$", lines[found])
            lines[found] = kept[1] + value + (kept[3] or "")
            return "\n".join(lines)
        start = found + 1
        end = next(
            (
                i
                for i in range(start, len(lines))
                if _content(lines[i]) and _indent(lines[i]) <= indent
            ),
            len(lines),
        )
        indent = next(_indent(lines[i]) for i in range(start, end) if _content(lines[i]))
    raise AssertionError("unreachable")


def category_config(family: str, category: str, root: Path = ROOT) -> str:
    """The text of ``configs/<family>_<category>.yaml`` as written from the chair's."""
    text = (root / "configs" / f"{family}_{SOURCE_CATEGORY}.yaml").read_text()
    text = text.replace(SOURCE_CATEGORY, category)
    for dotted, (value, comment) in PAPER_DIFFERENCES.get((family, category), {}).items():
        text = with_setting(text, dotted, value, comment)
    return text


def stale_configs(root: Path = ROOT, write: bool = False) -> list[str]:
    """The per-category config files that differ from what :func:`category_config` writes (or do
    not exist); with ``write`` each is written (and still listed)."""
    stale = []
    for family in FAMILIES:
        for category in CATEGORIES:
            if category == SOURCE_CATEGORY:
                continue
            path = root / "configs" / f"{family}_{category}.yaml"
            text = category_config(family, category, root)
            if not path.is_file() or path.read_text() != text:
                stale.append(str(path.relative_to(root)))
                if write:
                    path.write_text(text)
    return stale


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--write", action="store_true", help="write the files that differ")
    parser.add_argument("--root", type=Path, default=ROOT, help="the repository root")
    args = parser.parse_args(argv)
    stale = stale_configs(args.root, args.write)
    for name in stale:
        print(("written: " if args.write else "differs from the chair's and its settings: ") + name)
    return 0 if args.write or not stale else 1


if __name__ == "__main__":
    sys.exit(main())
