#!/usr/bin/env bash
# Training throughput in one process vs with rollout workers over Zenoh (127.0.0.1),
# release build, each process pinned with taskset.
#
#   scripts/bench-training-scale.sh        # a markdown table on stdout, raw runs in $BENCH_DIR
#
# Runs the first UPDATES updates of the MAPPO recipe's stage 1 (scripts/train-mappo.sh's
# arguments, seed 0) as:
#   inproc-1  in-process, --threads 1, pinned to core 0
#   inproc-2  in-process, --threads 2, pinned to cores 0,1
#   dist-N    learner (--threads 2, cores 0,1) + N workers (--threads 1), worker k pinned
#             to core k mod nproc; for each N in WORKERS
# and reports agent-steps/s (env_steps / wall_s of the training loop, from metrics.csv),
# the PPO update's share of wall time, the rollout phase's share, the trajectory bytes per
# update and the parameter message's bytes (from workers.log). Every distributed run is
# checked to have trained the same weights as inproc-2 (byte-identical policy.safetensors).
#
# With NETNS_WORKERS="2" (root only) it also runs netns-N: the learner and each worker in
# a network namespace of their own (the harness of tests/netns.rs: veth links to a hub
# namespace), each worker reaching the learner through scripts/lib/delay_relay.py with
# DELAY_MS (2) ± JITTER_MS (1) on every byte and LOSS (0.01) of the chunks held a further
# 200 ms (TCP's loss).
#
# Knobs: UPDATES (3), WORKERS ("1 2"), NETNS_WORKERS (""), DELAY_MS, JITTER_MS, LOSS,
# BENCH_DIR (target/bench-training-scale), TRAINER (target/release/trainer), SKIP_BUILD.
set -euo pipefail
cd "$(dirname "$0")/.."

UPDATES=${UPDATES:-3}
WORKERS=${WORKERS:-"1 2"}
DIR=${BENCH_DIR:-target/bench-training-scale}
TRAINER=${TRAINER:-target/release/trainer}
NPROC=$(nproc)
NETNS_WORKERS=${NETNS_WORKERS:-}
DELAY_MS=${DELAY_MS:-2}
JITTER_MS=${JITTER_MS:-1}
LOSS=${LOSS:-0.01}
mkdir -p "$DIR"
if [ -z "${SKIP_BUILD:-}" ]; then
  cargo build --release --quiet -p trainer >&2
fi

ARGS=(train
  --scenario configs/scenarios/obstacles-5.toml --agents-range 3..8
  --scenario configs/scenarios/obstacles-20.toml --agents-range 10..30
  --scenario configs/scenarios/obstacles-50.toml --agents-range 40..100
  --steps 180000000 --seed 0 --envs 6 --minibatches 8 --ent-coef 0.001 --lr-decay
  --eval-episodes 0 --stop-after-updates "$UPDATES")

free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }

# name -> "agent-steps/s | update share | rollout share"
summary() {
  python3 - "$1" <<'EOF'
import csv, sys
rows = list(csv.DictReader(open(sys.argv[1] + "/metrics.csv")))
wall = float(rows[-1]["wall_s"])
steps = float(rows[-1]["env_steps"])
upd = sum(float(r["update_s"]) for r in rows)
print(f"{steps / wall:,.0f} | {100 * upd / wall:.0f} % | {100 * (wall - upd) / wall:.0f} %")
EOF
}

bytes_per_update() {
  python3 - "$1" "$UPDATES" <<'EOF'
import re, sys
text = open(sys.argv[1] + "/workers.log").read()
traj = sum(int(b) for b in re.findall(r"samples, (\d+) bytes\)", text))
params = re.findall(r"parameters are (\d+) bytes", text)
print(f"{traj / int(sys.argv[2]) / 1e6:.1f} MB | {int(params[0]) / 1e3:.0f} kB" if params else f"{traj / int(sys.argv[2]) / 1e6:.1f} MB | ?")
EOF
}

echo "| run | cores | agent-steps/s | PPO update | rollouts (incl. transfer) | trajectories / update | parameters |"
echo "|---|---|---|---|---|---|---|"
for t in 1 2; do
  out="$DIR/inproc-$t"
  rm -rf "$out"
  cores=$([ "$t" = 1 ] && echo 0 || echo 0,1)
  taskset -c "$cores" "$TRAINER" "${ARGS[@]}" --threads "$t" --out "$out" >"$DIR/inproc-$t.log" 2>&1
  echo "| inproc-$t | $cores | $(summary "$out") | – | – |"
