#!/usr/bin/env bash
# Benchmarks of the distributed loop (DESIGN.md §9), on 127.0.0.1, release build.
#
#   scripts/bench-distributed.sh            # prints one JSON object on stdout
#
# 1. Lockstep: `sim-server --spawn-agents` with 5, 20 and 50 agent processes on the open-N
#    scenarios vs `trainer eval` in-process for the same episodes (same seed, so the same
#    ticks): ticks/s of each and the slowdown.
# 2. Real time at the scenario's 50 Hz (`--realtime`) with 5, 20 and 50 agent processes:
#    the sim-server's p50/p99 latency from state publish to setpoint receipt, and missed
#    deadlines (setpoints not for the current tick when the tick closed).
# 4. Cost growth, in this one run: p99 at the most agents over p99 at the fewest (lockstep
#    and real time), and lockstep ticks/s at the most agents over ticks/s at the fewest.
# 3. The agent: release binary size, VmRSS of a running agent (from /proc/PID/status
#    during the largest real-time run), per-decision latency (from the agents' stderr).
#
# Environment knobs: EPISODES (1), SEED (1), LOCKSTEP_AGENTS ("5 20 50"), RT_AGENTS ("5 20 50"),
# RT_SECONDS (20: simulated = wall seconds of the real-time episode), CONTROLLER (reynolds),
# BENCH_DIR (target/bench-distributed: raw outputs), SKIP_BUILD (unset).
# Anything the sim-server passes to its spawned agents (e.g. ZENOH_RUNTIME) can be set in
# the environment as usual. Needs python3 (for the JSON only).
set -euo pipefail
cd "$(dirname "$0")/.."

EPISODES=${EPISODES:-1}
SEED=${SEED:-1}
LOCKSTEP_AGENTS=${LOCKSTEP_AGENTS:-"5 20 50"}
RT_AGENTS=${RT_AGENTS:-"5 20 50"}
RT_SECONDS=${RT_SECONDS:-20}
CONTROLLER=${CONTROLLER:-reynolds}
DIR=${BENCH_DIR:-target/bench-distributed}
B=target/release
mkdir -p "$DIR"

if [ -z "${SKIP_BUILD:-}" ]; then
  cargo build --release --quiet -p sim-server -p agent -p trainer >&2
fi

now() { date +%s.%N; }

scenario_for() { # agents -> scenario file (open-N if it exists, else open-5 with --agents)
  if [ -f "configs/scenarios/open-$1.toml" ]; then
    echo "configs/scenarios/open-$1.toml"
  else
    echo "configs/scenarios/open-5.toml"
  fi
}

# ---- 1. lockstep vs in-process
for n in $LOCKSTEP_AGENTS; do
  sc=$(scenario_for "$n")
  echo "lockstep: $n agents ($sc)" >&2
  "$B/sim-server" --scenario "$sc" --agents "$n" --spawn-agents --controller "$CONTROLLER" \
    --episodes "$EPISODES" --seed "$SEED" --lockstep --json --agent-timeout-s 30 \
    >"$DIR/lockstep-$n.json" 2>"$DIR/lockstep-$n.stderr"
  t0=$(now)
  "$B/trainer" eval --scenario "$sc" --agents "$n" --controller "$CONTROLLER" \
    --episodes "$EPISODES" --seed "$SEED" --json >"$DIR/eval-$n.json" 2>"$DIR/eval-$n.stderr"
  t1=$(now)
  echo "$t0 $t1" >"$DIR/eval-$n.time"
done

# ---- 2. real time, 50 Hz, with an RSS sample of one running agent of the largest run
rt_max=0
for n in $RT_AGENTS; do if [ "$n" -gt "$rt_max" ]; then rt_max=$n; fi; done
for n in $RT_AGENTS; do
  sc=$(scenario_for "$n")
  rt_scenario="$DIR/realtime-$n.toml"
  sed "s/^max_time_s = .*/max_time_s = $RT_SECONDS.0/" "$sc" >"$rt_scenario"
  echo "realtime: $n agents, ${RT_SECONDS} s" >&2
  "$B/sim-server" --scenario "$rt_scenario" --agents "$n" --spawn-agents \
    --controller "$CONTROLLER" --episodes 1 --seed "$SEED" --realtime --json \
    >"$DIR/realtime-$n.json" 2>"$DIR/realtime-$n.stderr" &
  sim=$!
  if [ "$n" = "$rt_max" ]; then
    rss=""
    for _ in $(seq 1 100); do
      sleep 0.2
      kids=$(pgrep -P "$sim" -x agent || true)
      if [ "$(echo "$kids" | wc -w)" -ge "$n" ]; then
        sleep "$(( RT_SECONDS / 2 + 1 ))" # mid-episode
        pid=$(echo "$kids" | head -n1)
        rss=$(awk '/^VmRSS:/ {print $2}' "/proc/$pid/status" 2>/dev/null || true)
        sim_rss=$(awk '/^VmRSS:/ {print $2}' "/proc/$sim/status" 2>/dev/null || true)
        threads=$(awk '/^Threads:/ {print $2}' "/proc/$pid/status" 2>/dev/null || true)
        break
      fi
    done
    echo "${rss:-} ${sim_rss:-} ${threads:-}" >"$DIR/realtime.rss"
  fi
  wait "$sim"
