"""The ablation sweep's own parts, without training: wandb run naming, the SLURM array, the seed
table."""

import json
import subprocess
import sys

import pytest

import cli
from app.lightning_cli import name_wandb_run, transposer_cli


def test_each_command_names_its_wandb_run_and_group(tmp_path):
    args = [
        "--config",
        "configs/deepddf_tiny.yaml",
        f"--trainer.default_root_dir={tmp_path}",
        "--run_name=no_decoder-seed1",
        "--run_group=sweepA",
    ]
    built = transposer_cli()(args=args, run=False)
    settings = built.trainer.logger._wandb_init
    assert (settings["name"], settings["group"], settings["dir"]) == (
        "no_decoder-seed1",
        "sweepA",
        str(tmp_path),
    )
    unnamed = transposer_cli()(args=args[:3], run=False).trainer.logger._wandb_init
    # the config's own name
    assert unnamed["name"] == "deepddf_tiny_chair" and unnamed["group"] is None


def test_the_wandb_settings_of_a_subcommand_carry_its_stage():
    class Logger(dict):
        pass

    logger = Logger(class_path="lightning.pytorch.loggers.WandbLogger")
    logger.init_args = {"name": "x"}
    logger.dict_kwargs = None
    name_wandb_run(logger, "baseline_ma-seed2", "sweep", "test")
    assert logger.init_args["name"] == "baseline_ma-seed2-test"
    assert logger["dict_kwargs"] == {"group": "sweep", "job_type": "test"}


def test_slurm_launcher_writes_one_task_per_variant_and_seed(tmp_path):
    script = cli.ablation_sweep(
        out=tmp_path / "sweep",
        variants=("transposer", "no_decoder"),
        seeds=(0, 1),
        epochs=3,
        overrides=("--trainer.logger=false",),
        launcher="slurm",
    )
    text = script.read_text()
    # nothing ran
    assert "#SBATCH --array=0-3" in text and not (tmp_path / "sweep" / "transposer").exists()
    tasks = [
        line.strip()
        for line in text.splitlines()
        if "ablation_sweep" in line and not line.startswith("#")
    ]
    assert (
        len(tasks) == 4 and "'--variants=[no_decoder]'" in tasks[3] and "'--seeds=[1]'" in tasks[3]
    )
    assert all("--epochs=3" in task and "--trainer.logger=false" in task for task in tasks)
    assert subprocess.run(["bash", "-n", str(script)]).returncode == 0  # valid bash


def write_report(run, t_values, r_values, s_values):
    (run / "summary").mkdir(parents=True)
    per_iteration = {"T": t_values, "R": r_values, "S": s_values}
    (run / "summary" / "test_errors.json").write_text(
        json.dumps({"category": "chair", "per_iteration": per_iteration})
    )


def test_collect_averages_the_seeds_per_iteration(tmp_path):
    write_report(tmp_path / "transposer" / "seed0", [5.0, 1.0], [9.0, 3.0], [12.0, 10.0])
    write_report(tmp_path / "transposer" / "seed1", [5.0, 3.0], [9.0, 5.0], [12.0, 8.0])
    write_report(tmp_path / "no_decoder" / "seed0", [5.0, 2.0], [9.0, 4.0], [12.0, 11.0])
    write_report(tmp_path / "no_decoder" / "seed1", [5.0, 2.0], [9.0, 4.0], [12.0, 11.0])
    table = cli.ablation_sweep(
        out=tmp_path, variants=("transposer", "no_decoder"), seeds=(0, 1), launcher="collect"
    )
    rows = [line.split(" | ") for line in table.read_text().splitlines()[2:5]]
    # sample std
    assert rows[0][:5] == [
        "| TransPoser",
        "2.00 ± 1.41",
        "4.00 ± 1.41",
        "9.00 ± 1.41",
        "2",
    ]
    assert rows[1][1:4] == ["2.00 ± 0.00", "4.00 ± 0.00", "11.00 ± 0.00"]
    assert rows[2][:4] == ["| (initial estimate)", "5.00", "9.00", "12.00"]
    numbers = json.loads((tmp_path / "ablation_table.json").read_text())
    assert numbers["transposer"]["per_iteration"]["S"] == [[12.0, 12.0], [10.0, 8.0]]
    assert "| TransPoser | 12.00 ± 0.00 | 9.00 ± 1.41 |" in table.read_text()  # S per iteration
    # as typed (from the repo)
    assert rows[1][5] == "configs/transposer_tiny.yaml + configs/ablations/no_decoder.yaml"


