# DeepDDF for the cabinet category with the paper's settings (main text + supplement A.2).
# Data: ShapeNetCore v2 at $SHAPENET_ROOT (<root>/<synset>/<model_id>/models/model_normalized.obj);
# without it, fit stops with an error; --data.init_args.source=procedural trains on the embedded
# procedural cabinets instead (1,000 of them at 512²).
#   SHAPENET_ROOT=/data/ShapeNetCore.v2 python cli.py fit --config configs/deepddf_cabinet.yaml
seed_everything: 0
trainer:
  max_epochs: 10000  # supplement A.2: 3,000 for tables, 10,000 for the other categories
  accelerator: auto
  devices: auto
  precision: 32-true  # bf16-mixed keeps the inverse depth but degrades neighbour-ray normals (docs/benchmarks.md)
  check_val_every_n_epoch: 100
  default_root_dir: outputs/deepddf_cabinet
  logger:
    class_path: lightning.pytorch.loggers.WandbLogger
    init_args:
      project: transposer
      name: deepddf_cabinet
      offline: true
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint  # the best epoch: best-epoch=N.ckpt
      init_args:
        filename: best-{epoch}
        monitor: val/inverse_depth_l1
        mode: min
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint  # every epoch: last.ckpt, to resume from
      init_args:
        save_last: true
        save_on_train_epoch_end: true
model:
  class_path: lightning_modules.deepddf_module.DeepDDFModule
  init_args:
    network: {}            # the paper's network (networks.deepddf_config.DeepDDFConfig defaults)
    lr_network: 1.0e-4
    lr_latents: 5.0e-4
    lambda_normal: 1.0e-2
    lambda_latent: 1.0e-4
    rays_per_view: 12288   # ≈ 0.2 × mask pixels + 0.002 × the others of a 512² view
    inside_probability: 0.2
    outside_probability: 2.0e-3
    inference_steps: 200   # supplement A.4
    inference_lr: 1.0e-3
    fusion_views_size: 256
data:
  class_path: datamodules.deepddf_views.DeepDDFDataModule
  init_args:
    category: cabinet
    source: shapenet   # `procedural`: the embedded furniture (then leave SHAPENET_ROOT unset)
    shapenet_root: ${oc.env:SHAPENET_ROOT,null}
    views_per_instance: 200
    image_size: 512
    fov_degrees: 60.0
    test_image_size: 256
    batch_size: 15
    num_workers: 4
