"""The CPU-time budget stops a fit once its process has used the budget, and a resumed fit goes on
counting. The process clock is replaced by one that only training steps advance (one second each),
so the counts are exact."""

import lightning
import pytest
from lightning.pytorch.demos.boring_classes import BoringModel

from app import cpu_time_budget
from app.cpu_time_budget import CPUTimeBudget


class StepClock:
    """A process clock that advances by one second per training step and not otherwise."""

    def __init__(self) -> None:
        self.seconds = 100.0

    def __call__(self) -> float:
        return self.seconds


class OneSecondSteps(BoringModel):
    def __init__(self, clock: StepClock) -> None:
        super().__init__()
        self.clock = clock

    def training_step(self, batch, batch_idx):
        self.clock.seconds += 1.0
        return super().training_step(batch, batch_idx)


@pytest.fixture
def clock(monkeypatch):
    clock = StepClock()
    monkeypatch.setattr(cpu_time_budget.time, "process_time", clock)
    return clock


def fit(
    tmp_path, clock, budget: CPUTimeBudget, ckpt_path=None, max_epochs: int = 5
) -> lightning.Trainer:
    trainer = lightning.Trainer(
        default_root_dir=tmp_path,
        max_epochs=max_epochs,
        limit_train_batches=4,
        limit_val_batches=0,
        logger=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        enable_checkpointing=False,
        callbacks=[budget],
    )
    trainer.fit(OneSecondSteps(clock), ckpt_path=ckpt_path)
    return trainer


def test_the_fit_stops_at_the_first_batch_past_the_budget(tmp_path, clock):
    budget = CPUTimeBudget(hours=5.5 / 3600)
    trainer = fit(tmp_path, clock, budget)
    # the sixth batch crossed 5.5 s: mid-way through the second epoch of five
    assert trainer.global_step == 6
    assert budget.spent_seconds == 6.0


def test_a_resumed_fit_counts_the_time_of_the_run_it_resumes(tmp_path, clock):
    first = fit(tmp_path, clock, CPUTimeBudget(hours=1.0), max_epochs=1)  # 4 batches, 4 s
    checkpoint = tmp_path / "first.ckpt"
    first.save_checkpoint(checkpoint)
    clock.seconds += 1000.0  # time passes between the runs; it is not training time
    resumed_budget = CPUTimeBudget(hours=5.5 / 3600)
    resumed = fit(tmp_path, clock, resumed_budget, ckpt_path=checkpoint)
    assert resumed.global_step == 6  # two more batches: the first run's 4 s counted
    assert resumed_budget.spent_seconds == 6.0


def test_a_budget_must_be_positive():
    with pytest.raises(ValueError, match="hours must be > 0"):
        CPUTimeBudget(hours=0)
