#!/usr/bin/env python3
"""Same-run A/B of `emerald-wgpu bench` between binaries: each round runs every binary once,
in turn, with the same bench arguments (`--json`), and the figures' medians over the rounds
are printed side by side with their ratio to the first binary, and the median (and range) of
the per-round ratios to it ("paired"). Alternating rounds puts the machine's drift (±40 %
within a session on lavapipe VMs) into every binary's spread alike; the paired ratio also
survives a machine that switches speed between rounds.

usage: tools/bench-ab.py ROUNDS BIN_A BIN_B [BIN ...] -- BENCH ARGS...
e.g.   tools/bench-ab.py 5 /tmp/old target/release/emerald-wgpu -- agent-step --preset learn

A BIN may carry environment variables of its own, `NAME=VALUE[,NAME=VALUE...]@PATH`, so one
binary can be compared with itself on two drivers:
       tools/bench-ab.py 3 VK_ICD_FILENAMES=$(tools/baseline-lavapipe.sh --icd)@target/release/emerald-wgpu \
           target/release/emerald-wgpu -- agent-step --preset learn
"""
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile


def main() -> int:
    argv = sys.argv[1:]
    if "--" not in argv or len(argv) < 4:
        print(__doc__.strip(), file=sys.stderr)
        return 2
    cut = argv.index("--")
    rounds, bins, args = int(argv[0]), argv[1:cut], argv[cut + 1 :]
    figs: dict[tuple[str, str], dict[str, list[float]]] = {}
    units: dict[tuple[str, str], str] = {}
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "bench.json")
        for r in range(rounds):
            for b in bins:
                env, path = dict(os.environ), b
                if "@" in b:
                    assigns, path = b.split("@", 1)
                    env.update(kv.split("=", 1) for kv in assigns.split(","))
                cmd = [path, "bench", *args, "--no-baselines", "--json", out]
                res = subprocess.run(cmd, capture_output=True, text=True, env=env)
                if res.returncode != 0:
                    print(f"{' '.join(cmd)} failed:\n{res.stdout}{res.stderr}", file=sys.stderr)
                    return 1
                with open(out) as f:
                    data = json.load(f)
                for fig in data["figures"]:
                    # A case names the variant it ran ("… (packed)"): binaries that choose
                    # differently still share the row.
                    case = re.sub(r" \([a-z0-9_]+\)$", "", fig["case"])
                    key = (fig["bench"], case)
                    units[key] = fig["unit"]
                    figs.setdefault(key, {}).setdefault(b, []).append(fig["value"])
            print(f"round {r + 1}/{rounds} done", file=sys.stderr)
    for key, per in figs.items():
        print(f"{key[0]} / {key[1]} ({units[key]}):")
        if bins[0] not in per:
            continue
        base = statistics.median(per[bins[0]])
        for b in bins:
            vals = per.get(b)
            if not vals:
                print(f"  {b[-60:]:<60} (no figure)")
                continue
            med = statistics.median(vals)
            # Paired: each round's figure over the first binary's in the same round, so a
            # machine that changes speed between rounds moves both sides of each ratio.
            ratios = [v / f for v, f in zip(vals, per[bins[0]]) if f]
            paired = (
                f", paired {statistics.median(ratios):.2f}x ({min(ratios):.2f}-{max(ratios):.2f})"
                if b != bins[0] and ratios
                else ""
            )
            print(
                f"  {b[-60:]:<60} median {med:10.4f}  min {min(vals):10.4f}  max {max(vals):10.4f}"
                f"  ({med / base:.2f}x of the first{paired})"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
