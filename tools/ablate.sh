#!/usr/bin/env bash
# Compare training configurations by short runs of equal wall time (issue 15's method).
#
# Each candidate, for each seed, trains for MINUTES under `timeout -s INT` (a Ctrl-C: the run
# checkpoints and stops), then `eval` plays EPISODES episodes on the evaluation seeds (the
# same for every run). The table (one line per run, then the mean over seeds per candidate)
# goes to the terminal and OUT/summary.tsv. Runs go one at a time: on a CPU adapter two runs
# would share the cores and both would be slower, which is exactly what is being compared.
# A finished run (its eval.json exists) is not run again, so the script can be restarted
# after an interruption; an unfinished one is started afresh.
#
# usage: tools/ablate.sh [--minutes M] [--seeds "0 1"] [--episodes N] [--out DIR]
#                        [--preset P] [--bin PATH] NAME "TRAIN ARGS" [NAME "TRAIN ARGS" ...]
# e.g.   tools/ablate.sh --minutes 30 base "" \
#            lr3 "--set agent.wm_lr=0.0003 --set agent.actor_lr=0.0003"
set -euo pipefail
cd "$(dirname "$0")/.."

minutes=30
seeds="0 1"
episodes=32
out=runs/ablate
preset=small
bin=target/release/emerald-wgpu
while [ $# -gt 0 ]; do
    case "$1" in
        --minutes) minutes="$2"; shift 2 ;;
        --seeds) seeds="$2"; shift 2 ;;
        --episodes) episodes="$2"; shift 2 ;;
        --out) out="$2"; shift 2 ;;
        --preset) preset="$2"; shift 2 ;;
        --bin) bin="$2"; shift 2 ;;
        -h|--help) sed -n '2,15p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        --*) echo "ablate.sh: unknown option $1 (see --help)" >&2; exit 2 ;;
        *) break ;;
    esac
done
if [ $# -eq 0 ] || [ $(( $# % 2 )) -ne 0 ]; then
    echo "ablate.sh: give candidates as NAME \"TRAIN ARGS\" pairs (\"\" for the preset as it is); see --help" >&2
    exit 2
fi
if [ ! -x "$bin" ]; then
    echo "ablate.sh: $bin not found; build it with cargo build --release" >&2
    exit 2
fi
mkdir -p "$out"
names=()
while [ $# -gt 0 ]; do
    name="$1"; args="$2"; shift 2
    names+=("$name")
    for seed in $seeds; do
        dir="$out/$name-seed$seed"
        if [ -f "$dir/eval.json" ]; then
            echo "== $name seed $seed: done before ($dir/eval.json)"
            continue
        fi
        rm -rf "$dir"
        echo "== $name seed $seed: train --preset $preset --seed $seed $args for $minutes min ($(date -u +%H:%M))"
        # shellcheck disable=SC2086 # ARGS is a list of words on purpose
        timeout -s INT "$((minutes * 60))" "$bin" train --preset "$preset" --seed "$seed" \
            --run-dir "$dir" --set eval_every=0 --quiet $args > "$dir.train.log" 2>&1 || true
        if [ ! -f "$dir/checkpoint.safetensors" ]; then
            echo "ablate.sh: $name seed $seed left no checkpoint; see $dir.train.log" >&2
            tail -5 "$dir.train.log" >&2
            exit 1
        fi
        "$bin" eval --run-dir "$dir" --episodes "$episodes" --json "$dir/eval.json.tmp" \
            > "$dir.eval.log" 2>&1
        mv "$dir/eval.json.tmp" "$dir/eval.json"
    done
done

# Per run: updates and frames reached, the eval return (mean ± standard error) and score, and
# two training-side signals with less noise than a short eval: the mean return of the training
# episodes that ended in the second half of the run's frames, and the actor's last entropy.
python3 - "$out" "$seeds" "${names[@]}" <<'EOF'
import json, sys
out, seeds, names = sys.argv[1], sys.argv[2].split(), sys.argv[3:]
nan = float("nan")
rows = ["candidate\tseed\tupdates\tenv_frames\treturn_mean\treturn_se\tscore_percent"
        "\ttrain_return_late\ttrain_episodes_late\tentropy"]
print(f"{'candidate':<12} {'seed':>4} {'updates':>7} {'frames':>7} {'eval return ± SE':>16} "
      f"{'score %':>7} {'train return, late':>20} {'entropy':>7}")
for name in names:
    means = []
    for seed in seeds:
        d = f"{out}/{name}-seed{seed}"
        e = json.load(open(f"{d}/eval.json"))
        last = {}
        for line in open(f"{d}/metrics.jsonl"):
            if line.strip():
                last = json.loads(line)
        frames = last.get("env_frames", 0)
        eps = [json.loads(l) for l in open(f"{d}/episodes.jsonl") if l.strip()]
        late = [r["return"] for r in eps if r["env_frames"] > frames / 2]
        late_mean = sum(late) / len(late) if late else nan
        ent = last.get("entropy", nan)
        means.append(e["return_mean"])
        rows.append(f"{name}\t{seed}\t{last.get('updates', 0)}\t{frames}\t"
                    f"{e['return_mean']:.3f}\t{e['return_se']:.3f}\t{e['score']:.2f}"
                    f"\t{late_mean:.3f}\t{len(late)}\t{ent:.3f}")
        print(f"{name:<12} {seed:>4} {last.get('updates', 0):>7} {frames:>7} "
              f"{e['return_mean']:>8.2f} ± {e['return_se']:<5.2f} {e['score']:>7.2f} "
              f"{late_mean:>8.2f} ({len(late):>3} ep.) {ent:>7.2f}")
    m = sum(means) / len(means)
    print(f"{name:<12} {'mean':>4} {'':>7} {'':>7} {m:>8.2f}")
open(f"{out}/summary.tsv", "w").write("\n".join(rows) + "\n")
print(f"(also in {out}/summary.tsv)")
EOF