def test_two_commands_in_one_process_log_to_two_wandb_runs(tmp_path, monkeypatch):
    from tests.test_run_folders import TINY

    monkeypatch.setenv("WANDB_MODE", "offline")
    with_wandb = [a for a in TINY if a != "--trainer.logger=false"] + ["--trainer.max_epochs=1"]
    for name in ("a", "b"):
        cli.main(
            [
                "fit",
                *with_wandb,
                f"--trainer.default_root_dir={tmp_path / name}",
                f"--run_name={name}",
                "--run_group=g",
            ]
        )
    runs = {name: sorted((tmp_path / name / "wandb").glob("offline-run-*")) for name in ("a", "b")}
    assert [len(found) for found in runs.values()] == [1, 1]  # b did not log into a's run
    assert runs["a"][0].name.rsplit("-", 1)[-1] != runs["b"][0].name.rsplit("-", 1)[-1]


def write_known_report(run, s_values, floor, latent_mse):
    (run / "known_shapes" / "summary").mkdir(parents=True)
    report = {
        "category": "chair",
        "per_iteration": {"T": [3.0, 1.0], "R": [20.0, 10.0], "S": s_values},
        "S_true_latent": floor,
        "latent_mse_per_iteration": latent_mse,
    }
    (run / "known_shapes" / "summary" / "test_errors.json").write_text(json.dumps(report))


def test_known_shapes_part_reports_the_gap_to_the_true_latents(tmp_path):
    for seed, (s_last, latent_last) in enumerate([(12.0, 0.30), (10.0, 0.20)]):
        run = tmp_path / "transposer" / f"seed{seed}"
        write_report(run, [5.0, 1.0], [9.0, 3.0], [16.0, 14.0])
        write_known_report(run, [16.0, s_last], 8.0, [0.40, latent_last])
    text = cli.ablation_sweep(
        out=tmp_path, variants=("transposer",), seeds=(0, 1), known_shapes=True, launcher="collect"
    ).read_text()
    row = next(
        line for line in text.splitlines() if line.startswith("| TransPoser | 1.00 ± 0.00 | 10.00")
    )
    # gap closed: (16 - 12) / (16 - 8) = 50 %, (16 - 10) / 8 = 75 %
    assert (
        "| 16.00 ± 0.00 → 11.00 ± 1.41 | 8.00 ± 0.00 | 62.50 ± 17.68 % | 0.4000 ± 0.0000 → 0.2500 "
        "± 0.0707 |" in row
    )
    # the latent MSE per iteration
    assert "| TransPoser | 0.4000 ± 0.0000 | 0.2500 ± 0.0707 |" in text
    numbers = json.loads((tmp_path / "ablation_table.json").read_text())["known_shapes"][
        "transposer"
    ]
    assert numbers["gap_closed"] == [0.5, 0.75] and numbers["latent_mse_per_iteration"][1] == [
        0.30,
        0.20,
    ]