done
for n in $WORKERS; do
  out="$DIR/dist-$n"
  rm -rf "$out"
  port=$(free_port)
  ep="tcp/127.0.0.1:$port"
  taskset -c 0,1 "$TRAINER" "${ARGS[@]}" --threads 2 --out "$out" --workers "$n" --listen "$ep" \
    >"$DIR/dist-$n-learner.log" 2>&1 &
  learner=$!
  pids=()
  for k in $(seq 0 $((n - 1))); do
    taskset -c $((k % NPROC)) "$TRAINER" worker --connect "$ep" --id "w$k" --threads 1 \
      >"$DIR/dist-$n-w$k.log" 2>&1 &
    pids+=($!)
  done
  wait "$learner"
  for p in "${pids[@]}"; do wait "$p"; done
  if ! cmp -s "$out/policy.safetensors" "$DIR/inproc-2/policy.safetensors"; then
    echo "dist-$n trained other weights than inproc-2" >&2
    exit 1
  fi
  echo "| dist-$n | learner 0,1; workers $(for k in $(seq 0 $((n - 1))); do printf '%s ' $((k % NPROC)); done)| $(summary "$out") | $(bytes_per_update "$out") |"
done

TAG="slb$$"
netns_down() {
  for ns in $(ip netns list 2>/dev/null | awk '{print $1}' | grep "^$TAG" || true); do
    ip netns pids "$ns" 2>/dev/null | xargs -r kill 2>/dev/null || true
    ip netns del "$ns" 2>/dev/null || true
  done
}
for n in $NETNS_WORKERS; do
  trap netns_down EXIT
  out="$DIR/netns-$n"
  rm -rf "$out"
  ip netns add "${TAG}hub" && ip -n "${TAG}hub" link set lo up
  for k in $(seq 0 "$n"); do
    ns="${TAG}n$k"
    ip netns add "$ns"
    ip -n "$ns" link set lo up
    ip -n "${TAG}hub" link add "${TAG}h$k" type veth peer name "${TAG}m$k" netns "$ns"
    ip -n "${TAG}hub" addr add "10.77.$k.1/24" dev "${TAG}h$k"
    ip -n "$ns" addr add "10.77.$k.2/24" dev "${TAG}m$k"
    ip -n "${TAG}hub" link set "${TAG}h$k" up
    ip -n "$ns" link set "${TAG}m$k" up
    ip -n "$ns" route add default via "10.77.$k.1"
  done
  port=$(free_port)
  taskset -c 0,1 ip netns exec "${TAG}n0" "$TRAINER" "${ARGS[@]}" --threads 2 --out "$out" \
    --workers "$n" --listen "tcp/10.77.0.2:$port" >"$DIR/netns-$n-learner.log" 2>&1 &
  learner=$!
  pids=()
  for k in $(seq 1 "$n"); do
    mkfifo "$DIR/relay-$k.fifo" 2>/dev/null || true
    ip netns exec "${TAG}hub" python3 scripts/lib/delay_relay.py "10.77.$k.1:$((17000 + k))" \
      "10.77.0.2:$port" --delay-ms "$DELAY_MS" --jitter-ms "$JITTER_MS" --loss "$LOSS" --seed "$k" >"$DIR/relay-$k.fifo" &
    read -r _ <"$DIR/relay-$k.fifo"
    taskset -c $(((k - 1) % NPROC)) ip netns exec "${TAG}n$k" "$TRAINER" worker \
      --connect "tcp/10.77.$k.1:$((17000 + k))" --id "m$k" --threads 1 >"$DIR/netns-$n-m$k.log" 2>&1 &
    pids+=($!)
  done
  wait "$learner"
  for p in "${pids[@]}"; do wait "$p"; done
  if ! cmp -s "$out/policy.safetensors" "$DIR/inproc-2/policy.safetensors"; then
    echo "netns-$n trained other weights than inproc-2" >&2
    exit 1
  fi
  echo "| netns-$n (${DELAY_MS} ± ${JITTER_MS} ms, loss $LOSS) | learner 0,1; workers $(for k in $(seq 1 "$n"); do printf '%s ' $(((k - 1) % NPROC)); done)| $(summary "$out") | $(bytes_per_update "$out") |"
  netns_down
done
