"""The fit's ``config.yaml``, taken back when the fit fails before its run left anything else.

LightningCLI's ``SaveConfigCallback`` writes ``config.yaml`` in the callbacks' ``setup``, after the
datamodule's ``setup`` and before the module's; a refusal in the module's ``setup`` or
``on_fit_start`` (a DeepDDF of other shapes, plain DDP for TransPoser) then left a folder that
"holds a run" (:func:`run_folders.run_evidence`), and the corrected rerun was refused for it.
:class:`RunConfigCallback` removes a ``config.yaml`` that this fit wrote into a folder without one
when the fit stops with an exception (or a signal's ``SystemExit``) while the folder holds nothing
else of a run: no checkpoint in a checkpoint callback's ``dirpath``, no
``summary/val_history.jsonl``.
"""

from __future__ import annotations

import sys
from pathlib import Path

from lightning.pytorch.cli import SaveConfigCallback

from app.run_folders import run_evidence
from lightning_modules.run_outputs import summary_folder


class RunConfigCallback(SaveConfigCallback):
    """``SaveConfigCallback`` whose fit's ``config.yaml`` goes again with a fit that failed before
    it left a checkpoint or a validation record (module docstring)."""

    written: Path | None = None
    """The ``config.yaml`` this fit wrote where there was none (rank 0 only), else None."""

    def setup(self, trainer, pl_module, stage: str) -> None:
        # trainer.log_dir without its broadcast
        path = summary_folder(trainer).parent / self.config_filename
        fresh = (
            stage == "fit"
            and trainer.is_global_zero
            and not self.already_saved
            and not path.exists()
        )
        super().setup(trainer, pl_module, stage)
        self.written = path if fresh and path.is_file() else None

    def on_exception(self, trainer, pl_module, exception: BaseException) -> None:
        if self.written is None:
            return
        checkpoint_dirs = [
            Path(callback.dirpath)
            for callback in trainer.checkpoint_callbacks
            if getattr(callback, "dirpath", None)
        ]
        if run_evidence(self.written.parent, checkpoint_dirs) == [self.written]:
            self.written.unlink()
            print(
                "the fit stopped before it wrote a checkpoint or a validation record: removed "
                f"its {self.written}, so the folder can take the corrected run",
                file=sys.stderr,
            )
        self.written = None
