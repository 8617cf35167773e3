# w/o NOCS — depth + mask images instead of surface maps (supplement B.6, ablation table)
# Added after a TransPoser config:
#   python cli.py fit --config configs/transposer_chair.yaml --config configs/ablations/no_nocs.yaml
# or, the same switch on the command line: --model.use_nocs false
model:
  init_args:
    network:
      use_nocs: false
