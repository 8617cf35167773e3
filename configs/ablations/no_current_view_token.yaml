# TransPoser without current view token (the paper's ablation), added after a TransPoser config:
#   python cli.py fit --config configs/transposer_chair.yaml --config configs/ablations/no_current_view_token.yaml
model:
  init_args:
    use_current_view_token: false
