# TransPoser without decoder (the paper's ablation), added after a TransPoser config:
#   python cli.py fit --config configs/transposer_chair.yaml --config configs/ablations/no_decoder.yaml
model:
  init_args:
    use_decoder: false
