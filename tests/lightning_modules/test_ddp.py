"""Multi-process runs (DDP on CPU, gloo) finish and report the same metrics as one process.

Every collective must be reached by every rank (a rank-0-only ``trainer.log_dir`` used to hang
``validate``), and every metric must cover all batches of all ranks. Sizes are chosen so that the
distributed sampler repeats no sample (the test and validation sets split evenly over two
processes); the DeepDDF test Chamfer averages over instances, so it is exact even when a test view
is repeated.
"""

import json
import subprocess
import sys
from pathlib import Path

import pytest

import cli
from tests.logged_metrics_callback import FILE

ROOT = Path(__file__).resolve().parents[2]
DEEPDDF = [
    "--config",
    "configs/deepddf_tiny.yaml",
    "--trainer.logger=false",
    "--trainer.enable_progress_bar=false",
    "--data.init_args.num_procedural=24",
    "--data.init_args.image_size=32",
    "--data.init_args.test_image_size=32",
    "--data.init_args.batch_size=4",
    "--model.init_args.inference_steps=3",
    "--model.init_args.fusion_views_size=16",
    "--model.init_args.chamfer_points=300",
    "--model.init_args.rays_per_view=64",
    "--model.init_args.normal_rays_per_view=16",
]
TRANSPOSER = [
    "--config",
    "configs/transposer_tiny.yaml",
    "--trainer.logger=false",
    "--trainer.enable_progress_bar=false",
    "--model.init_args.iterations=2",
    "--model.init_args.warmup_iterations=2",
    "--model.init_args.crop_size=32",
    "--model.init_args.fusion_views_size=16",
    "--model.init_args.chamfer_points=300",
    "--data.init_args.num_procedural=24",
    "--data.init_args.image_size=32",
    "--data.init_args.batch_size=2",
    "--data.init_args.val_trajectories_per_instance=2",
    "--data.init_args.test_trajectories_per_instance=2",
]
TWO_PROCESSES = ["--trainer.devices=2", "--trainer.accelerator=cpu"]


def two_processes(
    command: str, args: list[str], timeout: float = 240, strategy: str = "ddp"
) -> None:
    """``cli.py <command> ...`` with DDP over 2 CPU processes, in a fresh interpreter (Lightning
    launches the second process by re-running the command); fails on a non-zero exit or a hang."""
    command_line = [
        sys.executable,
        "cli.py",
        command,
        *args,
        *TWO_PROCESSES,
        f"--trainer.strategy={strategy}",
    ]
    result = subprocess.run(command_line, cwd=ROOT, timeout=timeout, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-3000:]


def last_record(folder: Path, name: str = "val_history.jsonl") -> dict:
    return json.loads((folder / "summary" / name).read_text().splitlines()[-1])


def assert_same_numbers(one, two, rel=1e-4):
    if isinstance(one, dict):
        assert one.keys() == two.keys()
        for key in one:
            assert_same_numbers(one[key], two[key], rel)
    elif isinstance(one, list):
        assert len(one) == len(two)
        for a, b in zip(one, two, strict=True):
            assert_same_numbers(a, b, rel)
    elif isinstance(one, float):
        assert two == pytest.approx(one, rel=rel, abs=1e-7)
    else:
        assert one == two


LOGGED = "--trainer.callbacks+=tests.logged_metrics_callback.LoggedMetrics"


def input_counts(folder: Path) -> dict:
    """The ``*/inputs/*`` counts a run logged
    (:class:`tests.logged_metrics_callback.LoggedMetrics`)."""
    return {k: v for k, v in json.loads((folder / FILE).read_text()).items() if "/inputs/" in k}


FIT = ["--trainer.max_epochs=1", "--trainer.limit_train_batches=2", "--trainer.limit_val_batches=0"]


