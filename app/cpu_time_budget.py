"""Stop a fit after a budget of CPU time, so that two models are compared at equal training compute.

Lightning's ``max_time`` counts wall-clock time, which on a shared machine depends on what else
runs. This callback counts the training process's CPU time (``time.process_time``: every thread of
this process, not its data-loader workers) and stops the fit at the end of the first training batch
past the budget. The time spent so far is saved with every checkpoint, so a fit resumed from
``last.ckpt`` goes on counting from there.

    python cli.py fit --config configs/deepsdf_tiny.yaml \\
        --trainer.callbacks+=app.cpu_time_budget.CPUTimeBudget --trainer.callbacks.hours=1
"""

from __future__ import annotations

import time

from lightning.pytorch import Callback, LightningModule, Trainer


class CPUTimeBudget(Callback):
    """Ends the fit once its CPU time (summed over resumed runs) exceeds ``hours``.

    Args:
        hours: the budget in CPU-hours of the training process (> 0).
    """

    def __init__(self, hours: float) -> None:
        if not hours > 0:
            raise ValueError(f"CPUTimeBudget: hours must be > 0, got {hours!r}")
        self.budget_seconds = hours * 3600.0
        self.spent_before = 0.0  # CPU seconds of the runs this fit resumed from
        self._started: float | None = None

    @property
    def spent_seconds(self) -> float:
        """CPU seconds used by this fit so far, resumed runs included."""
        running = 0.0 if self._started is None else time.process_time() - self._started
        return self.spent_before + running

    def on_train_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        self._started = time.process_time()

    def on_train_batch_end(
        self, trainer: Trainer, pl_module: LightningModule, outputs, batch, batch_idx: int
    ) -> None:
        exhausted = trainer.strategy.reduce_boolean_decision(
            self.spent_seconds >= self.budget_seconds, all=False
        )
        if exhausted and not trainer.should_stop:
            trainer.should_stop = True
            pl_module.print(
                f"CPUTimeBudget: {self.spent_seconds / 3600:.3f} of {self.budget_seconds / 3600:g} "
                f"CPU-hours spent at epoch {trainer.current_epoch}, step {trainer.global_step}: "
                "stopping"
            )

    def on_train_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        self.spent_before, self._started = self.spent_seconds, None

    def state_dict(self) -> dict:
        return {"spent_seconds": self.spent_seconds}

    def load_state_dict(self, state: dict) -> None:
        self.spent_before = float(state["spent_seconds"])
        self._started = None