done

# The release profile keeps line tables (debug = 1): also report the stripped size.
stripped=""
if command -v strip >/dev/null && strip -o "$DIR/agent.stripped" "$B/agent" 2>/dev/null; then
  stripped=$(stat -c %s "$DIR/agent.stripped")
fi

# ---- 3. the report
python3 - "$DIR" "$LOCKSTEP_AGENTS" "$B/agent" "$stripped" "$RT_AGENTS" "$rt_max" <<'EOF'
import json, os, re, statistics, sys

d, ns, agent_bin, stripped = sys.argv[1], sys.argv[2].split(), sys.argv[3], sys.argv[4]
rt_ns, rt_max = sys.argv[5].split(), sys.argv[6]

def decisions(path):
    p50, p99 = [], []
    for line in open(path, encoding="utf-8", errors="replace"):
        # Lines of processes sharing one stderr can interleave: take only whole ones.
        m = re.fullmatch(
            r"agent \d+: \d+ decisions, decision latency p50 (\d+\.\d+) µs, p99 (\d+\.\d+) µs",
            line.strip(),
        )
        if m:
            p50.append(float(m.group(1)))
            p99.append(float(m.group(2)))
    if not p50:
        return None
    return {
        "agents_reporting": len(p50),
        "p50_us_median": statistics.median(p50),
        "p99_us_median": statistics.median(p99),
        "p99_us_max": max(p99),
    }

lock = []
for n in ns:
    s = json.load(open(f"{d}/lockstep-{n}.json"))
    t0, t1 = map(float, open(f"{d}/eval-{n}.time").read().split())
    e = json.load(open(f"{d}/eval-{n}.json"))
    same = all(s[k] == e[k] for k in e)
    ev = t1 - t0
    lock.append({
        "agents": int(n),
        "ticks": s["ticks"],
        "sim_server_wall_s": round(s["wall_s"], 3),
        "sim_server_ticks_per_s": round(s["ticks_per_s"], 1),
        "latency_p50_ms": s["latency_p50_ms"],
        "latency_p99_ms": s["latency_p99_ms"],
        "failsafe_events": s["failsafe_events"],
        "trainer_eval_wall_s": round(ev, 3),
        "trainer_eval_ticks_per_s": round(s["ticks"] / ev, 1),
        "slowdown_vs_in_process": round(s["wall_s"] / ev, 1),
        "metrics_equal": same,
        "decision": decisions(f"{d}/lockstep-{n}.stderr"),
    })

def realtime(n):
    r = json.load(open(f"{d}/realtime-{n}.json"))
    return {
        "agents": r["agents"],
        "ticks": r["ticks"],
        "wall_s": round(r["wall_s"], 3),
        "ticks_per_s": round(r["ticks_per_s"], 2),
        "latency_p50_ms": r["latency_p50_ms"],
        "latency_p99_ms": r["latency_p99_ms"],
        "latency_samples": r["latency_samples"],
        "missed_deadlines": r["missed_deadlines"],
        "missed_per_drone_tick": round(r["missed_deadlines"] / max(1, r["ticks"] * r["agents"]), 5),
        "failsafe_events": r["failsafe_events"],
        "decision": decisions(f"{d}/realtime-{n}.stderr"),
    }

rt = [realtime(n) for n in rt_ns]
rss = open(f"{d}/realtime.rss").read().split()
size = os.path.getsize(agent_bin)

def ratio(a, b):
    return round(a / b, 3) if b else None

lo, hi = lock[0], lock[-1]
rlo, rhi = min(rt, key=lambda r: r["agents"]), max(rt, key=lambda r: r["agents"])
out = {
    "cpus": os.cpu_count(),
    "zenoh_runtime_env": os.environ.get("ZENOH_RUNTIME"),
    "lockstep": lock,
    "realtime": rt,
    "growth": {
        "lockstep_agents": [lo["agents"], hi["agents"]],
        "lockstep_p99_ratio": ratio(hi["latency_p99_ms"], lo["latency_p99_ms"]),
        "lockstep_ticks_per_s_ratio": ratio(hi["sim_server_ticks_per_s"], lo["sim_server_ticks_per_s"]),
        "realtime_agents": [rlo["agents"], rhi["agents"]],
        "realtime_p99_ratio": ratio(rhi["latency_p99_ms"], rlo["latency_p99_ms"]),
    },
    "agent": {
        "binary_bytes": size,
        "binary_stripped_bytes": int(stripped) if stripped else None,
        "rss_kib": int(rss[0]) if len(rss) > 0 else None,
        "threads": int(rss[2]) if len(rss) > 2 else None,
        "sim_server_rss_kib": int(rss[1]) if len(rss) > 1 else None,
        "rss_of_the_run_with_agents": int(rt_max),
    },
}
print(json.dumps(out, indent=2))
EOF
