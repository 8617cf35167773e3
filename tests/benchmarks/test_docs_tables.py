"""The docs' generated tables (benchmarks/docs_tables.py): every marked table in this checkout
equals its result file's rendering, and a table edited by hand, a wrong renderer or a missing file
is caught."""

import json
import shutil

import pytest

from benchmarks import docs_tables
from benchmarks.docs_tables import MARKED, ROOT, documents, main, stale_tables

PAGE = "/".join(["docs", "page.md"])  # a page of the temporary tree, not of the repository


def test_every_marked_table_in_the_docs_matches_its_result_file():
    marked = [
        match for document in documents(ROOT) for match in MARKED.finditer(document.read_text())
    ]
    assert len(marked) >= 3  # the check is not vacuous
    assert stale_tables(ROOT) == []


def test_a_hand_edited_table_is_named_and_rewritten(tmp_path):
    (tmp_path / "docs" / "results").mkdir(parents=True)
    shutil.copy(
        ROOT / "docs/results/multi_start_shipped_haar16.json", tmp_path / "docs/results/r.json"
    )
    rows = json.loads((tmp_path / "docs/results/r.json").read_text())["rows"]
    good = docs_tables.multi_start.table(rows)
    edited = good.replace(f"{rows[0]['R_median_deg']:.1f}", "3.0")
    assert edited != good
    document = tmp_path / "docs" / "page.md"
    marked = "intro\n\n<!-- table: multi_start docs/results/r.json -->\n{}<!-- end table -->\nend\n"
    document.write_text(marked.format(edited))
    assert stale_tables(tmp_path) == [f"{PAGE}: multi_start docs/results/r.json"]
    assert main(["--root", str(tmp_path)]) == 1
    assert main(["--root", str(tmp_path), "--write"]) == 0
    assert document.read_text() == marked.format(good)
    assert main(["--root", str(tmp_path)]) == 0


@pytest.mark.parametrize(
    ("marker", "message"),
    [
        ("nonsense docs/results/r.json", "unknown table renderer 'nonsense'"),
        (
            "multi_start docs/results/missing.json",
            "the result file docs/results/missing.json of a multi_start table",
        ),
    ],
)
def test_a_wrong_marker_names_the_document(tmp_path, marker, message):
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "page.md").write_text(
        f"<!-- table: {marker} -->\n| x |\n<!-- end table -->\n"
    )
    with pytest.raises(ValueError, match=f"{PAGE}: {message}"):
        stale_tables(tmp_path)
