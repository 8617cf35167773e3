"""Random states in the checkpoint, so that a resumed ``fit`` continues as the uninterrupted run
would have.

Lightning restores the model, the optimiser, the loops' progress and the callbacks, but not the
random number generators: a run resumed from ``last.ckpt`` draws other rays, views and initial
estimates than the run that wrote it went on to draw (the tiny DeepDDF's validation at epoch 1:
0.3617 resumed against 0.3900 uninterrupted). :class:`RandomStateCheckpoint` stores torch's CPU (and
CUDA) generators, numpy's global generator and Python's ``random`` with every checkpoint and sets
them back when a fit resumes from one; the data samplers draw from these (or from generators seeded
by the epoch), so the resumed epochs repeat the uninterrupted ones. ``cli.py fit`` adds it to every
run.
"""

from __future__ import annotations

import random

import numpy as np
import torch
from lightning.pytorch import Callback


class RandomStateCheckpoint(Callback):
    """Saves the process's random states with each checkpoint and restores them on resume (module
    docstring). States are stored as tensors and plain numbers (a checkpoint loads with
    ``weights_only``)."""

    def state_dict(self) -> dict:
        kind, keys, position, has_gauss, gauss = np.random.get_state()
        version, python_state, gauss_next = random.getstate()
        return {
            "torch": torch.get_rng_state(),
            "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
            "numpy": {
                "kind": kind,
                "keys": torch.from_numpy(keys.astype(np.int64)),
                "position": int(position),
                "has_gauss": int(has_gauss),
                "gauss": float(gauss),
            },
            "python": {"version": version, "state": list(python_state), "gauss_next": gauss_next},
        }

    def load_state_dict(self, state: dict) -> None:
        torch.set_rng_state(state["torch"])
        if state["cuda"] and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(state["cuda"])
        numpy = state["numpy"]
        np.random.set_state(
            (
                numpy["kind"],
                numpy["keys"].numpy().astype(np.uint32),
                numpy["position"],
                numpy["has_gauss"],
                numpy["gauss"],
            )
        )
        python = state["python"]
        random.setstate((python["version"], tuple(python["state"]), python["gauss_next"]))
