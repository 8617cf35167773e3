# Baseline based on Ma et al. — per-view backbone + MLP heads, updates averaged over the views (Table 3)
# Added after a TransPoser config:
#   python cli.py fit --config configs/transposer_chair.yaml --config configs/ablations/baseline_ma.yaml
model:
  init_args:
    mode: baseline_ma
