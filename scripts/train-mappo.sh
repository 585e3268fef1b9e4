#!/usr/bin/env bash
# Trains the MAPPO flocking policy the way policies/flock-mappo was trained: one
# parameter-shared policy over obstacles-5 (3–8 drones), obstacles-20 (10–30) and
# obstacles-50 (40–100), one scenario and drone count drawn per episode, in four
# stages that differ only in the reward (configs/training/mappo-stageN/):
#
#   1. configs/scenarios/*          to 180 M agent steps (the base reward)
#   2. mappo-stage2: progress_cap 0.7                         to 240 M
#   3. mappo-stage3: progress_cap 0.6, loss_of_separation 8   to 300 M
#   4. mappo-stage4: loss_of_separation 16                    to 360 M
#
# Stages 2–4 are `--resume --new-stage`: weights, normalisers, optimiser, counters and
# RNG streams carry on, and the learning-rate decay follows the new `--steps`.
#
#   scripts/train-mappo.sh [OUT_DIR] [SEED] [LAST_STAGE]
#
# OUT_DIR defaults to out/train-mappo, SEED to 0, LAST_STAGE to 4. A stage whose step
# count the run has already reached is skipped, so an interrupted run is continued
# by running the script again (the interrupted stage resumes from its last update).
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-out/train-mappo}
seed=${2:-0}
last=${3:-4}
cargo build --release -p trainer
trainer=./target/release/trainer
ranges=(3..8 10..30 40..100)
steps=(0 180000000 240000000 300000000 360000000)
(( last >= 1 && last <= 4 )) || { echo "LAST_STAGE must be 1 to 4, got $last" >&2; exit 2; }

at_steps() { # agent steps the run in $out has reached (0 if none)
  if [[ -f "$out/train_state.json" ]]; then
    python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["env_steps"])' "$out/train_state.json"
  else
    echo 0
  fi
}
scenario_args() { # --scenario/--agents-range pairs of stage $1
  local dir=configs/scenarios
  (( $1 > 1 )) && dir=configs/training/mappo-stage$1
  local i=0
  for n in 5 20 50; do
    printf -- '--scenario\n%s/obstacles-%s.toml\n--agents-range\n%s\n' "$dir" "$n" "${ranges[$i]}"
    i=$((i + 1))
  done
}

for stage in $(seq 1 "$last"); do
  done_steps=$(at_steps)
  (( done_steps >= ${steps[$stage]} )) && { echo "stage $stage: already at $done_steps steps"; continue; }
  mapfile -t sc < <(scenario_args "$stage")
  if (( stage == 1 )); then
    extra=(--seed "$seed" --envs 6 --minibatches 8 --ent-coef 0.001 --lr-decay --eval-episodes 0)
    (( done_steps > 0 )) && extra+=(--resume)
  else
    # A stage already under way (its files recorded in the train state) resumes as is.
    if grep -q "mappo-stage$stage/" "$out/train_state.json"; then extra=(--resume); else extra=(--resume --new-stage); fi
  fi
  echo "stage $stage: to ${steps[$stage]} agent steps"
  "$trainer" train "${sc[@]}" --out "$out" --steps "${steps[$stage]}" "${extra[@]}"
done
