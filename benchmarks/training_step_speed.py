"""TransPoser's training step and inference iteration on the real tiny trajectories, in CPU seconds.

    python -m benchmarks.training_step_speed [--checkpoint weights/tiny/transposer_tiny.ckpt]
        [--config configs/transposer_tiny.yaml] [--batches 6] [--iterations 4] [--threads 1] [--json
        OUT]

``benchmarks.transposer_speed`` times a synthetic view that the object fills; this times what
training and ``test`` actually do on the tiny config's procedural chairs (64² views, the object in
part of each view), where what DeepDDF need not render matters. One **training step** is one
optimiser step of ``fit`` (the loss after an iteration, its backward and Adam's step:
``TransPoserModule.training_step`` takes one per iteration): a ``lightning.Trainer`` fits the
checkpoint's module for ``--batches`` training batches of the checkpoint's data (the first batch is
a warm-up and not counted), with ``--iterations`` iterations per batch (the warm-up curriculum's
count), and a callback reads this process's CPU time around every batch, data loading excluded. One
**inference iteration** is one iteration of ``estimate_shape_and_pose`` under
``torch.inference_mode`` on the first ``--batches`` test batches, the checkpoint's full iteration
count. Both are medians over the batches of the CPU seconds per optimiser step or iteration; CPU
time with ``--threads 1`` is meaningful on a loaded machine.

To compare two versions of the code (the speed-up of a change), run this same file in both
checkouts, alternately (copy it into the older one when it predates it), on the same machine:
docs/benchmarks.md, "Earlier investigations" ("A cheaper training step").
"""

from __future__ import annotations

import argparse
import json
import shlex
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch
from lightning.pytorch import Callback, Trainer

import shapes.rendering  # noqa: F401  (selects the EGL platform before anything imports PyOpenGL)
from app.demo_stages import checkpoint_data_settings
from datamodules.trajectories import TrajectoryDataModule
from lightning_modules.transposer_module import TransPoserModule
from reports.files import write_text_atomic


class BatchCPUTimes(Callback):
    """This process's CPU seconds of every training batch (``on_train_batch_start`` to ``_end``)."""

    def __init__(self):
        self.seconds: list[float] = []
        self._started = 0.0

    def on_train_batch_start(self, trainer, module, batch, batch_idx):
        self._started = time.process_time()

    def on_train_batch_end(self, trainer, module, outputs, batch, batch_idx):
        self.seconds.append(time.process_time() - self._started)


def training_step_seconds(
    checkpoint: Path, data: TrajectoryDataModule, batches: int, iterations: int
) -> float:
    """Median CPU seconds per optimiser step over ``batches − 1`` training batches (the first is a
    warm-up)."""
    module = TransPoserModule.load_from_checkpoint(
        checkpoint, map_location="cpu", warmup_iterations=iterations, warmup_epochs=1
    )
    timer = BatchCPUTimes()
    with tempfile.TemporaryDirectory() as root:
        trainer = Trainer(
            default_root_dir=root,
            max_epochs=1,
            limit_train_batches=batches,
            limit_val_batches=0,
            num_sanity_val_steps=0,
            logger=False,
            enable_checkpointing=False,
            enable_progress_bar=False,
            enable_model_summary=False,
            accelerator="cpu",
            callbacks=[timer],
        )
        trainer.fit(module, datamodule=data)
    return statistics.median(timer.seconds[1:]) / iterations


def inference_iteration_seconds(
    checkpoint: Path, data: TrajectoryDataModule, batches: int
) -> float:
    """Median CPU seconds per iteration of the test's estimation on the first ``batches`` test
    batches."""
    module = TransPoserModule.load_from_checkpoint(checkpoint, map_location="cpu").eval()
    data.setup("test")
    seconds = []
    with torch.inference_mode():
        for index, batch in enumerate(data.test_dataloader()):
            if index == batches:
                break
            started = time.process_time()
            module.run(batch, fixed=True, iterations=module.schedule.iterations)
            seconds.append((time.process_time() - started) / module.schedule.iterations)
    return statistics.median(seconds)


def main(argv: list[str] | None = None) -> dict:
    arguments = sys.argv[1:] if argv is None else argv
    args = parse_arguments(arguments)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    data = TrajectoryDataModule(
        **{**checkpoint_data_settings(args.config, args.checkpoint), "num_workers": 0}
    )
    result = {
        "command": "python -m benchmarks.training_step_speed " + shlex.join(arguments),
        "training_step_cpu_seconds": training_step_seconds(
            args.checkpoint, data, args.batches, args.iterations
        ),
        "inference_iteration_cpu_seconds": inference_iteration_seconds(
            args.checkpoint, data, args.batches
        ),
    }
    print(
        f"training step {result['training_step_cpu_seconds']:.3f} CPU s per optimiser step; "
        f"inference {result['inference_iteration_cpu_seconds']:.3f} CPU s per iteration"
    )
    if args.json is not None:
        write_text_atomic(args.json, json.dumps(result, indent=2) + "\n")
    return result


def parse_arguments(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.training_step_speed", description=__doc__.splitlines()[0]
    )
    parser.add_argument(
        "--checkpoint", type=Path, default=Path("weights/tiny/transposer_tiny.ckpt")
    )
    parser.add_argument("--config", type=Path, default=Path("configs/transposer_tiny.yaml"))
    parser.add_argument("--batches", type=int, default=6)
    parser.add_argument("--iterations", type=int, default=4)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    if args.batches < 2:
        parser.error("--batches must be at least 2 (the first is a warm-up)")
    for name in ("iterations", "threads"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be at least 1")
    return args


if __name__ == "__main__":
    main()
