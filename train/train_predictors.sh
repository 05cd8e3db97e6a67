#!/usr/bin/env bash
# Train every learned predictor of issue 13 with `mrrd-jax train-predictor` (resumable: rerun to go on).
#   bash train/train_predictors.sh [DATA]    (default ../shared/data/eth_ucy)
# runs/predictor/<protocol>_<decoder>[_<scene>]: the planner-protocol models with both decoders (the
# architecture is chosen on their validation figures) and the standard leave-one-scene-out models.
# Export of the bundled one: see README "Learned predictor".
set -euo pipefail
DATA=${1:-../shared/data/eth_ucy}
for dec in latent multihead; do
  mrrd-jax train-predictor --data "$DATA" --protocol planner --decoder "$dec" --out "runs/predictor/planner_$dec" --no-progress \
    > "runs/predictor/planner_$dec.log" 2>&1
done
for dec in multihead latent; do  # multihead first: it won on the planner protocol's validation split
  for scene in eth hotel univ zara1 zara2; do
    mrrd-jax train-predictor --data "$DATA" --protocol standard --test-scene "$scene" --decoder "$dec" \
      --out "runs/predictor/standard_${dec}_$scene" --no-progress > "runs/predictor/standard_${dec}_$scene.log" 2>&1
  done
done
