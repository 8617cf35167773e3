"""A Lightning callback for tests that read what a run logged: at the end of validation and of test,
rank 0 writes the epoch's logged metrics (after their sync across processes) to
``<trainer.default_root_dir>/logged_metrics.json``."""

import json
from pathlib import Path

from lightning.pytorch import Callback

FILE = "logged_metrics.json"


class LoggedMetrics(Callback):
    def _write(self, trainer) -> None:
        if trainer.is_global_zero:
            metrics = {key: float(value) for key, value in trainer.callback_metrics.items()}
            (Path(trainer.default_root_dir) / FILE).write_text(json.dumps(metrics, indent=1))

    def on_validation_end(self, trainer, module) -> None:
        self._write(trainer)

    def on_test_end(self, trainer, module) -> None:
        self._write(trainer)
