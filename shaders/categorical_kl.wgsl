// Per-token KL between two unimixed categoricals (spec emerald.md §2, §6), one invocation per
// token (a row of K logits):
//   a = (1 − mix)·softmax(la) + mix/K,  b = (1 − mix)·softmax(lb) + mix/K,
//   kl[t] = mask[t] · Σ_k a_k (ln a_k − ln b_k).
// The backward gives the gradient of one side only (SIDE 0: la, SIDE 1: lb), the other being
// under stop-gradient, for an upstream gradient g[t]:
//   d/dla_j = g·mask·(1 − mix)·s_j·[(ln a_j − ln b_j) − Σ_k s_k (ln a_k − ln b_k)],  s = softmax(la)
//   d/dlb_j = −g·mask·(1 − mix)·u_j·[a_j/b_j − Σ_k u_k a_k/b_k],                   u = softmax(lb)

override SIDE: u32 = 0u;

struct P {
    tokens: u32,
    k: u32,
    off_a: u32,
    off_b: u32,
    off_m: u32,
    off_out: u32,
    off_g: u32,
    has_mask: u32,
    mix: f32,
}

@group(0) @binding(0) var<uniform> p: P;
@group(0) @binding(1) var<storage, read> la: array<f32>;
@group(0) @binding(2) var<storage, read> lb: array<f32>;
@group(0) @binding(3) var<storage, read> mask: array<f32>;
@group(0) @binding(4) var<storage, read_write> out: array<f32>;

fn lin(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * 256u;
}

fn row_max(base: u32, which: u32) -> f32 {
    var m = select(lb[base], la[base], which == 0u);
    for (var k = 1u; k < p.k; k = k + 1u) {
        m = max(m, select(lb[base + k], la[base + k], which == 0u));
    }
    return m;
}

// ln Σ exp(l − m) for the row, so softmax_k = exp(l_k − m − lse).
fn row_lse(base: u32, which: u32, m: f32) -> f32 {
    var s = 0.0;
    for (var k = 0u; k < p.k; k = k + 1u) {
        s = s + exp(select(lb[base + k], la[base + k], which == 0u) - m);
    }
    return log(s);
}

@compute @workgroup_size(256)
fn categorical_kl_forward(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let t = lin(gid, nwg);
    if (t >= p.tokens) { return; }
    var w = 1.0;
    if (p.has_mask == 1u) { w = mask[p.off_m + t]; }
    if (w == 0.0) {
        out[p.off_out + t] = 0.0;
        return;
    }
    let ba = p.off_a + t * p.k;
    let bb = p.off_b + t * p.k;
    let ma = row_max(ba, 0u);
    let sa = row_lse(ba, 0u, ma);
    let mb = row_max(bb, 1u);
    let sb = row_lse(bb, 1u, mb);
    let u = p.mix / f32(p.k);
    var kl = 0.0;
    for (var k = 0u; k < p.k; k = k + 1u) {
        let a = (1.0 - p.mix) * exp(la[ba + k] - ma - sa) + u;
        let b = (1.0 - p.mix) * exp(lb[bb + k] - mb - sb) + u;
        kl = kl + a * (log(a) - log(b));
    }
    out[p.off_out + t] = w * kl;
}

@group(0) @binding(0) var<uniform> q: P;
@group(0) @binding(1) var<storage, read> qa: array<f32>;
@group(0) @binding(2) var<storage, read> qb: array<f32>;
@group(0) @binding(3) var<storage, read> qm: array<f32>;
@group(0) @binding(4) var<storage, read> qg: array<f32>;
@group(0) @binding(5) var<storage, read_write> dl: array<f32>;

@compute @workgroup_size(256)
fn categorical_kl_backward(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let t = lin(gid, nwg);
    if (t >= q.tokens) { return; }
    var w = qg[q.off_g + t];
    if (q.has_mask == 1u) { w = w * qm[q.off_m + t]; }
    let ba = q.off_a + t * q.k;
    let bb = q.off_b + t * q.k;
    let o = t * q.k;
    if (w == 0.0) {
        for (var k = 0u; k < q.k; k = k + 1u) { dl[o + k] = 0.0; }
        return;
    }
    var ma = qa[ba];
    var mb = qb[bb];
    for (var k = 1u; k < q.k; k = k + 1u) {
        ma = max(ma, qa[ba + k]);
        mb = max(mb, qb[bb + k]);
    }
    var sa = 0.0;
    var sb = 0.0;
    for (var k = 0u; k < q.k; k = k + 1u) {
        sa = sa + exp(qa[ba + k] - ma);
        sb = sb + exp(qb[bb + k] - mb);
    }
    let lsa = log(sa);
    let lsb = log(sb);
    let u = q.mix / f32(q.k);
    // First pass: the weighted mean the formula subtracts; second: the gradient.
    var mean = 0.0;
    for (var k = 0u; k < q.k; k = k + 1u) {
        let s = exp(qa[ba + k] - ma - lsa);
        let r = exp(qb[bb + k] - mb - lsb);
        let a = (1.0 - q.mix) * s + u;
        let b = (1.0 - q.mix) * r + u;
        if (SIDE == 0u) { mean = mean + s * (log(a) - log(b)); } else { mean = mean + r * a / b; }
    }
    for (var k = 0u; k < q.k; k = k + 1u) {
        let s = exp(qa[ba + k] - ma - lsa);
        let r = exp(qb[bb + k] - mb - lsb);
        let a = (1.0 - q.mix) * s + u;
        let b = (1.0 - q.mix) * r + u;
        if (SIDE == 0u) {
            dl[o + k] = w * (1.0 - q.mix) * s * ((log(a) - log(b)) - mean);
        } else {
            dl[o + k] = -w * (1.0 - q.mix) * r * (a / b - mean);
        }
    }
}
