# TransPoser + gradient step on z — not in the paper: Δz also steps along the normalised descent direction of the observation objective at the current pose, by a learned length (docs/latent_update.md)
# Added after a TransPoser config:
#   python cli.py fit --config configs/transposer_tiny.yaml --config configs/ablations/latent_gradient.yaml
# or on the command line: --model.latent_gradient_step 0.1 (the initial step length; 0 switches it off)
model:
  init_args:
    network:
      latent_gradient_step: 0.1   # untrained, 6 such steps at the true pose close 38 % of the S gap (docs/latent_update.md)
