# Tiny TransPoser on the embedded procedural chairs, on the CPU. Needs the tiny DeepDDF first:
#   python cli.py fit --config configs/deepddf_tiny.yaml
#   python cli.py fit --config configs/transposer_tiny.yaml
#   python cli.py test --config configs/transposer_tiny.yaml --ckpt_path outputs/transposer_tiny/checkpoints/best-epoch=N.ckpt
# (`python cli.py demo` runs all three.) Budget: 30 epochs of 20 batches of 4 trajectories (4 iterations per
# trajectory for 21 epochs, then 6: 2,760 optimiser steps). The shipped weights add the training recipe
# configs/recipes/bounded_starts.yaml to the fit (`make reproduce`); the measured time and errors: docs/benchmarks.md.
# data.num_procedural and data.seed must be the DeepDDF run's (its latent table indexes those instances).
seed_everything: 0
trainer:
  max_epochs: 30
  accelerator: auto
  devices: 1
  log_every_n_steps: 5
  check_val_every_n_epoch: 10
  num_sanity_val_steps: 0
  default_root_dir: outputs/transposer_tiny
  logger:
    class_path: lightning.pytorch.loggers.WandbLogger
    init_args:
      project: transposer
      name: transposer_tiny_chair
      offline: true
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint  # the best epoch: best-epoch=N.ckpt
      init_args:
        filename: best-{epoch}
        monitor: val/loss_after_curriculum  # the minimum validation loss once the curriculum ended
        mode: min
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint  # every epoch: last.ckpt, to resume from
      init_args:
        save_last: true
        save_on_train_epoch_end: true
    - class_path: lightning_modules.estimate_writer.EstimateWriter  # predict: <root>/predictions/*.jsonl
model:
  class_path: lightning_modules.transposer_module.TransPoserModule
  init_args:
    deepddf_checkpoint: outputs/deepddf_tiny/checkpoints/last.ckpt
    network:
      d_model: 64
      d_ff: 128
      attention_heads: 4
      encoder_layers: 2
      decoder_layers: 2
      backbone_width: 8
      head_hidden: 64
      dropout: 0.0   # the paper's 0.1 slowed learning at this budget: val loss 13.6 vs 9.8 at epoch 39
    lr: 1.0e-4   # the paper's; 1e-3 diverged within 8 epochs in an early tiny run (commit 3aeb11a)
    iterations: 6
    warmup_iterations: 4
    warmup_epochs: 21
    crop_size: 64
    fusion_views_size: 48
    chamfer_points: 3000
data:
  class_path: datamodules.trajectories.TrajectoryDataModule
  init_args:
    category: chair
    source: procedural   # the embedded furniture generator (never ShapeNet, whatever $SHAPENET_ROOT says)
    num_procedural: 128
    image_size: 64
    views_per_trajectory: 3
    val_trajectories_per_instance: 1
    test_trajectories_per_instance: 8
    val_fraction: 0.25   # 77 training / 29 validation chairs of DeepDDF's 106
    batch_size: 4
    num_workers: 0
