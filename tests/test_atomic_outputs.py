"""An interrupted run leaves the previous complete output: predictions go to ``<name>.partial``
until predict ends; summaries, reports and histories are written to ``<name>.tmp`` and renamed over
the file."""

import json
import os
from types import SimpleNamespace

import matplotlib.figure
import pytest
import torch
from lightning.pytorch import Callback, LightningModule, Trainer
from torch.utils.data import DataLoader

from lightning_modules import run_outputs, transposer_reports
from lightning_modules.estimate_writer import EstimateWriter
from reports.files import written_figure


class Killed(RuntimeError):
    """Stands in for the process being killed at that point."""


class IdentityEstimates(LightningModule):
    """What TransPoserModule.predict_step returns, for trajectories 0 … n-1 (the writer's input)."""

    def __init__(self, offset: float = 0.0):
        super().__init__()
        self.offset = offset

    def predict_step(self, batch, batch_idx):
        size = len(batch)
        return {
            "key": [f"chair/{int(i)}" for i in batch],
            "instance": batch,
            "trajectory": batch,
            "rotation": torch.eye(3).expand(size, 3, 3, 3),
            "translation": torch.full((size, 3, 3), self.offset),
            "scale": torch.ones(size, 3, 3),
            "latent": torch.zeros(size, 4),
            "score": torch.full((size,), 0.5),
            "start": torch.zeros(size, dtype=torch.long),
        }


class KillAtBatch(Callback):
    def __init__(self, batch: int):
        self.batch = batch

    def on_predict_batch_end(self, trainer, module, outputs, batch, batch_idx, dataloader_idx=0):
        if batch_idx == self.batch:
            raise Killed("killed mid-predict")


def predict(root, offset, *callbacks):
    writer = EstimateWriter()
    trainer = Trainer(
        default_root_dir=root,
        logger=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        accelerator="cpu",
        callbacks=[writer, *callbacks],
    )
    trainer.predict(
        IdentityEstimates(offset),
        DataLoader(torch.arange(6), batch_size=2),
        return_predictions=False,
    )


def test_a_killed_predict_keeps_the_previous_estimates_and_leaves_its_own_as_partial(tmp_path):
    final = tmp_path / "predictions" / "estimates_rank0.jsonl"
    partial = tmp_path / "predictions" / "estimates_rank0.jsonl.partial"
    predict(tmp_path, 1.0)
    complete = final.read_text()
    assert len(complete.splitlines()) == 6 and not partial.exists()
    with pytest.raises(Killed):
        predict(tmp_path, 2.0, KillAtBatch(1))
    assert final.read_text() == complete  # the previous run's, whole
    written = [json.loads(line) for line in partial.read_text().splitlines()]
    # batches 0 and 1, then the kill
    assert [record["trajectory"] for record in written] == [
        0,
        1,
        2,
        3,
    ]
    assert written[0]["per_iteration"][0]["translation"] == [2.0, 2.0, 2.0]
    predict(tmp_path, 3.0)  # a complete run replaces both
    records = [json.loads(line) for line in final.read_text().splitlines()]
    assert len(records) == 6 and records[-1]["per_iteration"][0]["translation"] == [3.0, 3.0, 3.0]
    assert not partial.exists()


@pytest.fixture
def module(tmp_path):
    """What the summary writers read of a LightningModule: a rank-0 trainer without a logger."""
    trainer = SimpleNamespace(loggers=[], default_root_dir=str(tmp_path), is_global_zero=True)
    return SimpleNamespace(trainer=trainer, logger=None, global_step=0)


def kill_before_rename(monkeypatch):
    """From now on the process dies after writing a new file's content, before it replaces the old
    file."""

    def killed(*args, **kwargs):
        raise Killed("killed before the rename")

    monkeypatch.setattr(os, "replace", killed)


def test_an_interrupted_json_summary_leaves_the_previous_one(module, monkeypatch):
    path = run_outputs.write_json(module, "test_errors.json", {"T": [1.0, 0.5]})
    kill_before_rename(monkeypatch)
    with pytest.raises(Killed):
        run_outputs.write_json(module, "test_errors.json", {"T": [9.0, 9.0]})
    assert json.loads(path.read_text()) == {"T": [1.0, 0.5]}
    # no temporary left behind
    assert sorted(p.name for p in path.parent.iterdir()) == ["test_errors.json"]


def test_an_interrupted_history_append_keeps_every_earlier_line(module, monkeypatch):
    for epoch in range(3):
        path = run_outputs.append_json_line(module, "val_history.jsonl", {"epoch": epoch})
    before = path.read_text()
    assert [json.loads(line)["epoch"] for line in before.splitlines()] == [0, 1, 2]
    kill_before_rename(monkeypatch)
    with pytest.raises(Killed):
        run_outputs.append_json_line(module, "val_history.jsonl", {"epoch": 3})
    assert path.read_text() == before


def test_a_report_interrupted_while_saving_its_plot_leaves_the_previous_plot(module, monkeypatch):
    curves = {"T": [2.0, 1.0], "R": [3.0, 2.0], "S": [1.0, 1.0]}
    plot = transposer_reports.write_convergence_report(module, curves, "first")
    table = plot.with_name("test_convergence.md")
    previous_plot = plot.read_bytes()

    def torn_savefig(figure, target, *args, **kwargs):  # half a PNG reaches the file, then the kill
        with open(target, "wb") as stream:
            stream.write(previous_plot[: len(previous_plot) // 2])
        raise Killed("killed while saving the plot")

    with monkeypatch.context() as patch:
        patch.setattr(matplotlib.figure.Figure, "savefig", torn_savefig)
        with pytest.raises(Killed):
            transposer_reports.write_convergence_report(module, curves, "second")
    assert plot.read_bytes() == previous_plot
    assert table.read_text().startswith("# second")  # written whole before the plot
    kill_before_rename(monkeypatch)
    with pytest.raises(Killed):
        transposer_reports.write_convergence_report(module, curves, "third")
    assert table.read_text().startswith("# second") and plot.read_bytes() == previous_plot
    assert sorted(p.name for p in plot.parent.iterdir()) == [
        "test_convergence.md",
        "test_convergence.png",
    ]


def test_a_written_figure_is_saved_when_its_block_ends_and_closed_either_way(tmp_path):
    import matplotlib.pyplot as plt
    from PIL import Image

    before = len(plt.get_fignums())
    with written_figure(tmp_path / "ok.png", dpi=50, figsize=(2, 1)) as figure:
        figure.subplots().plot([0, 1], [1, 0])
    assert Image.open(tmp_path / "ok.png").size == (100, 50)
    with pytest.raises(RuntimeError, match="drawing failed"):
        with written_figure(tmp_path / "failed.png") as figure:
            raise RuntimeError("drawing failed")
    assert not (tmp_path / "failed.png").exists() and len(plt.get_fignums()) == before
