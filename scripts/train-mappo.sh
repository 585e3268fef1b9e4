#!/usr/bin/env bash
# Trains the MAPPO flocking policy the way policies/flock-mappo was trained: one
# parameter-shared policy over obstacles-5 (3–8 drones), obstacles-20 (10–30) and
# obstacles-50 (40–100), one scenario and drone count drawn per episode.
#
#   scripts/train-mappo.sh [OUT_DIR] [SEED] [extra trainer-train flags...]
#
# OUT_DIR defaults to out/train-mappo, SEED to 0. The shipped checkpoint is this
# run's final update (180 M agent steps, 41.9 min here); its evaluation is
# `trainer report` (see policies/flock-mappo/README.md). Extra flags are passed on
# (e.g. --resume to continue a run that was interrupted).
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-out/train-mappo}
seed=${2:-0}
shift $(( $# > 2 ? 2 : $# ))
cargo build --release -p trainer
./target/release/trainer train \
  --scenario configs/scenarios/obstacles-5.toml --agents-range 3..8 \
  --scenario configs/scenarios/obstacles-20.toml --agents-range 10..30 \
  --scenario configs/scenarios/obstacles-50.toml --agents-range 40..100 \
  --out "$out" --seed "$seed" --steps 180000000 \
  --envs 6 --minibatches 8 --ent-coef 0.001 --lr-decay --eval-episodes 0 "$@"
