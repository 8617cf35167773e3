"""The code style the repository keeps: ``ruff check`` (lint, lines of at most 100 characters) and
``ruff format`` (the formatter's layout) pass on every Python file. To fix a failure:
``ruff format . && ruff check --fix .``."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def ruff(*args: str, stdin: str | None = None) -> subprocess.CompletedProcess:
    """Run the environment's ruff (the dev extra installs it) in the repository root."""
    executable = shutil.which("ruff", path=str(Path(sys.executable).parent)) or shutil.which("ruff")
    if executable is None:
        pytest.fail("ruff is not installed: it is in the dev extra (pip install -e '.[dev]')")
    return subprocess.run(
        [executable, *args], cwd=ROOT, input=stdin, capture_output=True, text=True, check=False
    )


@pytest.mark.parametrize("command", [("check", "."), ("format", "--check", ".")])
def test_ruff_passes(command):
    result = ruff(*command)
    assert result.returncode == 0, f"ruff {' '.join(command)}:\n{result.stdout}{result.stderr}"


def test_a_line_over_100_characters_fails_the_check():
    line = "x = " + " + ".join(["1"] * 30) + "\n"  # 121 characters
    result = ruff("check", "--select", "E501", "--stdin-filename", "probe.py", "-", stdin=line)
    assert result.returncode == 1 and "E501" in result.stdout
    fits = "x = " + " + ".join(["1"] * 24) + "\n"  # 97 characters
    assert (
        ruff(
            "check", "--select", "E501", "--stdin-filename", "probe.py", "-", stdin=fits
        ).returncode
        == 0
    )
