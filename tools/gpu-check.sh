#!/usr/bin/env bash
# The GPU check: everything we want to know about a new adapter, measured with nothing but
# the release binary and Crafter's textures (no compiler, network or Python), written under
# OUTDIR. Made for briefly borrowed GPU machines (about 9 minutes in all at full size).
#
#   tools/gpu-check.sh OUTDIR [--quick]
#
# The binary: $EMERALD_BIN, else ./emerald-wgpu next to this script (a `tools/gpu-bundle.sh`
# folder), else target/release/emerald-wgpu. The textures: ./crafter-assets next to this
# script, else $CRAFTER_ASSETS, else wherever the binary finds them.
# Steps (each bounded by a timeout, each logged to OUTDIR/NAME.txt, all run even when one
# fails; OUTDIR/summary.txt lists their exit codes and seconds):
#   info        `info --all`
#   tune        `kernels --tune` with an empty autotune cache: the tuning time
#   selftest    every op family vs the CPU reference (OUTDIR/selftest.json)
#   bench       `bench all` (OUTDIR/bench.json); tuned choices from the step before
#   train       `train --preset paper` for $TRAIN_S s (default 180), then its metrics
#   train-cold  the same for $COLD_S s (default 60) with the autotune cache cleared first:
#               its time to the first update, against train's, is the tuning's cost in a run
# --quick: the `tiny` preset, `bench --quick`, 20 s runs (a test of this script on any adapter).
# The runs' directories (replay files are GiB at paper size) stay outside OUTDIR; their
# config.toml, metrics.jsonl and episodes.jsonl are copied in.
set -uo pipefail

usage() { echo "usage: $0 OUTDIR [--quick]" >&2; exit 2; }
[ $# -ge 1 ] || usage
OUT=$1
QUICK=0
[ "${2:-}" = "--quick" ] && QUICK=1
[ $# -le 2 ] || usage
here=$(cd "$(dirname "$0")" && pwd)
if [ -n "${EMERALD_BIN:-}" ]; then BIN=$EMERALD_BIN
elif [ -x "$here/emerald-wgpu" ]; then BIN=$here/emerald-wgpu
else BIN=$here/../target/release/emerald-wgpu
fi
[ -x "$BIN" ] || { echo "gpu-check: no emerald-wgpu binary at $BIN (set EMERALD_BIN or run tools/gpu-bundle.sh)" >&2; exit 2; }
ASSETS=()
if [ -d "$here/crafter-assets" ]; then ASSETS=(--crafter-assets "$here/crafter-assets")
elif [ -n "${CRAFTER_ASSETS:-}" ]; then ASSETS=(--crafter-assets "$CRAFTER_ASSETS")
fi
mkdir -p "$OUT" || exit 2
OUT=$(cd "$OUT" && pwd)
RUNS=$(mktemp -d "${TMPDIR:-/tmp}/emerald-gpu-check.XXXXXX")
trap 'rm -rf "$RUNS"' EXIT
# Our own autotune cache, so clearing it never touches the user's.
export EMERALD_CACHE_DIR=$OUT/autotune-cache
if [ $QUICK = 1 ]; then
    PRESET=tiny; TRAIN_S=${TRAIN_S:-20}; COLD_S=${COLD_S:-20}; BENCH=(--quick)
else
    PRESET=paper; TRAIN_S=${TRAIN_S:-180}; COLD_S=${COLD_S:-60}; BENCH=()
fi
: >"$OUT/summary.txt"
failed=0
# step NAME TIMEOUT_S CMD…: runs CMD with output to OUTDIR/NAME.txt, records rc and seconds.
step() {
    local name=$1 limit=$2; shift 2
    echo "== $name: $*" | tee -a "$OUT/summary.txt"
    local t0 rc t1
    t0=$EPOCHREALTIME
    timeout -s INT -k 30 "$limit" "$@" >"$OUT/$name.txt" 2>&1
    rc=$?
    t1=$EPOCHREALTIME
    tail -n 25 "$OUT/$name.txt"
    echo "$name rc=$rc seconds=$(awk -v a="$t0" -v b="$t1" 'BEGIN { printf "%.1f", b - a }')" | tee -a "$OUT/summary.txt"
    return $rc
}
# train NAME SECONDS: a timed run (Ctrl-C at the end writes its checkpoint and exits 0).
train() {
    local name=$1 secs=$2 dir=$RUNS/$1
    step "$name" $((secs + 120)) bash -c '
        timeout --preserve-status -s INT "$1" "$2" train --preset "$3" --run-dir "$4" \
            --set eval_every=0 --set log_every=1 --steps 100000000 --quiet "${@:5}"' _ "$secs" "$BIN" "$PRESET" "$dir" "${ASSETS[@]}" || failed=1
    for f in config.toml metrics.jsonl episodes.jsonl; do
        [ -f "$dir/$f" ] && cp "$dir/$f" "$OUT/$name-$f"
    done
    if [ -f "$dir/metrics.jsonl" ]; then
        echo "-- $name: last metrics" | tee -a "$OUT/summary.txt"
        tail -n 3 "$dir/metrics.jsonl" | tee -a "$OUT/summary.txt"
    fi
    rm -rf "$dir"
}
step info 60 "$BIN" info --all || failed=1
rm -rf "$EMERALD_CACHE_DIR"
step tune 300 env EMERALD_TUNE=on "$BIN" kernels --tune || failed=1
step selftest 300 "$BIN" selftest --json "$OUT/selftest.json" || failed=1
step bench 420 "$BIN" bench all --preset "$PRESET" "${BENCH[@]}" --json "$OUT/bench.json" "${ASSETS[@]}" || failed=1
train train "$TRAIN_S"
rm -rf "$EMERALD_CACHE_DIR"
train train-cold "$COLD_S"
echo "gpu-check: $( [ $failed = 0 ] && echo 'every step passed' || echo 'SOME STEPS FAILED' ); results in $OUT" | tee -a "$OUT/summary.txt"
exit $failed
