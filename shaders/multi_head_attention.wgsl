// Multi-head attention off the tape, fused (engine/variants.rs, family `mha`, variant
// `fused`): out (B, T, H·D) = softmax(q_h·k_hᵀ/√D)·v_h per head, q (B, T, H·D) and k, v
// (B, S, H·D) read in place, no dropout. One SIMD group of 8 lanes per (batch·head, 8
// queries): lane l loads key and value row s0 + l once per 8 keys and hands them to the
// other lanes with `subgroupShuffle(x, c)`, c a literal (a vector permute on llvmpipe),
// so a query reads 2·D values per 8 keys instead of 16·D, and the softmax is taken online
// (running max and sum; Milakov & Gimelshein 2018) in the same pass: one dispatch instead
// of the two products, the scale and the softmax. Needs subgroups of exactly 8 lanes
// (llvmpipe's); variants.rs never selects it elsewhere. Queries past T are clamped: those
// lanes redo query T − 1 and store its values again.

// Head width D ≤ MAXD (online_attention's 32; the host checks; one pipeline per head width).
override D: u32 = 4u;

struct Mha {
    t: u32,
    s: u32,
    heads: u32,
    off_q: u32,
    off_k: u32,
    off_v: u32,
    off_o: u32,
    scale: f32,
}

@group(0) @binding(0) var<uniform> p: Mha;
@group(0) @binding(1) var<storage, read> q: array<f32>;
@group(0) @binding(2) var<storage, read> k: array<f32>;
@group(0) @binding(3) var<storage, read> v: array<f32>;
@group(0) @binding(4) var<storage, read_write> o: array<f32>;

//! include online_attention

fn att_head_dim() -> u32 { return D; }
fn att_scale() -> f32 { return p.scale; }

@compute @workgroup_size(8)
fn mha_fused(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) li: vec3<u32>) {
    let lane = li.x;
    let bh = wg.y;
    let bi = bh / p.heads;
    let h = bh % p.heads;
    let t = min(wg.x * 8u + lane, p.t - 1u);
    let hd = p.heads * D;
    let qb = p.off_q + (bi * p.t + t) * hd + h * D;
    for (var d = 0u; d < D; d = d + 1u) {
        qr[d] = q[qb + d];
        acc[d] = 0.0;
    }
    // Key 0 is live in the first group, so the −3.4e38 start never meets exp of itself.
    run_max = -3.4e38;
    run_sum = 0.0;
    for (var s0 = 0u; s0 < p.s; s0 = s0 + 8u) {
        let row = bi * p.s + min(s0 + lane, p.s - 1u);
        let kb = p.off_k + row * hd + h * D;
        let vb = p.off_v + row * hd + h * D;
        for (var d = 0u; d < D; d = d + 1u) {
            kr[d] = k[kb + d];
            vr[d] = v[vb + d];
        }
        attend8(s0, p.s);
    }
    let ob = p.off_o + (bi * p.t + t) * hd + h * D;
    for (var d = 0u; d < D; d = d + 1u) {
        o[ob + d] = acc[d] / run_sum;
    }
}
