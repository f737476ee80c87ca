#!/usr/bin/env bash
# Memory soak (issue 16): a long `tiny` training run, then a check that nothing grows after
# warm-up. Not part of the test suite: 10 000 updates take hours on lavapipe.
#
# The run logs, every LOG updates, the engine pool's live bytes, its total bytes, the
# buffers it ever created and the process's resident memory (metrics.jsonl). After the
# warm-up (the first 10 % of the updates, at least 1 000: by then the replay's mapped file,
# its 2 000 frames plus a checkpoint interval of slack per env, is all touched), the
# samples are split in two halves; the run fails if the second half's peak exceeds the
# first half's by more than the tolerance: 1 % for the pool's bytes and buffers (a pool
# that reuses its buffers does not grow at all), 8 MiB for the resident memory (the
# allocator's own slack; a leak of one frame per step is ~12 KiB a frame).
#
# usage: tools/soak.sh [--updates N] [--log N] [--out DIR] [--bin PATH] [--check-only]
#   --updates 10000   updates to run (4 frames each after a 32-frame prefill)
#   --log 50          updates between samples
#   --out runs/soak   the run directory (a new run; --check-only re-reads an old one)
# On lavapipe `LP_NUM_THREADS=0 tools/soak.sh` is several times faster for this tiny model
# (its cost is dispatch latency, not arithmetic; see BENCHMARKS.md, issue 14).
set -euo pipefail
cd "$(dirname "$0")/.."

updates=10000
log=50
out=runs/soak
bin=target/release/emerald-wgpu
check_only=0
while [ $# -gt 0 ]; do
    case "$1" in
        --updates) updates="$2"; shift 2 ;;
        --log) log="$2"; shift 2 ;;
        --out) out="$2"; shift 2 ;;
        --bin) bin="$2"; shift 2 ;;
        --check-only) check_only=1; shift ;;
        -h|--help) sed -n '2,18p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) echo "soak.sh: unknown argument $1 (see --help)" >&2; exit 2 ;;
    esac
done

if [ "$check_only" = 0 ]; then
    if [ ! -x "$bin" ]; then
        echo "soak.sh: $bin not found; build it with cargo build --release" >&2
        exit 2
    fi
    if [ -e "$out" ]; then
        echo "soak.sh: $out exists; remove it or pass another --out" >&2
        exit 2
    fi
    frames=$((32 + 4 * updates))
    echo "soak: $updates tiny updates ($frames frames) into $out, a sample every $log updates ($(date -u +%H:%M))"
    start=$(date +%s)
    "$bin" train --preset tiny --run-dir "$out" --steps "$frames" \
        --set log_every="$log" --set checkpoint_every=100 --quiet
    echo "soak: the run took $(( $(date +%s) - start )) s"
fi

python3 - "$out/metrics.jsonl" <<'EOF'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
rows = [r for r in rows if "pool_live_bytes" in r]
if not rows:
    sys.exit(f"soak: no memory samples in {sys.argv[1]}")
last = rows[-1]["updates"]
warm = max(1000, last // 10)
post = [r for r in rows if r["updates"] > warm]
if len(post) < 4:
    sys.exit(f"soak: only {len(post)} samples after the warm-up of {warm} updates; run longer")
half = len(post) // 2
# (key, relative tolerance, absolute tolerance): both must be exceeded to fail.
checks = [("pool_live_bytes", 0.01, 0), ("pool_total_bytes", 0.01, 0),
          ("pool_buffers_created", 0.01, 0), ("rss_bytes", 0.0, 8 << 20)]
print(f"soak: {len(rows)} samples up to update {last}; warm-up {warm} updates")
print(f"{'update':>7} " + " ".join(f"{k:>22}" for k, _, _ in checks))
step = max(1, len(rows) // 10)
for r in rows[::step] + [rows[-1]]:
    print(f"{r['updates']:>7} " + " ".join(f"{(r.get(k) or 0):>22,}" for k, _, _ in checks))
failed = []
for k, tol, slack in checks:
    a = [r[k] for r in post[:half] if r.get(k) is not None]
    b = [r[k] for r in post[half:] if r.get(k) is not None]
    if not a or not b:
        print(f"{k}: not measured on this machine")
        continue
    growth = (max(b) - max(a)) / max(max(a), 1)
    grows = growth > tol and max(b) - max(a) > slack
    verdict = "GROWS" if grows else "ok"
    print(f"{k}: peak {max(a):,} in the first half after warm-up, {max(b):,} in the second "
          f"({growth:+.2%}, {max(b) - max(a):+,}; tolerance {tol:.0%} or {slack:,}): {verdict}")
    if grows:
        failed.append(k)
if failed:
    sys.exit("soak: memory grows after warm-up: " + ", ".join(failed))
print("soak: flat after warm-up")
EOF
