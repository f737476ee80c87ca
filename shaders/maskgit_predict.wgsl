// One MaskGIT decoding pass's prediction, fused (issue 43): off the tape, for the narrow
// predictors of the CPU presets (`learn`, `tiny`: width 8, 2 heads, FFN 16, 16 positions),
// the chain of `MaskGit::predict_from` after the table-row input layer —
//   x = base + Σ_g tables[g][token_g]                     (index.wgsl `embedding_sum`)
//   per block: q, k, v = x·W + b                            (matmul_shuffle, bias in store)
//              a = softmax(q·kᵀ/√D)·v per head              (multi_head_attention `mha_fused`)
//              x = LN(x + a·Wo + bo)                        (layer_norm, RES)
//              x = LN(x + ReLU(x·W1 + b1)·W2 + b2)
//   logits = x·Wout + bout
// — in one dispatch instead of 9 per block pass, nothing written between the steps. Each
// step does the f32 arithmetic of the kernel it replaces in the same order (sums over k
// from 0 with a multiply and an add, the bias added after; the attention's online softmax
// key by key; the layer norm's two sequential passes), so on an adapter where those kernels
// run (llvmpipe under the CPU rule) the logits are the chain's bit for bit
// (kernels-tests/maskgit_predict.rs checks it).
//
// Layout: a workgroup is one sample; an invocation one position (lane x of SIMD group y:
// position 8y + x, positions past P clamped to P − 1, so those lanes redo and store the last
// position's values again: no branch around a store). Weights are the same for every lane:
// lane l loads element j0 + l of a row and the group shares it with `subgroupShuffle(v, c)`,
// c a literal (a vector permute on llvmpipe), one storage load per 8 weights instead of 8
// per weight. Keys and values cross SIMD groups through workgroup memory. Needs subgroups of
// exactly 8 lanes (llvmpipe's); the host runs it only where `mha_fused` runs.

// Positions (grid²) ≤ MX, and the SIMD groups of a workgroup, ⌈P / 8⌉.
override P: u32 = 16u;
override PG: u32 = 2u;
// Width ≤ 16, heads (head width D = W / H), FFN width ≤ MX, token groups, outputs ≤ MX,
// blocks ≤ 2.
override W: u32 = 8u;
override H: u32 = 2u;
override F: u32 = 16u;
override G: u32 = 4u;
override O: u32 = 16u;
override NB: u32 = 1u;

const MX: u32 = 32u;
const MAXW: u32 = 16u;

struct Mp {
    n: u32,
    // Rows of each token table (K + 1: the classes and MASK).
    vocab: u32,
    off_t: u32,
    off_i: u32,
    off_b: u32,
    off_o: u32,
    off_ow: u32,
    off_ob: u32,
    scale: f32,
    eps: f32,
    pad0: u32,
    pad1: u32,
    // Per block, offsets into `w`: (q w, q b, k w, k b), (v w, v b, o w, o b),
    // (norm1 γ, β, ffn1 w, b), (ffn2 w, b, norm2 γ, β).
    blk: array<vec4<u32>, 8>,
}

@group(0) @binding(0) var<uniform> p: Mp;
// The parameters (one buffer: the model's parameter group).
@group(0) @binding(1) var<storage, read> w: array<f32>;
// (G, vocab, W) token rows times the input layer's rows (`MaskGit::input_tables`).
@group(0) @binding(2) var<storage, read> tables: array<f32>;
// (N, P, G) class indices or MASK, as f32.
@group(0) @binding(3) var<storage, read> tokens: array<f32>;
// (N, P, W) the input layer's fixed part.
@group(0) @binding(4) var<storage, read> base: array<f32>;
// (N, P, O) logits.
@group(0) @binding(5) var<storage, read_write> out: array<f32>;

// Keys then values of every position of the sample: (MX, 2·MAXW).
var<workgroup> kv: array<f32, 1024>;

var<private> xa: array<f32, MX>;
var<private> qa: array<f32, MX>;
var<private> ka: array<f32, MX>;
var<private> va: array<f32, MX>;
var<private> ta: array<f32, MX>;
var<private> ya: array<f32, MX>;
var<private> wr: array<f32, MX>;
var<private> wr2: array<f32, MX>;

// index.wgsl's: a token's row, or −1 (NaN sums) if it is not an integer below `v`.
fn index_of(x: f32, v: u32) -> i32 {
    let r = round(x);
    if (r < 0.0 || r >= f32(v) || r != x) { return -1; }
    return i32(r);
}

// (*dst)[j0 + c] = lane c's v, c = 0..7, every index a literal.
fn spread8(dst: ptr<private, array<f32, MX>>, j0: u32, v: f32) {
    (*dst)[j0] = subgroupShuffle(v, 0u);
    (*dst)[j0 + 1u] = subgroupShuffle(v, 1u);
    (*dst)[j0 + 2u] = subgroupShuffle(v, 2u);
    (*dst)[j0 + 3u] = subgroupShuffle(v, 3u);
    (*dst)[j0 + 4u] = subgroupShuffle(v, 4u);
    (*dst)[j0 + 5u] = subgroupShuffle(v, 5u);
    (*dst)[j0 + 6u] = subgroupShuffle(v, 6u);
    (*dst)[j0 + 7u] = subgroupShuffle(v, 7u);
}

// w[off .. off + n] (n ≤ MX) into every lane's `dst`: ⌈n/8⌉ loads per SIMD group.
fn row(dst: ptr<private, array<f32, MX>>, off: u32, n: u32, lane: u32) {
    for (var j0 = 0u; j0 < n; j0 = j0 + 8u) {
        spread8(dst, j0, w[off + min(j0 + lane, n - 1u)]);
    }
}

