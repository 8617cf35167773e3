"""A Lightning callback for tests that need a run caught mid-batch: it announces each batch on
stderr and then holds it for ``seconds`` (a stand-in for a batch that takes minutes, like a real
scan's test batch)."""

import sys
import time

from lightning.pytorch import Callback

ANNOUNCEMENT = "slow batch started"


class SlowBatch(Callback):
    def __init__(self, seconds: float = 120.0):
        self.seconds = seconds

    def _hold(self) -> None:
        print(ANNOUNCEMENT, file=sys.stderr, flush=True)
        time.sleep(self.seconds)

    def on_train_batch_start(self, trainer, module, batch, batch_idx):
        if trainer.current_epoch >= 1:  # after epoch 0 and its checkpoint
            self._hold()

    def on_test_batch_start(self, trainer, module, batch, batch_idx, dataloader_idx=0):
        self._hold()

    def on_predict_batch_start(self, trainer, module, batch, batch_idx, dataloader_idx=0):
        self._hold()
