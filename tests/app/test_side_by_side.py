"""Jobs run side by side in spawned processes (app/side_by_side.py): two jobs overlap in time in two processes,
the stages of one job run in order in one process, and a failing stage is raised in the caller."""

import json
import os
import time
from pathlib import Path

import pytest

from app.side_by_side import Stage, run_side_by_side


def record(argv: list[str]) -> None:
    """A stage: sleeps ``argv[1]`` seconds and writes its process id and start/end times to the file ``argv[0]``;
    fails when told to."""
    path, seconds = Path(argv[0]), float(argv[1])
    if seconds < 0:
        raise RuntimeError(f"stage {path.name} failed")
    started = time.time()
    time.sleep(seconds)
    path.write_text(json.dumps({"pid": os.getpid(), "start": started, "end": time.time()}))


def test_two_jobs_overlap_in_two_processes_and_a_jobs_stages_run_in_order(tmp_path, capsys):
    files = {name: tmp_path / f"{name}.json" for name in ("a1", "a2", "b")}
    jobs = [[Stage("a1", "soon", [str(files["a1"]), "1.0"]), Stage("a2", "soon", [str(files["a2"]), "0.2"])],
            [Stage("b", "soon", [str(files["b"]), "1.0"])]]
    measured = []
    run_side_by_side(record, jobs, 2, measured)
    runs = {name: json.loads(path.read_text()) for name, path in files.items()}
    assert runs["a1"]["pid"] == runs["a2"]["pid"] != runs["b"]["pid"] != os.getpid()
    assert runs["a1"]["end"] <= runs["a2"]["start"]  # in order within the job
    assert runs["b"]["start"] < runs["a1"]["end"] and runs["a1"]["start"] < runs["b"]["end"]  # side by side
    assert sorted(name for name, _ in measured) == ["a1", "a2", "b"]
    assert all(seconds >= 0.2 for _, seconds in measured)
    printed = capsys.readouterr().out
    assert "=== demo: a2 (expected: soon; side by side) ===" in printed and "=== demo: b: 1 s ===" in printed


def test_a_failing_stage_is_raised_in_the_caller(tmp_path):
    jobs = [[Stage("bad", "soon", [str(tmp_path / "bad.json"), "-1"])]]
    with pytest.raises(RuntimeError, match="stage bad.json failed"):
        run_side_by_side(record, jobs, 1, [])
