"""SIGTERM (a scheduler's time limit, ``timeout``) ends ``cli.py`` within 30 s with exit status 143,
whatever the subcommand is doing. Before, Lightning logged "Received SIGTERM" and went on to the end
of the current batch (a real scan's test batch: minutes), then exited 0. Real processes of the
command line, signalled mid-batch: a test callback (``tests/slow_batch_callback.py``) holds each
batch for two minutes."""

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from app.demo_stages import data_overrides
from tests.slow_batch_callback import ANNOUNCEMENT
from tests.test_run_folders import TINY

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "weights" / "tiny" / "transposer_tiny.ckpt"


def signalled_mid_loop(
    args: list[str], marker: str = ANNOUNCEMENT, start_timeout: float = 400.0
) -> tuple[int, float, str]:
    """Run ``cli.py args`` with the slow-batch callback, send SIGTERM once its ``marker`` shows in
    stderr, and return ``(exit status, seconds from the signal to the exit, stderr)``."""
    args = [*args, "--trainer.callbacks+=tests.slow_batch_callback.SlowBatch"]
    process = subprocess.Popen(
        [sys.executable, "cli.py", *args],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    seen: list[str] = []

    def read() -> (
        None
    ):  # os.read returns what the pipe holds (a buffered read would wait for a full block)
        while chunk := os.read(process.stderr.fileno(), 4096):
            seen.append(chunk.decode(errors="replace"))

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    deadline = time.monotonic() + start_timeout
    while marker not in "".join(seen):
        if process.poll() is not None or time.monotonic() > deadline:
            process.kill()
            pytest.fail(
                f"never reached {marker!r} (exit {process.poll()}):\n{''.join(seen)[-3000:]}"
            )
        time.sleep(0.2)
    signalled = time.monotonic()
    process.send_signal(signal.SIGTERM)
    try:
        status = process.wait(timeout=60)
    except subprocess.TimeoutExpired:
        process.kill()
        pytest.fail("still running 60 s after SIGTERM")
    reader.join(timeout=5)
    return status, time.monotonic() - signalled, "".join(seen)


def shipped_transposer(subcommand: str, root: Path) -> list[str]:
    """``cli.py`` arguments of ``subcommand`` on the shipped TransPoser and its data, one trajectory
    per chair."""
    return [
        subcommand,
        "--config",
        "configs/transposer_tiny.yaml",
        f"--ckpt_path={SHIPPED}",
        f"--trainer.default_root_dir={root}",
        "--trainer.logger=false",
        *data_overrides(SHIPPED),
        "--data.init_args.test_trajectories_per_instance=1",
    ]


def test_sigterm_during_test_ends_it_at_once_with_status_143(tmp_path):
    status, seconds, _ = signalled_mid_loop(shipped_transposer("test", tmp_path))
    assert status == 128 + signal.SIGTERM and seconds < 30
    assert not (tmp_path / "summary" / "test_errors.json").exists()  # stopped mid-test, no report


@pytest.mark.slow
def test_sigterm_during_fit_ends_it_with_status_143_and_keeps_its_checkpoint(tmp_path):
    args = ["fit", *TINY, f"--trainer.default_root_dir={tmp_path}", "--trainer.max_epochs=3"]
    status, seconds, _ = signalled_mid_loop(args)  # in epoch 1, after epoch 0's checkpoint
    assert status == 128 + signal.SIGTERM and seconds < 30
    assert (tmp_path / "checkpoints" / "last.ckpt").is_file()


@pytest.mark.slow
def test_sigterm_during_predict_ends_it_with_status_143(tmp_path):
    status, seconds, _ = signalled_mid_loop(shipped_transposer("predict", tmp_path))
    assert status == 128 + signal.SIGTERM and seconds < 30
