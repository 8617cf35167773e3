"""The per-category configs are the chair's with the category's name and the paper's per-category
settings, and nothing else: a setting changed in one category's file and not in the others (drift)
fails here, naming the file and the key. Adding a category (docs/design_notes.md, "How to change
things") means a copy of the chair's file with its name, and its per-category settings in
PAPER_DIFFERENCES below."""

from pathlib import Path

import pytest
import yaml

from shapes.furniture import CATEGORIES

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
FAMILIES = ("deepddf", "transposer", "finetune_scan2cad")
# (family, category) → {dotted key: value}; the supplement's per-category settings
PAPER_DIFFERENCES = {
    ("deepddf", "table"): {
        "trainer.max_epochs": 3000
    },  # A.2: 3,000 epochs for tables, 10,000 for the others
    ("transposer", "table"): {"model.init_args.lambda_r": 0.1},  # B: λ_r 0.1 for tables
    ("finetune_scan2cad", "table"): {"model.init_args.lambda_r": 0.1},
    ("finetune_scan2cad", "cabinet"): {
        "model.init_args.lr": 5.0e-6
    },  # real data: 5e-6 for cabinets and displays
    ("finetune_scan2cad", "display"): {"model.init_args.lr": 5.0e-6},
}


def renamed(value, category: str):
    """``value`` (a parsed YAML tree) with every "chair" in its strings replaced by ``category``."""
    if isinstance(value, dict):
        return {key: renamed(item, category) for key, item in value.items()}
    if isinstance(value, list):
        return [renamed(item, category) for item in value]
    return value.replace("chair", category) if isinstance(value, str) else value


def flattened(tree, prefix: str = "") -> dict:
    """``{dotted key: leaf}`` of a parsed YAML tree (list items keyed by their index)."""
    items = (
        tree.items()
        if isinstance(tree, dict)
        else enumerate(tree)
        if isinstance(tree, list)
        else None
    )
    if items is None:
        return {prefix: tree}
    return {
        key: leaf
        for name, item in items
        for key, leaf in flattened(item, f"{prefix}.{name}".lstrip(".")).items()
    }


@pytest.mark.parametrize("family", FAMILIES)
@pytest.mark.parametrize("category", [name for name in CATEGORIES if name != "chair"])
def test_a_category_config_is_the_chairs_but_for_its_name_and_the_papers_settings(family, category):
    chair = flattened(
        renamed(yaml.safe_load((CONFIGS / f"{family}_chair.yaml").read_text()), category)
    )
    path = CONFIGS / f"{family}_{category}.yaml"
    own = flattened(yaml.safe_load(path.read_text()))
    expected = {**chair, **PAPER_DIFFERENCES.get((family, category), {})}
    differing = sorted(
        key for key in expected.keys() | own.keys() if expected.get(key) != own.get(key)
    )
    assert not differing, (
        f"{path.name}: {[(key, expected.get(key), own.get(key)) for key in differing]}"
    )


def test_every_category_has_its_configs():
    missing = [
        f"{family}_{category}.yaml"
        for family in FAMILIES
        for category in CATEGORIES
        if not (CONFIGS / f"{family}_{category}.yaml").is_file()
    ]
    assert not missing
