"""benchmarks/shape_reconstruction.py (Table 2): the checks of its inputs, its Chamfer against a
brute force, and the command end to end at toy sizes on the shipped tiny DeepDDF and an untrained
DeepSDF of the same shapes."""

import json

import lightning
import numpy as np
import pytest
import torch
from scipy.spatial.distance import cdist

from benchmarks import shape_reconstruction as table2
from lightning_modules.deepsdf_module import DeepSDFModule
from lightning_modules.frozen_deepddf import load_frozen_deepddf
from networks.deepsdf import TINY_DEEPSDF

SHIPPED_DEEPDDF = "weights/tiny/deepddf_tiny.ckpt"


def test_checkpoints_of_other_shapes_are_refused_naming_both():
    identity = {"category": "chair", "instances": 106, "keys_sha256": "abc"}
    table2.check_same_shapes(identity, dict(identity), "a.ckpt", "b.ckpt")
    with pytest.raises(ValueError, match=r"a\.ckpt.*b\.ckpt.*keys_sha256 'abc' vs 'xyz'"):
        table2.check_same_shapes(identity, {**identity, "keys_sha256": "xyz"}, "a.ckpt", "b.ckpt")


def test_chamfer_is_the_normalised_squared_brute_force_and_empty_clouds_are_counted_not_averaged():
    generator = np.random.default_rng(0)
    cloud, truth = generator.normal(size=(50, 3)), generator.normal(size=(70, 3)) * [1.0, 2.0, 0.5]
    distances = cdist(cloud, truth)
    diagonal = np.linalg.norm(truth.max(0) - truth.min(0))
    expected = ((distances.min(1) ** 2).mean() + (distances.min(0) ** 2).mean()) / diagonal**2 * 1e3
    value = table2.chamfer_or_none(torch.from_numpy(cloud).float(), torch.from_numpy(truth).float())
    assert value == pytest.approx(expected, rel=1e-4)
    assert table2.chamfer_or_none(torch.zeros(0, 3), torch.from_numpy(truth).float()) is None
    assert table2.summary_of([2.0, None, 4.0]) == {
        "mean": 3.0,
        "median": 3.0,
        "empty": 1,
        "per_shape": [2.0, None, 4.0],
    }


@pytest.mark.slow  # the command end to end (15-35 s); the default suite keeps its parts' tests
def test_the_command_fits_both_models_times_both_renders_and_writes_the_ratios(tmp_path, capsys):
    _, latents, identity = load_frozen_deepddf(SHIPPED_DEEPDDF)
    torch.manual_seed(0)
    deepsdf = DeepSDFModule(
        network=TINY_DEEPSDF, num_instances=len(latents), data_identity=identity
    )
    checkpoint = tmp_path / "deepsdf.ckpt"
    torch.save(
        {
            "state_dict": deepsdf.state_dict(),
            "hyper_parameters": dict(deepsdf.hparams),
            "pytorch-lightning_version": lightning.__version__,
        },
        checkpoint,
    )
    out = tmp_path / "table2.json"
    result = table2.main(
        [
            "--deepddf",
            SHIPPED_DEEPDDF,
            "--deepsdf",
            str(checkpoint),
            "--shapes",
            "1",
            "--size",
            "16",
            "--render-size",
            "24",
            "--steps",
            "2",
            "--fusion-size",
            "16",
            "--chamfer-points",
            "300",
            "--repeats",
            "2",
            "--json",
            str(out),
        ]
    )
    table = capsys.readouterr().out
    assert "| DeepDDF |" in table and "| DIST |" in table and "DIST / DeepDDF: render time" in table
    assert result["shapes"] == 1
    for name in ("DeepDDF", "DIST"):
        assert (
            result[name]["seconds_per_render"] > 0
            and result[name]["seconds_per_reconstruction"] > 0
        )
    ratios = result["ratios_dist_over_deepddf"]
    assert (
        ratios["render time"]
        == result["DIST"]["seconds_per_render"] / result["DeepDDF"]["seconds_per_render"]
    )
    assert (
        result["DeepDDF"]["chamfer_x1e3"]["empty"] == 0
        and result["DeepDDF"]["chamfer_x1e3"]["mean"] > 0
    )
    assert result["DIST"]["sdf_points_per_render"] > 0
    pairs = [
        dist / ddf
        for ddf, dist in zip(
            result["DeepDDF"]["seconds_per_render_repeats"],
            result["DIST"]["seconds_per_render_repeats"],
            strict=True,
        )
    ]
    assert len(pairs) == 2 and result["ratio_spread_dist_over_deepddf"]["render time"] == [
        min(pairs),
        max(pairs),
    ]
    # the ratio of the medians lies within the pairs'
    assert min(pairs) <= ratios["render time"] <= max(pairs)
    assert "over the repeats" in table and "over the shapes" in table
    assert json.loads(out.read_text()) == json.loads(json.dumps(result))
