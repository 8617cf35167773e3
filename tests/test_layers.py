"""The layer rules of the README's Layout table: imports point one way, and the algorithm never
imports Lightning."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BELOW_THE_MODULES = {
    "geometry",
    "shapes",
    "networks",
    "metrics",
    "datamodules",
    "estimation",
    "reports",
}
ALLOWED = {  # package: the project packages it may import
    "geometry": set(),
    "reports": set(),
    "shapes": {"geometry"},
    "networks": {"geometry"},
    "metrics": {"geometry", "reports"},
    "datamodules": {"geometry", "shapes", "metrics"},
    "estimation": {"geometry", "shapes", "networks", "metrics"},
    "lightning_modules": BELOW_THE_MODULES,
    "app": BELOW_THE_MODULES | {"lightning_modules"},
    "benchmarks": BELOW_THE_MODULES | {"lightning_modules", "app"},
}
WITHOUT_LIGHTNING = ("geometry", "shapes", "networks", "metrics", "estimation", "reports")


def imported_modules(path: Path) -> list[tuple[int, str]]:
    """``(line, top-level module)`` of every import in ``path``."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name.split(".")[0]) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append((node.lineno, node.module.split(".")[0]))
    return found


def violations(package: str, root: Path = ROOT) -> list[str]:
    bad = []
    for path in sorted((root / package).rglob("*.py")):
        for line, module in imported_modules(path):
            if module in ALLOWED and module != package and module not in ALLOWED[package]:
                bad.append(f"{path.relative_to(root)}:{line} imports {module}")
            if package in WITHOUT_LIGHTNING and module in ("lightning", "pytorch_lightning"):
                bad.append(f"{path.relative_to(root)}:{line} imports {module}")
    return bad


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_imports_point_down_the_layers(package):
    assert not violations(package), "\n".join(violations(package))


def test_the_checker_finds_an_upward_import_and_lightning(tmp_path):
    (tmp_path / "estimation").mkdir()
    source = "import torch\nfrom lightning_modules import x\nimport lightning\n"
    (tmp_path / "estimation" / "upward.py").write_text(source)
    # a path of the temporary tree, not of the repository
    bad = "/".join(["estimation", "upward.py"])
    assert violations("estimation", tmp_path) == [
        f"{bad}:2 imports lightning_modules",
        f"{bad}:3 imports lightning",
    ]


def test_every_package_is_collected_so_its_doctests_run():
    """pytest collects doctests only under its ``testpaths``: a package left out has doctests that
    cannot fail."""
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    testpaths = set(
        tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["pytest"]["ini_options"][
            "testpaths"
        ]
    )
    packages = {
        path.parent.name for path in ROOT.glob("*/__init__.py") if path.parent.name != "tests"
    }
    assert packages <= testpaths, f"pyproject.toml testpaths misses {sorted(packages - testpaths)}"
    assert "cli.py" in testpaths
