#!/usr/bin/env bash
# Rebuilds kernels-tests/pipelines.txt, the catalogue of every pipeline (kernel file, entry
# point, override constants) the engine compiles, which the backend translation test
# (kernels-tests/backends.rs) translates for Metal, DX12, GL and Vulkan. Run it after a
# change that adds a kernel, an entry point or an override value;
# tests/pipeline_catalogue.rs fails, naming this script, when the engine compiles a pipeline
# the catalogue lacks.
#
# What it runs, with EMERALD_PIPELINE_LOG collecting every pipeline compiled:
#   1. every kernel test (each variant forced, awkward shapes);
#   2. `selftest` (every family and variant this adapter runs);
#   3. one or two updates of `tiny` and `small`, `dream` and (tiny) a greedy `eval` episode,
#      under the CPU rule, under the GPU rule (tiled_vec4 + wg64 + im2col) and with each other
#      matmul variant forced; `learn` under every conv variant; `paper` under the CPU rule, shrunk to B 1, T 16 (the kernels and their
#      constants do not depend on the batch; one full paper update takes minutes here).
# About 20 minutes on a 2-core CPU adapter.
#
# usage: tools/harvest-pipelines.sh [--quick]   (--quick: skip the kernel tests)
set -euo pipefail
cd "$(dirname "$0")/.."

quick=0
[ "${1:-}" = "--quick" ] && quick=1
bin=target/release/emerald-wgpu
out=kernels-tests/pipelines.txt
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
export EMERALD_PIPELINE_LOG="$work/log"
export EMERALD_TUNE=off
: >"$EMERALD_PIPELINE_LOG"

echo "harvest: building"
cargo build --release --quiet
if [ "$quick" = 0 ]; then
    echo "harvest: the kernel tests"
    tests=$(sed -n 's/^path = "kernels-tests\/\(.*\)\.rs"$/\1/p' Cargo.toml | grep -v -e '^backends$' -e '^wgsl_valid$')
    args=()
    for t in $tests; do args+=(--test "$t"); done
    cargo test --release --quiet "${args[@]}" -- --test-threads=2 >"$work/tests.log" 2>&1 || {
        tail -30 "$work/tests.log" >&2
        echo "harvest: the kernel tests failed; fix them first" >&2
        exit 1
    }
fi

echo "harvest: selftest"
"$bin" selftest >"$work/selftest.log" 2>&1 || { tail -20 "$work/selftest.log" >&2; exit 1; }

run_preset() { # preset kernels args...
    local preset="$1" kernels="$2"
    shift 2
    local dir="$work/run-$preset-${kernels//[=,.]/_}"
    echo "harvest: train --preset $preset ${kernels:+(EMERALD_KERNELS=$kernels)}"
    EMERALD_KERNELS="$kernels" "$bin" train --preset "$preset" --quiet --run-dir "$dir" \
        --set eval_every=0 "$@" >"$dir.log" 2>&1 || { tail -20 "$dir.log" >&2; exit 1; }
    EMERALD_KERNELS="$kernels" "$bin" dream --run-dir "$dir" --out "$dir/dream.png" \
        --context 4 --horizon 4 >>"$dir.log" 2>&1 || { tail -20 "$dir.log" >&2; exit 1; }
    if [ "$preset" = tiny ]; then
        EMERALD_KERNELS="$kernels" "$bin" eval --run-dir "$dir" --greedy --episodes 1 \
            >>"$dir.log" 2>&1 || { tail -20 "$dir.log" >&2; exit 1; }
    fi
}

# The GPU rule convolves by im2col (`implicit` and `packed` need llvmpipe's 8-lane subgroups).
for kernels in "" "matmul=tiled_vec4,attention=wg64,conv=im2col" "matmul=tiled" "matmul=general" \
    "matmul=fast" "matmul=packed"; do
    run_preset tiny "$kernels" --steps 40
    run_preset small "$kernels" --steps 80 --set prefill=64
done
# The learning tasks' preset: its own widths (8, 8, 16, 16 stages), under every conv variant.
run_preset learn "" --steps 40 --set prefill=32
run_preset learn "conv=im2col" --steps 40 --set prefill=32
run_preset learn "conv=implicit" --steps 40 --set prefill=32
# paper under the CPU rule only: its pipelines differ from small's by the convolution
# geometry, which the kernels' choice does not change (under the GPU rule one paper update
# took over 5 minutes here).
run_preset paper "" --steps 48 --set batch=1 --set seq=16 --set envs=2 --set prefill=32

{
    echo "# Every pipeline the engine compiles: kernel file:entry point[:OVERRIDE=value…]."
    echo "# Written by tools/harvest-pipelines.sh; kernels-tests/backends.rs translates each."
    LC_ALL=C sort -u "$EMERALD_PIPELINE_LOG"
} >"$out"
echo "harvest: $(grep -vc '^#' "$out") pipelines in $out"