// dst[j] = Σ_{k<kk} src[k]·w[wo + k·n + j] + w[bo + j], j < n, summed from 0 in k order
// (the shuffle matmul's per-column sums), the bias after (its store), ReLU last.
fn linear(src: ptr<private, array<f32, MX>>, dst: ptr<private, array<f32, MX>>, kk: u32, n: u32, wo: u32, bo: u32, relu: bool, lane: u32) {
    for (var j = 0u; j < n; j = j + 1u) { (*dst)[j] = 0.0; }
    for (var k = 0u; k < kk; k = k + 1u) {
        row(&wr, wo + k * n, n, lane);
        let xk = (*src)[k];
        for (var j = 0u; j < n; j = j + 1u) { (*dst)[j] = (*dst)[j] + xk * wr[j]; }
    }
    row(&wr, bo, n, lane);
    for (var j = 0u; j < n; j = j + 1u) {
        var v = (*dst)[j] + wr[j];
        if (relu) { v = max(v, 0.0); }
        (*dst)[j] = v;
    }
}

// x = LN(x + r) over W: layer_norm.wgsl's RES arithmetic (x + r as read, two sequential
// passes, inverseSqrt of the biased variance + eps).
fn add_norm(r: ptr<private, array<f32, MX>>, go: u32, bo: u32, lane: u32) {
    var s = 0.0;
    for (var c = 0u; c < W; c = c + 1u) { s = s + (xa[c] + (*r)[c]); }
    let mean = s / f32(W);
    var v = 0.0;
    for (var c = 0u; c < W; c = c + 1u) { let d = (xa[c] + (*r)[c]) - mean; v = v + d * d; }
    let rstd = inverseSqrt(v / f32(W) + p.eps);
    row(&wr, go, W, lane);
    row(&wr2, bo, W, lane);
    for (var c = 0u; c < W; c = c + 1u) {
        xa[c] = ((xa[c] + (*r)[c]) - mean) * rstd * wr[c] + wr2[c];
    }
}

// ---- attention: multi_head_attention.wgsl's `mha_fused` step for step (the same include).
//! include online_attention

fn att_head_dim() -> u32 { return W / H; }
fn att_scale() -> f32 { return p.scale; }

// ta = the heads' outputs of this lane's query qa over every position's keys and values.
fn attention(lane: u32) {
    let d_ = W / H;
    for (var h = 0u; h < H; h = h + 1u) {
        for (var d = 0u; d < d_; d = d + 1u) {
            qr[d] = qa[h * d_ + d];
            acc[d] = 0.0;
        }
        run_max = -3.4e38;
        run_sum = 0.0;
        for (var s0 = 0u; s0 < P; s0 = s0 + 8u) {
            let kb = min(s0 + lane, P - 1u) * 2u * MAXW + h * d_;
            for (var d = 0u; d < d_; d = d + 1u) {
                kr[d] = kv[kb + d];
                vr[d] = kv[kb + MAXW + d];
            }
            attend8(s0, P);
        }
        for (var d = 0u; d < d_; d = d + 1u) { ta[h * d_ + d] = acc[d] / run_sum; }
    }
}

@compute @workgroup_size(8, PG)
fn maskgit_predict(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) li: vec3<u32>) {
    let lane = li.x;
    let pos = li.y * 8u + lane;
    let n = min(wg.x + wg.y * 65535u, p.n - 1u);
    let r = n * P + min(pos, P - 1u);
    // The input: the fixed part, plus each group's table row (embedding_sum's order).
    for (var c = 0u; c < W; c = c + 1u) { xa[c] = base[p.off_b + r * W + c]; }
    for (var g = 0u; g < G; g = g + 1u) {
        let t = index_of(tokens[p.off_i + r * G + g], p.vocab);
        let tb = p.off_t + (g * p.vocab + u32(max(t, 0))) * W;
        for (var c = 0u; c < W; c = c + 1u) {
            xa[c] = xa[c] + select(bitcast<f32>(0x7fc00000u), tables[tb + c], t >= 0);
        }
    }
    for (var b = 0u; b < NB; b = b + 1u) {
        let o0 = p.blk[4u * b];
        let o1 = p.blk[4u * b + 1u];
        let o2 = p.blk[4u * b + 2u];
        let o3 = p.blk[4u * b + 3u];
        linear(&xa, &qa, W, W, o0.x, o0.y, false, lane);
        linear(&xa, &ka, W, W, o0.z, o0.w, false, lane);
        linear(&xa, &va, W, W, o1.x, o1.y, false, lane);
        // The previous block's readers are done before its keys are overwritten.
        workgroupBarrier();
        for (var c = 0u; c < W; c = c + 1u) {
            kv[pos * 2u * MAXW + c] = ka[c];
            kv[pos * 2u * MAXW + MAXW + c] = va[c];
        }
        workgroupBarrier();
        attention(lane);
        linear(&ta, &ya, W, W, o1.z, o1.w, false, lane);
        add_norm(&ya, o2.x, o2.y, lane);
        linear(&xa, &ta, W, F, o2.z, o2.w, true, lane);
        linear(&ta, &ya, F, W, o3.x, o3.y, false, lane);
        add_norm(&ya, o3.z, o3.w, lane);
    }
    linear(&xa, &ya, W, O, p.off_ow, p.off_ob, false, lane);
    for (var j = 0u; j < O; j = j + 1u) { out[p.off_o + r * O + j] = ya[j]; }
}
