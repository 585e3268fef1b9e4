#!/usr/bin/env bash
# The "Baseline" table (thesis Table 6, left column): every rule-based controller on
# every scenario, EPISODES episodes each, with one root seed. Prints a markdown table.
#   scripts/baseline-table.sh [EPISODES] [SEED]
set -euo pipefail
cd "$(dirname "$0")/.."
episodes=${1:-100}
seed=${2:-2026}
cargo build --release -q -p trainer
echo "| controller | scenario | success | corridor | collision | deconfliction | min sep (m) | mean sep (m) | order | time to goal (s) | path eff. |"
echo "|---|---|---|---|---|---|---|---|---|---|---|"
for c in reynolds olfati-saber vasarhelyi; do
  for s in open-5 open-20 open-50 obstacles-5 obstacles-20 obstacles-50; do
    ./target/release/trainer eval --scenario "configs/scenarios/$s.toml" --controller "$c" \
      --episodes "$episodes" --seed "$seed" --json 2>/dev/null |
      python3 -c '
import json, sys
j = json.load(sys.stdin)
def f(v, d=3):
    return "n/a" if v is None else "%.*f" % (d, v)
def ci(k):
    lo, hi = j[k + "_ci95"]
    return "%s [%s, %s]" % (f(j[k]), f(lo), f(hi))
row = [j["controller"], j["scenario"], ci("success_rate"), ci("corridor_conformance"), ci("collision_rate"),
       ci("deconfliction_rate"), f(j["min_separation_m"], 2), f(j["mean_separation_m"], 2),
       f(j["order_parameter"]), f(j["mean_time_to_goal_s"], 1), f(j["path_efficiency"])]
print("| " + " | ".join(row) + " |")'
  done
done
echo
echo "($episodes episodes per cell, root seed $seed; [lo, hi] is the 95 % Wilson interval with episodes as clusters)"
