"""Smoke test of benchmarks.chamfer_speed on tiny clouds, and of the baseline it keeps (the old
search)."""

import json

import numpy as np
import torch
from scipy.spatial.distance import cdist

from benchmarks import chamfer_speed as speed


def test_command_times_every_search_and_writes_json(tmp_path, capsys):
    out = tmp_path / "speed.json"
    summary = speed.main(
        [
            "--points",
            "300",
            "--reference",
            "200",
            "--repeats",
            "1",
            "--with-blocks",
            "--chunk-size",
            "64",
            "--json",
            str(out),
        ]
    )
    table = capsys.readouterr().out
    assert "300 × 200 points (float32), 1 thread(s), chunk_size 64" in table
    names = [entry["search"] for entry in summary["results"]]
    # the dev extra's
    assert names == [
        "kdtree",
        "old float32 blocks (baseline)",
        "blocks",
        "point-cloud-utils",
    ]
    ratio = summary["results"][0]["seconds"] / summary["results"][3]["seconds"]
    assert summary["kdtree_over_point_cloud_utils"] == ratio
    assert f"point-cloud-utils {summary['point_cloud_utils']} time: {ratio:.2f}" in table
    for name in names:
        assert f"| {name} |" in table
    points, reference = speed.make_clouds(300, 200)
    distance = cdist(points.double().numpy(), reference.double().numpy())
    expected = (distance.min(1) ** 2).mean() + (distance.min(0) ** 2).mean()
    for entry in summary["results"]:
        assert entry["seconds"] > 0
        # benign clouds: all agree
        np.testing.assert_allclose(entry["chamfer"], expected, rtol=1e-5)
    baseline = summary["results"][1]
    assert baseline["ratio"] == 1.0
    assert summary["results"][0]["ratio"] == baseline["seconds"] / summary["results"][0]["seconds"]
    assert json.loads(out.read_text()) == summary


def test_clouds_are_two_nearly_coinciding_spheres():
    points, reference = speed.make_clouds(1000, 500, seed=3)
    assert (
        points.shape == (1000, 3) and reference.shape == (500, 3) and points.dtype == torch.float32
    )
    np.testing.assert_allclose(torch.linalg.vector_norm(points, dim=-1).numpy(), 1.0, rtol=1e-6)
    radii = torch.linalg.vector_norm(reference, dim=-1)
    assert 0.95 < radii.min() < 0.99 < 1.01 < radii.max() < 1.05


def test_the_baseline_is_the_old_inexact_search():
    """On near-duplicate points the baseline picks wrong neighbours (what the new search fixes)."""
    generator = torch.Generator().manual_seed(0)
    base = torch.rand(300, 3, generator=generator, dtype=torch.float64)
    reference = torch.cat(
        [base, base + 1e-4 * torch.randn(300, 3, generator=generator, dtype=torch.float64)]
    )
    reference = reference[torch.randperm(600, generator=generator)].float()
    points = (
        reference.double() + 5e-5 * torch.randn(600, 3, generator=generator, dtype=torch.float64)
    ).float()
    expected = cdist(points.double().numpy(), reference.double().numpy()).min(1)
    old = (
        speed.old_float32_block_nearest_neighbor_distance(points, reference, chunk_size=64)
        .double()
        .numpy()
    )
    assert np.max(np.abs(old - expected) / expected) > 0.5
    # it still returns a true distance, only to the wrong point
    assert np.all(old >= expected * (1 - 1e-6))
