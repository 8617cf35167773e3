# The learned optimiser's training recipe on the tiny config (an overlay: --config configs/transposer_tiny.yaml
# --config configs/recipes/bounded_starts.yaml): training starts turned from the truth by U[0°, 90°] about a
# random axis (the authors' code; a sixth of them within 15°, which teaches the fixed point at the truth), and
# 4.6× the optimiser steps (120 epochs of 20 batches: 4 iterations for 40 epochs, then 6: 12,800 steps).
# Validation (every 5 epochs, for the learning curve) starts the same way; test from any start with
# --model.init_args.init_rotation=haar|axis_angle|yaw and init_rotation_max_deg. Why: docs/benchmarks.md.
trainer:
  max_epochs: 120
  check_val_every_n_epoch: 5
model:
  init_args:
    init_rotation: axis_angle
    init_rotation_max_deg: 90.0
    warmup_epochs: 40
