#!/usr/bin/env bash
# Trains the MAPPO flocking policies the way they were trained: one parameter-shared
# policy over obstacles-5 (3–8 drones), obstacles-20 (10–30) and obstacles-50 (40–100),
# one scenario and drone count drawn per episode, in stages that differ only in the
# reward (configs/training/mappo-stageN/).
#
# Recipe `full` (policies/flock-mappo, about 118 min here):
#   1. configs/scenarios/*                                         to 180 M agent steps
#   2. mappo-stage2: progress_cap 0.7                              to 240 M
#   3. mappo-stage3: progress_cap 0.6, loss_of_separation 8        to 300 M
#   4. mappo-stage4: loss_of_separation 16                         to 360 M
#   5. mappo-stage5: collision_penalty 200, separation shaping 3 m to 400 M,
#      then the same stage resumed to 420 M (that is how the shipped run went: the
#      learning-rate decay restarts from where it was toward the new end)
#   6. mappo-stage6: obstacle-proximity shaping from 2.5 m           to 460 M
#   7. mappo-stage7: obstacle_approach_penalty 3                     to 500 M
# Recipe `fast` (policies/flock-mappo-fast, about 52 min here): stage 1, then
# mappo-stage7 directly to 240 M.
# Recipe `corridor` (policies/flock-mappo-corridor): the fast recipe on the corridor-true
# task, where the corridor guard and the shield act on every controller's setpoints and
# obstacles stand outside the corridor too: stage 1 on
# configs/scenarios/corridor-true-{5,20,50} to 120 M, then configs/training/corridor-stage2
# (the stage-7 reward with domain randomization) to 180 M (three quarters of the fast
# recipe's budget). The shipped seeds ran to 160 M before the shield existed and were
# resumed from there with it (their READMEs say so).
#
# Recipe `corridor-bent`: stage c1 of `corridor` with three bent-corridor files added to
# the mixture (configs/training/corridor-bent: 45° left then right with 10–30 drones, one
# 90° right turn and one 90° left turn with 3–8 each; the corridor guard and the shield
# on, as in corridor-true), with observation layout 4 (flock::obs: the distance to the
# next bend), 120 M steps: a policy that has seen bends, to fly the out-of-distribution
# suite's bent corridor (a shape it has not seen).
#
# Recipe `corridor-route`: `corridor-bent` with observation layout 5 (flock::obs: the goal
# slice points along the route, as the baselines' guidance does, instead of straight at
# the goal), 120 M steps: a policy whose input on any polyline says where the corridor
# leads, so a bent corridor of a new shape is not a new task.
#
# STARLING_TRAIN_ARGS (optional) is appended to every `trainer train`, e.g.
# `--workers 2 --listen tcp/127.0.0.1:7460` to run the rollouts in `trainer worker`
# processes (the same bits; README "Scaling out").
#
# Stages after the first are `--resume --new-stage`: weights, normalisers, optimiser,
# counters and RNG streams carry on, and the learning-rate decay follows the new
# `--steps`.
#
# Recipe `corridor-own`: `corridor-route`, then a stage of 200 M steps on the same six
# files without the shield (configs/training/corridor-own/: the corridor guard only, its
# interventions priced, closing on obstacles priced): a policy that avoids obstacles and
# its neighbours itself, for flying where no shield is (README, "The corridor-own recipe").
#
#   scripts/train-mappo.sh [OUT_DIR] [SEED] [full | fast | corridor | corridor-bent | corridor-route | corridor-own]
#
# OUT_DIR defaults to out/train-mappo, SEED to 0, the recipe to full. A step whose step
# count the run has already reached is skipped, so an interrupted run is continued by
# running the script again (the interrupted step resumes from its last update).
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-out/train-mappo}
seed=${2:-0}
recipe=${3:-full}
case "$recipe" in
  full) plan=(1:180000000 2:240000000 3:300000000 4:360000000 5:400000000 5:420000000 6:460000000 7:500000000) ;;
  fast) plan=(1:180000000 7:240000000) ;;
  corridor) plan=(c1:120000000 c2:180000000) ;;
  corridor-bent) plan=(cb1:120000000) ;;
  corridor-route) plan=(cr1:120000000) ;;
  corridor-own) plan=(cr1:120000000 co2:320000000) ;;
  *) echo "the recipe must be 'full', 'fast', 'corridor', 'corridor-bent', 'corridor-route' or 'corridor-own', got '$recipe'" >&2; exit 2 ;;
