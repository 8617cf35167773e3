# w/o m^t_{K^t} — no current-view token among the decoder queries (supplement B.6, ablation table)
# Added after a TransPoser config:
#   python cli.py fit --config configs/transposer_chair.yaml --config configs/ablations/no_current_view_token.yaml
# or, the same switch on the command line: --model.use_current_view_token false
model:
  init_args:
    network:
      use_current_view_token: false
