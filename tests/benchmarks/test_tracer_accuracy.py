"""benchmarks/tracer_accuracy.py: its comparison against hand-counted images, and the command at toy
size on the shipped tiny DeepSDF (every tracer compared, the reference traced against itself is
exact)."""

import json

import pytest
import torch

from benchmarks import tracer_accuracy
from estimation.sphere_tracing_settings import TracedDepth


def image(mask, depth):
    mask = torch.tensor(mask)
    return TracedDepth(
        depth=torch.tensor(depth) * mask, mask=mask, normals=None, sdf_points=0, steps=0
    )


def test_mismatch_and_depth_errors_are_counted_against_the_reference():
    reference = image([[True, True], [True, False]], [[1.0, 2.0], [3.0, 0.0]])
    traced = image([[True, False], [True, True]], [[1.5, 0.0], [2.0, 4.0]])
    compared = tracer_accuracy.compare(traced, reference)
    assert compared["mismatch"] == 2 and compared["surface"] == 3
    assert sorted(compared["errors"].tolist()) == [0.5, 1.0]
    pooled = tracer_accuracy.summary(
        [
            compared | {"sdf_points": 10, "seconds": 1.0},
            tracer_accuracy.compare(reference, reference) | {"sdf_points": 30, "seconds": 3.0},
        ]
    )
    assert pooled["sdf_points_per_image"] == 20 and pooled["cpu_seconds_per_image"] == 2.0
    assert pooled["mask_mismatch"] == pytest.approx(2 / 6)
    assert pooled["depth_error_median_x1e3"] == pytest.approx(0.0)  # errors 0, 0, 0, 0.5, 1.0


def test_the_command_compares_every_tracer_with_the_reference(tmp_path, capsys):
    out = tmp_path / "tracers.json"
    results = tracer_accuracy.main(
        ["--shapes", "1", "--size", "16", "--omegas", "1.0", "1.5", "--json", str(out)]
    )
    assert set(results) == {
        "dist, omega 1.0",
        "dist, omega 1.5",
        "exact, omega 1.0",
        "exact, omega 1.5",
    }
    for row in results.values():
        assert row["sdf_points_per_image"] > 0 and 0.0 <= row["mask_mismatch"] <= 1.0
    assert (
        results["dist, omega 1.0"]["sdf_points_per_image"]
        < results["exact, omega 1.0"]["sdf_points_per_image"]
    )
    assert "| dist, omega 1.5 |" in capsys.readouterr().out
    assert json.loads(out.read_text())["tracers"] == json.loads(json.dumps(results))
