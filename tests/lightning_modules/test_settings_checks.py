"""Negative or non-finite learning rates are refused when the module is built from the command line,
naming the setting (a DeepDDF fitted with ``--model.init_args.lr_network=-0.001`` trained uphill and
saved Adam lr −0.001)."""

import pytest

from app.lightning_cli import transposer_cli
from lightning_modules.settings_checks import check_learning_rates


@pytest.mark.parametrize(
    "config, setting, value",
    [
        ("configs/deepddf_tiny.yaml", "lr_network", "-0.001"),
        ("configs/deepddf_tiny.yaml", "lr_latents", "0"),
        ("configs/deepddf_tiny.yaml", "inference_lr", ".nan"),
        ("configs/transposer_tiny.yaml", "lr", "-1e-4"),
    ],
)
def test_a_bad_learning_rate_is_refused_at_construction(config, setting, value, tmp_path):
    args = [
        "--config",
        config,
        f"--trainer.default_root_dir={tmp_path}",
        "--trainer.logger=false",
        f"--model.init_args.{setting}={value}",
    ]
    if "transposer" in config:
        args.append("--model.init_args.deepddf_checkpoint=weights/tiny/deepddf_tiny.ckpt")
    with pytest.raises(ValueError, match=f"{setting} must be a positive, finite learning rate"):
        transposer_cli()(args=args, run=False)


def test_positive_rates_pass_and_each_bad_one_is_named():
    check_learning_rates(a=1e-4, b=1)
    for bad in (-1.0, 0.0, float("inf"), float("nan")):
        with pytest.raises(ValueError, match="^b must be"):
            check_learning_rates(a=1e-4, b=bad)
