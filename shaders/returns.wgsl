// λ-returns, trajectory weights and the return normalisation of spec emerald.md §7.3.
// Returns are targets (no gradient flows through them), so neither kernel has a backward.

struct R {
    n: u32,
    h: u32,
    gamma: f32,
    lambda: f32,
    off_rew: u32,
    off_con: u32,
    off_cont0: u32,
    off_val: u32,
}

@group(0) @binding(0) var<uniform> r: R;
@group(0) @binding(1) var<storage, read> rew: array<f32>;
@group(0) @binding(2) var<storage, read> con: array<f32>;
@group(0) @binding(3) var<storage, read> cont0: array<f32>;
@group(0) @binding(4) var<storage, read> val: array<f32>;
@group(0) @binding(5) var<storage, read_write> ret: array<f32>;
@group(0) @binding(6) var<storage, read_write> weight: array<f32>;

// One invocation per start n over its H + 1 imagined states (rew, con, val: (N, H + 1);
// cont0: (N), the start's true continue). con holds continue logits: c_k = mode = [l > 0].
//   w_0 = c_0, w_k = w_{k−1}·γ·c_k                    (= Π_{j≤k} γ c_j / γ)
//   R_H = v_H, R_k = r_{k+1} + γ c_{k+1} ((1 − λ) v_{k+1} + λ R_{k+1})
// ret, weight: (N, H) for k = 0..H − 1.
@compute @workgroup_size(64)
fn lambda_returns(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let n = gid.x + gid.y * nwg.x * 64u;
    if (n >= r.n) { return; }
    let row = n * (r.h + 1u);
    var w = cont0[r.off_cont0 + n];
    weight[n * r.h] = w;
    for (var k = 1u; k < r.h; k = k + 1u) {
        let c = select(0.0, 1.0, con[r.off_con + row + k] > 0.0);
        w = w * r.gamma * c;
        weight[n * r.h + k] = w;
    }
    var acc = val[r.off_val + row + r.h];
    for (var j = 0u; j < r.h; j = j + 1u) {
        let k = r.h - 1u - j;
        let c = select(0.0, 1.0, con[r.off_con + row + k + 1u] > 0.0);
        acc = rew[r.off_rew + row + k + 1u]
            + r.gamma * c * ((1.0 - r.lambda) * val[r.off_val + row + k + 1u] + r.lambda * acc);
        ret[n * r.h + k] = acc;
    }
}

struct Q {
    len: u32,
    off: u32,
    q_lo: f32,
    q_hi: f32,
    rate: f32,
    limit: f32,
}

@group(0) @binding(0) var<uniform> q: Q;
@group(0) @binding(1) var<storage, read> xs: array<f32>;
@group(0) @binding(2) var<storage, read_write> state: array<f32>;

var<workgroup> partial: array<u32, 256>;

// An order-preserving map of f32 onto u32 (negative values flipped, positive ones above).
fn key(v: f32) -> u32 {
    let b = bitcast<u32>(v);
    return select(b | 0x80000000u, ~b, (b & 0x80000000u) != 0u);
}

fn unkey(k: u32) -> f32 {
    return bitcast<f32>(select(~k, k & 0x7fffffffu, (k & 0x80000000u) != 0u));
}

// The rank-th smallest of xs (0-based), exactly: bisection over the 2^32 keys, each step
// counting the keys ≤ mid across the workgroup. 32 steps of len/256 loads per invocation.
fn select_rank(lid: u32, rank: u32) -> f32 {
    var lo = 0u;
    var hi = 0xffffffffu;
    for (var it = 0u; it < 32u; it = it + 1u) {
        let mid = lo + (hi - lo) / 2u;
        var cnt = 0u;
        for (var i = lid; i < q.len; i = i + 256u) {
            cnt = cnt + select(0u, 1u, key(xs[q.off + i]) <= mid);
        }
        partial[lid] = cnt;
        workgroupBarrier();
        for (var s = 128u; s > 0u; s = s >> 1u) {
            if (lid < s) { partial[lid] = partial[lid] + partial[lid + s]; }
            workgroupBarrier();
        }
        let total = partial[0];
        workgroupBarrier();
        let enough = total >= rank + 1u;
        hi = select(hi, mid, enough);
        lo = select(mid + 1u, lo, enough);
    }
    return unkey(lo);
}

// torch.quantile(xs, p) with linear interpolation between the order statistics around
// p·(len − 1).
fn quantile(lid: u32, p: f32) -> f32 {
    let pos = p * f32(q.len - 1u);
    let i = u32(floor(pos));
    let frac = pos - f32(i);
    let a = select_rank(lid, i);
    let b = select_rank(lid, min(i + 1u, q.len - 1u));
    return a + frac * (b - a);
}

// One workgroup. state (5): P_lo, P_hi (EMA of the 5 %/95 % quantiles), the scale
// S = max(limit, P_hi − P_lo), and this batch's lo, hi.
//   P ← (1 − rate)·P + rate·quantile
@compute @workgroup_size(256)
fn return_norm(@builtin(local_invocation_id) lid3: vec3<u32>) {
    let lid = lid3.x;
    let lo = quantile(lid, q.q_lo);
    let hi = quantile(lid, q.q_hi);
    if (lid == 0u) {
        let p_lo = (1.0 - q.rate) * state[0] + q.rate * lo;
        let p_hi = (1.0 - q.rate) * state[1] + q.rate * hi;
        state[0] = p_lo;
        state[1] = p_hi;
        state[2] = max(q.limit, p_hi - p_lo);
        state[3] = lo;
        state[4] = hi;
    }
}
