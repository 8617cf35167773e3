# The shipped TransPoser's second training stage, an overlay after configs/recipes/bounded_starts.yaml: 60 more
# epochs (7,200 steps) from the first stage's kept network, --model.init_args.init_weights=<its best-epoch=N.ckpt>
# (`make reproduce` passes it), a fresh optimiser, all 6 iterations from the start, and the rotation losses
# weighted 10x. The kept checkpoint (the lowest val/loss_after_curriculum) is the shipped one. Measured: from haar
# the median final rotation error 42.0 -> 29.1 deg, and with 16 starts 13.6 -> 10.4 deg (73 % within 15 deg);
# within 90 deg of the truth unchanged within the noise (docs/benchmarks.md, "What holds the estimate 12 deg
# from the truth").
trainer:
  max_epochs: 60
model:
  init_args:
    warmup_epochs: 0
    lambda_g: 10.0
    lambda_r: 10.0
