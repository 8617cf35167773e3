# TransPoser without camera pe (the paper's ablation), added after a TransPoser config:
#   python cli.py fit --config configs/transposer_chair.yaml --config configs/ablations/no_camera_pe.yaml
model:
  init_args:
    use_camera_pe: false