def test_resume_keeps_finished_runs_and_continues_interrupted_ones(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(cli, "main", lambda argv: calls.append(argv))
    finished, interrupted, fresh = (tmp_path / "transposer" / f"seed{s}" for s in (0, 1, 2))
    write_report(finished, [5.0, 1.0], [9.0, 3.0], [12.0, 10.0])
    write_known_report(finished, [16.0, 12.0], 8.0, [0.4, 0.3])
    (interrupted / "checkpoints").mkdir(parents=True)
    (interrupted / "checkpoints" / "last.ckpt").write_bytes(b"")
    with pytest.raises(cli.RunFolderInUse, match="--resume true"):
        cli.ablation_sweep(
            out=tmp_path, variants=("transposer",), seeds=(0, 1, 2), known_shapes=True
        )
    assert calls == []
    with pytest.raises(
        FileNotFoundError, match="seed1"
    ):  # the table needs the runs' reports, faked here
        cli.ablation_sweep(
            out=tmp_path, variants=("transposer",), seeds=(0, 1, 2), known_shapes=True, resume=True
        )
    commands = [
        (
            argv[0],
            next((a for a in argv if a.startswith("--trainer.default_root_dir=")), ""),
            next((a for a in argv if a.startswith("--ckpt_path=")), None),
        )
        for argv in calls
    ]
    assert commands == [
        (
            "fit",
            f"--trainer.default_root_dir={interrupted}",
            f"--ckpt_path={interrupted}/checkpoints/last.ckpt",
        ),
        (
            "test",
            f"--trainer.default_root_dir={interrupted}",
            f"--ckpt_path={interrupted}/checkpoints/last.ckpt",
        ),
        (
            "test",
            f"--trainer.default_root_dir={interrupted}/known_shapes",
            f"--ckpt_path={interrupted}/checkpoints/last.ckpt",
        ),
        ("fit", f"--trainer.default_root_dir={fresh}", None),
        (
            "test",
            f"--trainer.default_root_dir={fresh}",
            f"--ckpt_path={fresh}/checkpoints/last.ckpt",
        ),
        (
            "test",
            f"--trainer.default_root_dir={fresh}/known_shapes",
            f"--ckpt_path={fresh}/checkpoints/last.ckpt",
        ),
    ]
    assert (
        "--data.init_args.test_instances=val" in calls[2]
        and "--run_name=transposer-seed1-known_shapes" in calls[2]
    )
    assert "--seed_everything=2" in calls[3]
    with pytest.raises(cli.UsageError, match="pass one of them"):
        cli.ablation_sweep(out=tmp_path, variants=("transposer",), overwrite=True, resume=True)


def test_the_table_reports_the_median_rotation_error_and_success_rates_over_the_seeds(tmp_path):
    for seed, (median_r, within_15) in enumerate([(1.0, 0.5), (2.0, 0.75)]):  # median R ×1e-1 rad
        run = tmp_path / "transposer" / f"seed{seed}"
        write_report(run, [5.0, 1.0], [9.0, 3.0], [12.0, 10.0])
        report = json.loads((run / "summary" / "test_errors.json").read_text())
        rates = {
            "R_within_5deg": [0.0, 0.25],
            "R_within_15deg": [0.0, within_15],
            "R_within_30deg": [0.0, 1.0],
            "t_within_2cm": [0.0, 0.0],
            "t_within_5cm": [0.0, 0.5],
        }
        report.update(
            median_per_iteration={"T": [5.0, 1.0], "R": [9.0, median_r], "S": [12.0, 10.0]},
            success_per_iteration=rates,
        )
        (run / "summary" / "test_errors.json").write_text(json.dumps(report))
    text = cli.ablation_sweep(
        out=tmp_path, variants=("transposer",), seeds=(0, 1), launcher="collect"
    ).read_text()
    # 0.1 and 0.2 rad = 5.73° and 11.46°: mean 8.6, sample std 4.1
    assert "| TransPoser | 8.6 ± 4.1 | 25 ± 0 % | 62 ± 18 % | 100 ± 0 % | 50 ± 0 % | 2 |" in text
    numbers = json.loads((tmp_path / "ablation_table.json").read_text())["distributions"][
        "transposer"
    ]
    assert numbers["R_within_15deg"] == [0.5, 0.75]


def test_a_misspelt_variant_or_a_bad_demo_size_is_a_usage_error_without_a_traceback(tmp_path):
    """`ablation_sweep --variants [no_decodr]` and `demo --size 0` ended in tracebacks."""
    with pytest.raises(
        cli.UsageError, match=r"unknown variant 'no_decodr' in --variants; expected some of"
    ):
        cli.ablation_sweep(out=tmp_path, variants=("no_decodr",), launcher="collect")
    with pytest.raises(cli.UsageError, match="--size must be at least 16 pixels"):
        cli.demo(out=tmp_path / "demo", size=0)
    assert not (tmp_path / "demo").exists()
    result = subprocess.run(
        [
            sys.executable,
            "cli.py",
            "ablation_sweep",
            f"--out={tmp_path}",
            "--variants=[no_decodr]",
            "--launcher=collect",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 1 and "error: ablation_sweep: unknown variant" in result.stderr
    assert "Traceback" not in result.stderr
