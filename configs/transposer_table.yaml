# TransPoser for the table category with the paper's settings (supplement B). Needs the category's DeepDDF:
#   python cli.py fit --config configs/deepddf_table.yaml   (writes outputs/deepddf_table/checkpoints/last.ckpt)
#   python cli.py fit --config configs/transposer_table.yaml [--config configs/ablations/no_decoder.yaml]
# ShapeNet via $SHAPENET_ROOT as for DeepDDF (the same instances and split); without it, an error
# (--data.init_args.source=procedural: the embedded furniture, as the DeepDDF run must have used).
seed_everything: 0
trainer:
  max_epochs: 512
  accelerator: auto
  devices: auto
  check_val_every_n_epoch: 4
  default_root_dir: outputs/transposer_table
  logger:
    class_path: lightning.pytorch.loggers.WandbLogger
    init_args:
      project: transposer
      name: transposer_table
      offline: true
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint  # the best epoch: best-epoch=N.ckpt
      init_args:
        filename: best-{epoch}
        monitor: val/loss_after_curriculum  # "the one with the minimum validation loss", once the curriculum ended
        mode: min
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint  # every epoch: last.ckpt, to resume from
      init_args:
        save_last: true
        save_on_train_epoch_end: true
    - class_path: lightning_modules.estimate_writer.EstimateWriter  # predict: <root>/predictions/*.jsonl
model:
  class_path: lightning_modules.transposer_module.TransPoserModule
  init_args:
    deepddf_checkpoint: ${oc.env:DEEPDDF_CHECKPOINT,outputs/deepddf_table/checkpoints/last.ckpt}
    network: {}              # the paper's sizes (networks.transposer_config.TransPoserConfig)
    lr: 1.0e-4
    iterations: 10
    views_every: 2
    warmup_iterations: 5
    warmup_epochs: 80
    # loss weights λ_p … λ_z: the paper's (PAPER_WEIGHTS in estimation/transposer_losses.py)
    crop_size: 128
    lambda_r: 0.1  # supplement B: λ_r 0.1 for tables
data:
  class_path: datamodules.trajectories.TrajectoryDataModule
  init_args:
    category: table
    source: shapenet   # `procedural`: the embedded furniture (then leave SHAPENET_ROOT unset)
    shapenet_root: ${oc.env:SHAPENET_ROOT,null}
    scan2cad_annotations: ${oc.env:SCAN2CAD_ANNOTATIONS,null}  # symmetry labels of the ShapeNet models
    image_size: 128
    fov_degrees: 50.0
    views_per_trajectory: 5
    val_trajectories_per_instance: 8
    test_trajectories_per_instance: 16
    batch_size: 16
    num_workers: 4
