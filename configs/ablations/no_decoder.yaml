# w/o Dec. — TransPoser without its decoder: the encoder outputs are pooled (Table 3)
# Added after a TransPoser config:
#   python cli.py fit --config configs/transposer_chair.yaml --config configs/ablations/no_decoder.yaml
# or, the same switch on the command line: --model.use_decoder false
model:
  init_args:
    network:
      use_decoder: false
