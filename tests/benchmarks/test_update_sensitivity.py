"""benchmarks/update_sensitivity.py: the variants change exactly the images they name, an untrained
network (the identity update) neither moves nor depends on its inputs, and the command runs on the
shipped weights."""

import pytest
import torch

from benchmarks import update_sensitivity as sensitivity
from benchmarks.time_to_accuracy import load_test_batches
from estimation.loop import StepInputs
from lightning_modules.transposer_module import TransPoserModule
from networks.transposer import TransPoser

CHECKPOINT = "weights/tiny/transposer_tiny.ckpt"
CONFIG = "configs/transposer_tiny.yaml"


def test_variants_change_only_the_images_they_name():
    images = [
        torch.randn(3, 2, 4, 5, 5, generator=torch.Generator().manual_seed(i)) for i in range(3)
    ]
    inputs = StepInputs(*images, torch.randn(3, 2, 7), torch.ones(3, 2, dtype=torch.bool))
    same = sensitivity.variant_inputs(inputs, "as observed")
    assert same is inputs
    zeroed = sensitivity.variant_inputs(inputs, "difference zeroed")
    assert (
        zeroed.observed is inputs.observed
        and zeroed.predicted is inputs.predicted
        and not zeroed.difference.any()
    )
    swapped = sensitivity.variant_inputs(inputs, "difference swapped")
    assert torch.equal(swapped.difference[0], inputs.difference[1]) and torch.equal(
        swapped.difference[2], inputs.difference[0]
    )
    assert swapped.observed is inputs.observed
    observation = sensitivity.variant_inputs(inputs, "observation swapped")
    assert (
        torch.equal(observation.observed[1], inputs.observed[2])
        and observation.predicted is inputs.predicted
    )
    assert torch.equal(observation.difference[1], inputs.difference[2])
    with pytest.raises(ValueError, match="unknown variant"):
        sensitivity.variant_inputs(inputs, "predicted zeroed")


def test_an_untrained_network_takes_no_step_whatever_it_sees():
    module = TransPoserModule.load_from_checkpoint(CHECKPOINT, map_location="cpu").eval()
    torch.manual_seed(0)
    module.net = TransPoser(module.config).eval()
    _, batches = load_test_batches(CONFIG, CHECKPOINT, 4, 4, torch.device("cpu"))
    rows = sensitivity.measure(module, batches, "30")
    for row in rows.values():
        assert row["R_after_deg"] == pytest.approx(30.0, abs=0.05)
        assert row["step_deg"] == pytest.approx(0.0, abs=0.05)
        assert row["apart_from_observed_step_deg"] == pytest.approx(0.0, abs=0.05)


def test_the_command_on_the_shipped_weights(capsys):
    result = sensitivity.main(
        [
            "--checkpoint",
            CHECKPOINT,
            "--config",
            CONFIG,
            "--trajectories",
            "4",
            "--batch-size",
            "4",
            "--start",
            "0",
        ]
    )
    assert result["variants"].keys() == set(sensitivity.VARIANTS)
    assert result["variants"]["as observed"]["apart_from_observed_step_deg"] == pytest.approx(
        0.0, abs=0.05
    )
    assert "| difference zeroed |" in capsys.readouterr().out
