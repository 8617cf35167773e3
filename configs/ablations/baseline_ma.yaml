# The paper's "Baseline based on Ma et al." (Table 3): per-view backbone + MLP head, updates averaged over views.
#   python cli.py fit --config configs/transposer_chair.yaml --config configs/ablations/baseline_ma.yaml
model:
  init_args:
    mode: baseline_ma