esac
# STARLING_TRAINER=PATH uses an already built trainer binary instead of building one.
if [[ -n "${STARLING_TRAINER:-}" ]]; then
  trainer=$STARLING_TRAINER
else
  cargo build --release -p trainer
  trainer=./target/release/trainer
fi
ranges=(3..8 10..30 40..100)

at_steps() { # agent steps the run in $out has reached (0 if none)
  if [[ -f "$out/train_state.json" ]]; then
    python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["env_steps"])' "$out/train_state.json"
  else
    echo 0
  fi
}
scenario_args() { # --scenario/--agents-range pairs of stage $1 (1-7, c1/c2 of `corridor`, cb1, cr1, co2)
  local dir file=obstacles bent=
  case "$1" in
    1) dir=configs/scenarios ;;
    c1) dir=configs/scenarios file=corridor-true ;;
    c2) dir=configs/training/corridor-stage2 file=corridor-true ;;
    cb1 | cr1) dir=configs/scenarios file=corridor-true bent=configs/training/corridor-bent ;;
    co2) dir=configs/training/corridor-own file=corridor-true bent=configs/training/corridor-own ;;
    *) dir=configs/training/mappo-stage$1 ;;
  esac
  local i=0
  for n in 5 20 50; do
    printf -- '--scenario\n%s/%s-%s.toml\n--agents-range\n%s\n' "$dir" "$file" "$n" "${ranges[$i]}"
    i=$((i + 1))
  done
  if [[ -n "$bent" ]]; then
    printf -- '--scenario\n%s\n--agents-range\n%s\n' \
      "$bent/bent-a-20.toml" 10..30 \
      "$bent/bent-b-5.toml" 3..8 \
      "$bent/bent-c-5.toml" 3..8
  fi
}

for step in "${plan[@]}"; do
  stage=${step%%:*} to=${step##*:}
  done_steps=$(at_steps)
  (( done_steps >= to )) && { echo "stage $stage to $to: already at $done_steps steps"; continue; }
  mapfile -t sc < <(scenario_args "$stage")
  if [[ "$stage" == 1 || "$stage" == c1 || "$stage" == cb1 || "$stage" == cr1 ]]; then
    extra=(--seed "$seed" --envs 6 --minibatches 8 --ent-coef 0.001 --lr-decay --eval-episodes 0)
    # Bends: observation layout 4 (the distance to the next bend, the offset along the
    # direction it grows in), so the policy can time its turn; layout 5 adds the route's
    # direction.
    [[ "$stage" == cb1 && done_steps -eq 0 ]] && extra+=(--obs-layout 4)
    [[ "$stage" == cr1 && done_steps -eq 0 ]] && extra+=(--obs-layout 5)
    (( done_steps > 0 )) && extra+=(--resume)
  else
    # A stage already under way (its files recorded in the train state) resumes as is.
    marker=mappo-stage$stage/
    [[ "$stage" == c2 ]] && marker=corridor-stage2/
    [[ "$stage" == co2 ]] && marker=corridor-own/
    if grep -q "$marker" "$out/train_state.json"; then extra=(--resume); else extra=(--resume --new-stage); fi
  fi
  echo "stage $stage: to $to agent steps"
  # shellcheck disable=SC2086 # STARLING_TRAIN_ARGS is a list of words.
  "$trainer" train "${sc[@]}" --out "$out" --steps "$to" "${extra[@]}" ${STARLING_TRAIN_ARGS:-}
done
