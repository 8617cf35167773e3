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


def test_every_table_of_the_benchmarks_page_is_generated():
    assert docs_tables.hand_made_tables(ROOT) == []


def test_a_table_outside_the_markers_is_found_by_its_first_line(tmp_path):
    hand_made = "\n".join(
        [
            "# page",  # 1
            "| hand | made |",  # 2: a table of its own
            "|---|---|",
            "| 1 | 2 |",
            "text",
            "  | indented | too |",  # 6
        ]
    )
    marked = "<!-- table: multi_start docs/results/r.json -->\n| a | b |\n<!-- end table -->\n"
    text = f"{hand_made}\n\n{marked}"
    assert docs_tables.unmarked_tables(text) == [2, 6]
    (tmp_path / "docs" / "results").mkdir(parents=True)
    shutil.copy(
        ROOT / "docs/results/multi_start_shipped_haar16.json", tmp_path / "docs/results/r.json"
    )
    page = tmp_path / "docs" / "benchmarks.md"
    page.write_text(text)
    stale_tables(tmp_path, write=True)  # the marked table rendered: only the others are wrong
    assert stale_tables(tmp_path) == []
    assert docs_tables.hand_made_tables(tmp_path) == [
        "docs/benchmarks.md:2",
        "docs/benchmarks.md:6",
    ]
    assert main(["--root", str(tmp_path)]) == 1
    page.write_text(page.read_text().split("\n\n", 1)[1])  # the marked table alone
    assert docs_tables.hand_made_tables(tmp_path) == []
    assert main(["--root", str(tmp_path)]) == 0


def test_a_renderer_of_one_file_refuses_two(tmp_path):
    (tmp_path / "docs" / "results").mkdir(parents=True)
    for name in ("a", "b"):
        shutil.copy(
            ROOT / "docs/results/multi_start_shipped_haar16.json",
            tmp_path / f"docs/results/{name}.json",
        )
    (tmp_path / "docs" / "page.md").write_text(
        "<!-- table: multi_start docs/results/a.json docs/results/b.json -->\n| x |\n<!-- end "
        "table -->\n"
    )
    with pytest.raises(ValueError, match=f"{PAGE}: a multi_start table renders one result file"):
        stale_tables(tmp_path)


def test_a_renderer_of_many_files_takes_them_in_the_markers_order(tmp_path):
    (tmp_path / "docs" / "results").mkdir(parents=True)
    reports = []
    for name, mode in (("a", "transposer"), ("b", "baseline_ma")):
        report = json.loads((ROOT / "docs/results/test_shipped_transposer.json").read_text())
        report["mode"] = mode
        reports.append(report)
        (tmp_path / f"docs/results/{name}.json").write_text(json.dumps(report))
    marker = "test_errors docs/results/a.json docs/results/b.json"
    (tmp_path / "docs" / "page.md").write_text(f"<!-- table: {marker} -->\n<!-- end table -->\n")
    assert stale_tables(tmp_path, write=True) == [f"{PAGE}: {marker}"]
    text = (tmp_path / "docs" / "page.md").read_text()
    assert text.index("T transposer") < text.index("T baseline_ma")
    assert "| 0 | 2.907 | 2.907 |" in text  # one column per file, the same start
    assert stale_tables(tmp_path) == []