@pytest.mark.timeout(300)
def test_deepddf_validate_on_two_processes_finishes_with_the_one_process_metrics(tmp_path):
    """Also the input counts, ``val/inputs/*`` (were rank 0's alone: summed per process, never
    across them)."""
    cli.main(["fit", *DEEPDDF, *FIT, f"--trainer.default_root_dir={tmp_path / 'fit'}"])
    args = [*DEEPDDF, f"--ckpt_path={tmp_path / 'fit' / 'checkpoints' / 'last.ckpt'}", LOGGED]
    cli.main(["validate", *args, f"--trainer.default_root_dir={tmp_path / 'one'}"])
    two_processes("validate", [*args, f"--trainer.default_root_dir={tmp_path / 'two'}"])
    one, two = last_record(tmp_path / "one"), last_record(tmp_path / "two")
    assert set(one) >= {"val/inverse_depth_l1", "val/normal_error_deg"}
    assert_same_numbers(one, two)
    one, two = (input_counts(tmp_path / folder) for folder in ("one", "two"))
    assert one["val/inputs/views_checked"] > 0
    assert_same_numbers(one, two)


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_both_tiny_models_fit_validate_and_test_on_two_processes(tmp_path):
    """fit (a few steps) on 2 processes; validate and test of the checkpoints on 1 and 2 processes
    agree."""
    deepddf_run = tmp_path / "deepddf"
    two_processes("fit", [*DEEPDDF, *FIT, f"--trainer.default_root_dir={deepddf_run}"])
    deepddf = deepddf_run / "checkpoints" / "last.ckpt"
    for command in ("validate", "test"):
        args = [*DEEPDDF, f"--ckpt_path={deepddf}"]
        cli.main(
            [command, *args, f"--trainer.default_root_dir={tmp_path / f'deepddf_{command}_1'}"]
        )
        two_processes(
            command, [*args, f"--trainer.default_root_dir={tmp_path / f'deepddf_{command}_2'}"]
        )
    assert_same_numbers(
        last_record(tmp_path / "deepddf_validate_1"), last_record(tmp_path / "deepddf_validate_2")
    )
    chamfer = [
        json.loads((tmp_path / f"deepddf_test_{n}" / "summary" / "test_chamfer.json").read_text())
        for n in (1, 2)
    ]
    assert_same_numbers(chamfer[0]["per_instance"], chamfer[1]["per_instance"])

    transposer_run = tmp_path / "transposer"
    with pytest.raises(
        AssertionError, match="ddp_find_unused_parameters_true"
    ):  # plain ddp is refused, clearly
        two_processes(
            "fit",
            [
                *TRANSPOSER,
                *FIT,
                f"--model.init_args.deepddf_checkpoint={deepddf}",
                f"--trainer.default_root_dir={tmp_path / 'refused'}",
            ],
        )
    two_processes(
        "fit",
        [
            *TRANSPOSER,
            *FIT,
            f"--model.init_args.deepddf_checkpoint={deepddf}",
            f"--trainer.default_root_dir={transposer_run}",
        ],
        strategy="ddp_find_unused_parameters_true",
    )
    transposer = transposer_run / "checkpoints" / "last.ckpt"
    for command in ("validate", "test"):
        args = [*TRANSPOSER, f"--ckpt_path={transposer}", LOGGED]
        cli.main(
            [command, *args, f"--trainer.default_root_dir={tmp_path / f'transposer_{command}_1'}"]
        )
        two_processes(
            command, [*args, f"--trainer.default_root_dir={tmp_path / f'transposer_{command}_2'}"]
        )
        assert_same_numbers(
            input_counts(tmp_path / f"transposer_{command}_1"),
            input_counts(tmp_path / f"transposer_{command}_2"),
        )
    validation = [last_record(tmp_path / f"transposer_validate_{n}") for n in (1, 2)]
    assert_same_numbers(
        {k: v for k, v in validation[0].items() if k != "step"},
        {k: v for k, v in validation[1].items() if k != "step"},
    )
    tests = [
        json.loads((tmp_path / f"transposer_test_{n}" / "summary" / "test_errors.json").read_text())
        for n in (1, 2)
    ]
    assert_same_numbers(tests[0]["per_iteration"], tests[1]["per_iteration"])
