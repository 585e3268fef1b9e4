#!/usr/bin/env bash
# The cost of `trainer eval --record` (issue 15): the same evaluation without and with a
# recording, interleaved, on a release build.
#
#   scripts/bench-record.sh                 # prints one line per run and a summary line
#
# Each run is a pair: `trainer eval` without `--record`, then with it, same scenario,
# controller, episodes and seed. Wall time is the figure that matters (eval flies
# episodes in parallel on all cores, so the recording's work competes with the flight);
# CPU time (user + sys) is printed too. The recording goes to a fresh file each time:
# replacing an existing file makes ext4 flush the new one to disk before the rename
# (its `auto_da_alloc`), a wait of its own that has nothing to do with recording.
#
# The summary gives means and medians, and the median of the runs' paired ratios (with /
# without, each pair back to back): on a noisy machine (single runs of the same command
# spread by 20 % on some days) the paired median is the figure to quote.
#
# Environment knobs: SCENARIO (configs/scenarios/obstacles-50.toml), CONTROLLER
# (vasarhelyi), EPISODES (8), SEED (3), RUNS (8), RECORD_ARGS (extra arguments for the
# recorded run, e.g. "--record-compression none" or "--record-every 10"), BENCH_DIR
# (target/bench-record), SKIP_BUILD (unset).
set -euo pipefail
cd "$(dirname "$0")/.."

SCENARIO=${SCENARIO:-configs/scenarios/obstacles-50.toml}
CONTROLLER=${CONTROLLER:-vasarhelyi}
EPISODES=${EPISODES:-8}
SEED=${SEED:-3}
RUNS=${RUNS:-8}
RECORD_ARGS=${RECORD_ARGS:-}
BENCH_DIR=${BENCH_DIR:-target/bench-record}

if [[ -z "${SKIP_BUILD:-}" ]]; then
    cargo build --release -q -p trainer
fi
T=target/release/trainer
mkdir -p "$BENCH_DIR"
file="$BENCH_DIR/run.mcap"

# "wall user sys" of a command: /usr/bin/time where there is one, else wall time only.
timed() {
    if [[ -x /usr/bin/time ]]; then
        /usr/bin/time -f "%e %U %S" -o "$BENCH_DIR/time" "$@" > /dev/null
        cat "$BENCH_DIR/time"
    else
        local t0 t1
        t0=$(date +%s%N)
        "$@" > /dev/null
        t1=$(date +%s%N)
        awk -v d=$((t1 - t0)) 'BEGIN {printf "%.3f 0 0\n", d / 1e9}'
    fi
}

echo "# $CONTROLLER on $SCENARIO, $EPISODES episodes, seed $SEED, $RUNS runs, record args: '${RECORD_ARGS}'"
echo "# without: wall user sys | with --record: wall user sys | file bytes"
for _ in $(seq "$RUNS"); do
    a=$(timed "$T" eval --scenario "$SCENARIO" --controller "$CONTROLLER" \
        --episodes "$EPISODES" --seed "$SEED")
    rm -f "$file"
    # shellcheck disable=SC2086
    b=$(timed "$T" eval --scenario "$SCENARIO" --controller "$CONTROLLER" \
        --episodes "$EPISODES" --seed "$SEED" --record "$file" $RECORD_ARGS)
    echo "$a $b $(stat -c %s "$file")"
done | awk '
    function median(x, n,   i, j, t) {
        for (i = 2; i <= n; i++) { t = x[i]; for (j = i - 1; j >= 1 && x[j] > t; j--) x[j + 1] = x[j]; x[j + 1] = t }
        return n % 2 ? x[(n + 1) / 2] : (x[n / 2] + x[n / 2 + 1]) / 2
    }
    {print; a += $1; ca += $2 + $3; b += $4; cb += $5 + $6; f = $7; r[NR] = $4 / $1; wa[NR] = $1; wb[NR] = $4}
    END {
        printf "mean wall %.3f s -> %.3f s (+%.1f %%), cpu %.2f s -> %.2f s (+%.1f %%), file %.1f MB\n",
            a / NR, b / NR, 100 * (b / a - 1), ca / NR, cb / NR, 100 * (cb / ca - 1), f / 1e6
        ma = median(wa, NR); mb = median(wb, NR); mr = median(r, NR)
        printf "median wall %.3f s -> %.3f s (+%.1f %%); median of the %d pairs ratios +%.1f %%\n",
            ma, mb, 100 * (mb / ma - 1), NR, 100 * (mr - 1)
    }'
