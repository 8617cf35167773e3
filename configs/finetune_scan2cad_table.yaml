# TransPoser fine-tuned on Scan2CAD tables in ScanNet (the paper's supplement, real data), then tested:
# the benchmark's CSVs, Table 5 (both center conventions) and the shape accuracy in <root>/summary/scan2cad/.
#   SCANNET_ROOT=/data/scannet/scans SCANNET_SPLITS=/data/scannet/splits SHAPENET_ROOT=/data/ShapeNetCore.v2 \
#   SCAN2CAD_ANNOTATIONS=/data/scan2cad/full_annotations.json SCAN2CAD_APPEARANCES=/data/scan2cad/cad_appearances.json \
#   TRANSPOSER_CHECKPOINT=outputs/transposer_table/checkpoints/best-epoch=N.ckpt \
#   python cli.py fit --config configs/finetune_scan2cad_table.yaml
#   python cli.py test --config configs/finetune_scan2cad_table.yaml --ckpt_path outputs/finetune_scan2cad_table/checkpoints/best-epoch=M.ckpt
# (docs/real_data.md: the data layout, what is skipped and why, `python -m datamodules.scan2cad inspect`.)
seed_everything: 0
trainer:
  max_epochs: 100
  accelerator: auto
  devices: auto
  check_val_every_n_epoch: 1
  num_sanity_val_steps: 0
  default_root_dir: outputs/finetune_scan2cad_table
  logger:
    class_path: lightning.pytorch.loggers.WandbLogger
    init_args:
      project: transposer
      name: finetune_scan2cad_table
      offline: true
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint  # "the model that achieved the highest validation accuracy"
      init_args:
        filename: best-{epoch}
        monitor: val/loss    # the validation loss stands in for the accuracy (both at the last iteration)
        mode: min
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint  # every epoch: last.ckpt, to resume from
      init_args:
        save_last: true
        save_on_train_epoch_end: true
    - class_path: lightning_modules.estimate_writer.EstimateWriter  # predict: <root>/predictions/*.jsonl (first-camera frame)
    - class_path: lightning_modules.scan2cad_outputs.Scan2CADBenchmarkWriter  # test: <root>/summary/scan2cad/
model:
  class_path: lightning_modules.transposer_module.TransPoserModule  # on real scans: the data decides the start and targets
  init_args:
    init_weights: ${oc.env:TRANSPOSER_CHECKPOINT,outputs/transposer_table/checkpoints/last.ckpt}
    lr: 1.0e-5
    iterations: 10
    views_every: 2
    warmup_iterations: 10   # no curriculum
    warmup_epochs: 0
    # loss weights λ_p … λ_z: the paper's (PAPER_WEIGHTS in estimation/transposer_losses.py)
    lambda_r: 0.1  # supplement B: λ_r 0.1 for tables
data:
  class_path: datamodules.scan2cad.Scan2CADDataModule
  init_args:
    category: table
    scannet_root: ${oc.env:SCANNET_ROOT,null}
    annotations: ${oc.env:SCAN2CAD_ANNOTATIONS,null}
    appearances: ${oc.env:SCAN2CAD_APPEARANCES,null}
    shapenet_root: ${oc.env:SHAPENET_ROOT,null}
    splits_dir: ${oc.env:SCANNET_SPLITS,null}
    train_split: train   # scannetv2_train.txt
    val_split: val
    test_split: val      # test on the annotated validation scans: Scan2CAD's test scans are hidden
    views: 5
    segment_length: 0.5
    mask_tolerance: 0.1
    min_mask_pixels: 400
    cache_dir: outputs/scan2cad_frames
    cad_latent_dir: outputs/cad_latents   # each CAD's fitted DeepDDF latent (the targets)
    batch_size: 4
    num_workers: 4
