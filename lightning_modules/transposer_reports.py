"""TransPoser's test report: the per-iteration errors as a table and the paper's convergence plot."""

from __future__ import annotations

from pathlib import Path

from lightning.pytorch import LightningModule
from lightning.pytorch.loggers import WandbLogger

from lightning_modules.run_outputs import summary_dir

LABELS = {"T": "translation MSE (×10⁻²)", "R": "rotation, Riemannian (×10⁻¹ rad)", "S": "shape, Chamfer (×10⁻³)"}


def convergence_table(curves: dict[str, list[float]]) -> str:
    """Markdown table: one row per iteration (0 = the initial estimate), columns T, R, S."""
    names = list(curves)
    lines = ["| iteration | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    for t in range(len(next(iter(curves.values())))):
        lines.append(f"| {t} | " + " | ".join(f"{curves[n][t]:.3f}" for n in names) + " |")
    return "\n".join(lines) + "\n"


def write_convergence_report(module: LightningModule, curves: dict[str, list[float]], title: str) -> Path | None:
    """Write ``summary/test_convergence.{md,png}`` (rank 0) and log the plot to wandb."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not module.trainer.is_global_zero:
        return None
    folder = summary_dir(module)
    (folder / "test_convergence.md").write_text(f"# {title}\n\n" + convergence_table(curves))
    figure, axes = plt.subplots(1, len(curves), figsize=(4 * len(curves), 3.2))
    for axis, (name, values) in zip(axes, curves.items(), strict=True):
        axis.plot(range(len(values)), values, marker="o")
        axis.set_xlabel("iteration")
        axis.set_ylabel(LABELS.get(name, name))
        axis.grid(alpha=0.3)
    figure.suptitle(title)
    figure.tight_layout()
    path = folder / "test_convergence.png"
    figure.savefig(path, dpi=100)
    plt.close(figure)
    if isinstance(module.logger, WandbLogger):
        module.logger.log_image(key="test/convergence", images=[str(path)], step=module.global_step)
    return path
