"""The per-category configs are the chair's with the category's name and the paper's per-category
settings, and nothing else (app/category_configs.py writes them): a setting changed in one
category's file and not in the others (drift) fails here, naming the file and the key; so does a
file the writer would write differently. Adding a category (docs/design_notes.md, "How to change
things"): its name in CATEGORIES, its settings in PAPER_DIFFERENCES, then
``python -m app.category_configs --write``."""

import shutil
from pathlib import Path

import pytest
import yaml

from app import category_configs
from app.category_configs import FAMILIES, PAPER_DIFFERENCES
from shapes.furniture import CATEGORIES

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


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
    settings = PAPER_DIFFERENCES.get((family, category), {})
    expected = {**chair, **{key: yaml.safe_load(value) for key, (value, _) in settings.items()}}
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


def test_the_committed_category_configs_are_what_the_writer_writes():
    assert category_configs.stale_configs() == []


def test_a_changed_chair_setting_reaches_every_category_through_the_writer(tmp_path):
    """Changing a setting in the chair's file is one edit: the check names the other categories'
    files until the writer has written them."""
    shutil.copytree(CONFIGS, tmp_path / "configs")
    chair = tmp_path / "configs" / "transposer_chair.yaml"
    chair.write_text(chair.read_text().replace("    lr: 1.0e-4", "    lr: 3.0e-4"))
    stale = category_configs.stale_configs(tmp_path)
    assert stale == [f"configs/transposer_{c}.yaml" for c in CATEGORIES if c != "chair"]
    assert category_configs.main(["--root", str(tmp_path)]) == 1
    assert category_configs.main(["--root", str(tmp_path), "--write"]) == 0
    assert category_configs.stale_configs(tmp_path) == []
    table = yaml.safe_load((tmp_path / "configs" / "transposer_table.yaml").read_text())
    assert table["model"]["init_args"]["lr"] == 3.0e-4
    assert table["model"]["init_args"]["lambda_r"] == 0.1  # its own setting kept


def test_a_setting_the_chairs_file_lacks_is_added_to_its_block():
    text = "model:\n  init_args:\n    lr: 1.0e-4  # Adam\n    # a comment\ndata:\n  x: 1\n"
    added = category_configs.with_setting(text, "model.init_args.lambda_r", "0.1", "why")
    assert yaml.safe_load(added) == {
        "model": {"init_args": {"lr": 1.0e-4, "lambda_r": 0.1}},
        "data": {"x": 1},
    }
    assert "    lambda_r: 0.1  # why\ndata:" in added
    changed = category_configs.with_setting(text, "model.init_args.lr", "5.0e-6")
    assert "    lr: 5.0e-6  # Adam\n" in changed  # the line's comment kept
    with pytest.raises(KeyError, match="trainer.max_epochs: no 'trainer'"):
        category_configs.with_setting(text, "trainer.max_epochs", "3")


def test_a_new_category_gets_its_three_configs_from_the_writer(tmp_path, monkeypatch):
    shutil.copytree(CONFIGS, tmp_path / "configs")
    monkeypatch.setattr(category_configs, "CATEGORIES", (*CATEGORIES, "sofa"))
    expected = [f"configs/{family}_sofa.yaml" for family in FAMILIES]
    assert category_configs.stale_configs(tmp_path, write=True) == expected
    written = yaml.safe_load((tmp_path / "configs" / "transposer_sofa.yaml").read_text())
    assert written["data"]["init_args"]["category"] == "sofa"
    assert category_configs.stale_configs(tmp_path) == []
