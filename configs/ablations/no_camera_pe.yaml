# w/o Camera PE — no viewing-condition encoding W_PE (supplement B.6, ablation table)
# Added after a TransPoser config:
#   python cli.py fit --config configs/transposer_chair.yaml --config configs/ablations/no_camera_pe.yaml
# or, the same switch on the command line: --model.use_camera_pe false
model:
  init_args:
    network:
      use_camera_pe: false
