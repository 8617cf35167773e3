#!/usr/bin/env bash
# Issue 15 on a GPU: does TransPoser learn the latent update with the paper's network sizes and a few hundred
# chairs? About 9 minutes on one H100 (the two fits are bounded by --trainer.max_time).
#   bash benchmarks/gpu/latent_learning.sh [OUT]          (default OUT: outputs/gpu/latent_learning)
#   SMOKE=1 bash benchmarks/gpu/latent_learning.sh OUT    the same steps on the CPU at toy sizes (a dry run)
#   LATENT_STEP=0.1 bash benchmarks/gpu/latent_learning.sh OUT   TransPoser with the gradient-informed latent step
#                                                                  (not in the paper: docs/latent_update.md)
# 1. DeepDDF, paper sizes (configs/deepddf_chair.yaml) on 300 procedural chairs at 128², 4 views per chair
#    per epoch, ~4 min; then whether its latents carry shape (benchmarks/deepddf_latents.py: the true latents'
#    S against the mean latent's).
# 2. TransPoser, paper sizes (configs/transposer_chair.yaml) on that DeepDDF and those chairs, ~4 min,
#    validated every epoch: the per-epoch latent MSE after iteration 0 (the mean latent) and after the last
#    iteration (val_history.jsonl) is printed at the end. The latent update is learned when the last
#    iteration's MSE falls below iteration 0's and keeps falling.
set -euo pipefail
cd "$(dirname "$0")/../.."
OUT=${1:-outputs/gpu/latent_learning}
PY=${PY:-.venv/bin/python}
mkdir -p "$OUT"
if [ "${SMOKE:-0}" = 1 ]; then
  CHAIRS=12; SIZE=32; TIME=00:00:00:40; DDF_NET=(--config configs/deepddf_tiny.yaml); TP_NET=(--config configs/transposer_tiny.yaml)
  WORKERS=0; SHAPES=2
else
  CHAIRS=300; SIZE=128; TIME=00:00:04:00; DDF_NET=(); TP_NET=(); WORKERS=8; SHAPES=40
fi
STEP=(--model.init_args.network.latent_gradient_step=${LATENT_STEP:-0})
DATA=(--data.init_args.source=procedural --data.init_args.shapenet_root=null --data.init_args.num_procedural=$CHAIRS
      --data.init_args.num_workers=$WORKERS)
$PY cli.py fit --config configs/deepddf_chair.yaml "${DDF_NET[@]}" "${DATA[@]}" --data.init_args.image_size=$SIZE \
  --data.init_args.test_image_size=$SIZE --data.init_args.views_per_epoch=4 --trainer.max_epochs=100000 \
  --trainer.max_time=$TIME --trainer.check_val_every_n_epoch=1000 --trainer.logger=false \
  --trainer.default_root_dir="$OUT/deepddf"
$PY -m benchmarks.deepddf_latents --checkpoint "$OUT/deepddf/checkpoints/last.ckpt" --shapes $SHAPES \
  --json "$OUT/deepddf_latents.json"
$PY cli.py fit --config configs/transposer_chair.yaml "${TP_NET[@]}" "${DATA[@]}" "${STEP[@]}" \
  --model.init_args.deepddf_checkpoint="$OUT/deepddf/checkpoints/last.ckpt" --trainer.max_epochs=100000 \
  --trainer.max_time=$TIME --trainer.check_val_every_n_epoch=1 --trainer.logger=false \
  --trainer.default_root_dir="$OUT/transposer"
$PY - "$OUT/transposer" <<'PYTHON'
import json, pathlib, sys
for path in pathlib.Path(sys.argv[1]).rglob("val_history.jsonl"):
    print(f"{path}: epoch, val latent MSE after iteration 0 and after the last, S after the last iteration")
    for line in path.read_text().splitlines():
        record = json.loads(line)
        latent = record["latent_mse_per_iteration"]
        print(record["epoch"], round(latent[0], 5), round(latent[-1], 5), record["per_iteration"].get("S", ["-"])[-1])
PYTHON
