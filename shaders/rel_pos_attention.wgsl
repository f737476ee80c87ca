// Relative-position multi-head attention (Transformer-XL; spec emerald.md §4.2–4.4), fused,
// one invocation per (batch, query, head). Shapes: q (B, T, H·D); k, v (B, S, H·D) with
// S = Th + T (Th cached keys first); pos (S, H·D), row d the projected sinusoid of distance d;
// u, vb (H·D) the content and position biases. Query i sits at absolute position a = Th + i
// and sees keys j in [lo(b, i), a] (the left context C and the is_first flags, computed by
// `attn_bounds`):
//   s_j = ((q_i + u)·k_j + (q_i + vb)·pos_{a−j}) · scale,   A = softmax_j(s),
//   A'_j = A_j · keep_j / (1 − drop)  (dropout on the probabilities, keep_j from Threefry),
//   out_i = Σ_j A'_j v_j.
// Window slots: key j of query i is slot j − (a − C) in [0, C], so per-(b, h, i) rows of
// W = C + 1 values hold probabilities and score gradients for the backward kernels.
// Imagination keeps its cache as a ring (`ring`: keys rotated by that many rows) that each
// step overwrites one row of, instead of re-concatenating (B, C + 1, H·D) per block.

override SHIFTED: bool = false;
// Invocations per workgroup: the launch shape of variants wg256 / wg64 (engine/variants.rs).
override WG: u32 = 256u;

struct P {
    b: u32,
    t: u32,
    s: u32,
    h: u32,
    d: u32,
    ctx: u32,
    off_q: u32,
    off_k: u32,
    off_v: u32,
    off_pos: u32,
    off_u: u32,
    off_vb: u32,
    off_lo: u32,
    off_out: u32,
    off_g: u32,
    key0: u32,
    key1: u32,
    scale: f32,
    drop: f32,
    // Keys, values and flags in a ring (forward and bounds only): logical key j is stored at
    // row (j + ring) mod S. 0: in order.
    ring: u32,
}

// Row of logical key j (< S) in the ring.
fn slot(pp: P, j: u32) -> u32 {
    let r = j + pp.ring;
    return select(r, r - pp.s, r >= pp.s);
}

fn lin(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * WG;
}

//! include threefry

// 1/(1 − drop) for kept probabilities, 0 for dropped: element ((b·H + h)·T + i)·S + j.
fn keep(pp: P, bi: u32, hh: u32, i: u32, j: u32) -> f32 {
    if (pp.drop <= 0.0) { return 1.0; }
    let idx = ((bi * pp.h + hh) * pp.t + i) * pp.s + j;
    let u = f32(threefry(pp.key0, pp.key1, idx, 0u).x >> 8u) * (1.0 / 16777216.0);
    return select(0.0, 1.0 / (1.0 - pp.drop), u >= pp.drop);
}

// ---- bounds: lo[b, i] from the flags (B, S): the latest flagged key f in [a − C, a] hides
// the keys before it (SHIFTED: up to and including it, except the query itself). Written
// into `aux` = [lo (B·T) | u (H·D) | vb (H·D)] together with copies of the two biases, so
// that the kernels below bind one small buffer instead of three: attn_backward_q then binds
// 8 storage buffers, WebGPU's default limit (engine/variants.rs). One invocation per
// (b, i) and per bias element, whichever is more.
@group(0) @binding(0) var<uniform> pb: P;
@group(0) @binding(1) var<storage, read> flags: array<f32>;
@group(0) @binding(2) var<storage, read> bnd_u: array<f32>;
@group(0) @binding(3) var<storage, read> bnd_vb: array<f32>;
@group(0) @binding(4) var<storage, read_write> aux_out: array<f32>;

@compute @workgroup_size(WG)
fn attn_bounds(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let r = lin(gid, nwg);
    let bt = pb.b * pb.t;
    let hd = pb.h * pb.d;
    if (r < hd) {
        aux_out[bt + r] = bnd_u[pb.off_u + r];
        aux_out[bt + hd + r] = bnd_vb[pb.off_vb + r];
    }
    if (r >= bt) { return; }
    let bi = r / pb.t;
    let i = r % pb.t;
    let a = pb.s - pb.t + i;
    var lo = select(0u, a - pb.ctx, a >= pb.ctx);
    for (var f = a + 1u; f > lo; f = f - 1u) {
        if (flags[pb.off_g + bi * pb.s + slot(pb, f - 1u)] != 0.0) {
            lo = select(f - 1u, min(f, a), SHIFTED);
            break;
        }
    }
    aux_out[r] = f32(lo);
}

// ---- forward
@group(0) @binding(0) var<uniform> p: P;
@group(0) @binding(1) var<storage, read> q: array<f32>;
@group(0) @binding(2) var<storage, read> k: array<f32>;
@group(0) @binding(3) var<storage, read> v: array<f32>;
@group(0) @binding(4) var<storage, read> pos: array<f32>;
// aux = [lo | u | vb] from attn_bounds; off_lo, off_u, off_vb index it.
@group(0) @binding(5) var<storage, read> aux: array<f32>;
@group(0) @binding(6) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(WG)
fn attn_forward(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let r = lin(gid, nwg);
    if (r >= p.b * p.t * p.h) { return; }
    let hh = r % p.h;
    let i = (r / p.h) % p.t;
    let bi = r / (p.h * p.t);
    let hd = p.h * p.d;
    let a = p.s - p.t + i;
    let lo = u32(aux[p.off_lo + bi * p.t + i]);
    let qb = p.off_q + (bi * p.t + i) * hd + hh * p.d;
    var sc: array<f32, 256>;
    // q + u and q + vb once per query, in private arrays: indexed by the (lane-uniform) loop
    // counter they are vector loads on llvmpipe, where storage loads in a loop are per-lane
    // loops (three of the five loads per score term before).
    var qu: array<f32, 256>;
    var qv: array<f32, 256>;
    for (var e = 0u; e < p.d; e = e + 1u) {
        let qe = q[qb + e];
        qu[e] = qe + aux[p.off_u + hh * p.d + e];
        qv[e] = qe + aux[p.off_vb + hh * p.d + e];
    }
    var m = -3.0e38;
    for (var j = lo; j <= a; j = j + 1u) {
        let kb = p.off_k + (bi * p.s + slot(p, j)) * hd + hh * p.d;
        let pbase = p.off_pos + (a - j) * hd + hh * p.d;
        var s = 0.0;
        for (var e = 0u; e < p.d; e = e + 1u) {
            s = s + qu[e] * k[kb + e] + qv[e] * pos[pbase + e];
        }
        s = s * p.scale;
        sc[j - lo] = s;
        m = max(m, s);
    }
    var z = 0.0;
    for (var j = lo; j <= a; j = j + 1u) {
        let e = exp(sc[j - lo] - m);
        sc[j - lo] = e;
        z = z + e;
    }
    for (var j = lo; j <= a; j = j + 1u) {
        sc[j - lo] = sc[j - lo] / z * keep(p, bi, hh, i, j);
    }
    let ob = p.off_out + (bi * p.t + i) * hd + hh * p.d;
    for (var e = 0u; e < p.d; e = e + 1u) {
        var acc = 0.0;
        for (var j = lo; j <= a; j = j + 1u) {
            acc = acc + sc[j - lo] * v[p.off_v + (bi * p.s + slot(p, j)) * hd + hh * p.d + e];
        }
        out[ob + e] = acc;
    }
}

// ---- backward, per (b, i, h): score gradients (times scale) and post-dropout probabilities
// into window rows, and the query gradient split into its content part Σ ds·k and its
// position part Σ ds·pos (their sums over queries are the gradients of u and vb).
@group(0) @binding(0) var<uniform> pq: P;
@group(0) @binding(1) var<storage, read> bq: array<f32>;
@group(0) @binding(2) var<storage, read> bk: array<f32>;
@group(0) @binding(3) var<storage, read> bvv: array<f32>;
@group(0) @binding(4) var<storage, read> bpos: array<f32>;
@group(0) @binding(5) var<storage, read> baux: array<f32>;
@group(0) @binding(6) var<storage, read> bg: array<f32>;
// (2, B, H, T, C + 1): score gradients, then post-dropout probabilities.
@group(0) @binding(7) var<storage, read_write> rows: array<f32>;
// (2, B, T, H·D): the content part, then the position part.
@group(0) @binding(8) var<storage, read_write> dq: array<f32>;

@compute @workgroup_size(WG)
fn attn_backward_q(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let r = lin(gid, nwg);
    if (r >= pq.b * pq.t * pq.h) { return; }
    let hh = r % pq.h;
    let i = (r / pq.h) % pq.t;
    let bi = r / (pq.h * pq.t);
    let hd = pq.h * pq.d;
    let a = pq.s - pq.t + i;
    let lo = u32(baux[pq.off_lo + bi * pq.t + i]);
    let qb = pq.off_q + (bi * pq.t + i) * hd + hh * pq.d;
    let gb = pq.off_g + (bi * pq.t + i) * hd + hh * pq.d;
    var pr: array<f32, 256>;
    var da: array<f32, 256>;
    var m = -3.0e38;
    for (var j = lo; j <= a; j = j + 1u) {
        let kb = pq.off_k + (bi * pq.s + j) * hd + hh * pq.d;
        let pbase = pq.off_pos + (a - j) * hd + hh * pq.d;
        let vb0 = pq.off_v + (bi * pq.s + j) * hd + hh * pq.d;
        var s = 0.0;
        var dot_gv = 0.0;
        for (var e = 0u; e < pq.d; e = e + 1u) {
            let qe = bq[qb + e];
            s = s + (qe + baux[pq.off_u + hh * pq.d + e]) * bk[kb + e] + (qe + baux[pq.off_vb + hh * pq.d + e]) * bpos[pbase + e];
            dot_gv = dot_gv + bg[gb + e] * bvv[vb0 + e];
        }
        pr[j - lo] = s * pq.scale;
        da[j - lo] = dot_gv * keep(pq, bi, hh, i, j);
        m = max(m, s * pq.scale);
    }
    var z = 0.0;
    for (var j = lo; j <= a; j = j + 1u) {
        let e = exp(pr[j - lo] - m);
        pr[j - lo] = e;
        z = z + e;
    }
    var mean = 0.0;
    for (var j = lo; j <= a; j = j + 1u) {
        pr[j - lo] = pr[j - lo] / z;
        mean = mean + pr[j - lo] * da[j - lo];
    }
    let w = pq.ctx + 1u;
    let row = ((bi * pq.h + hh) * pq.t + i) * w;
    let half = pq.b * pq.h * pq.t * w;
    // Slot of key j: j − (a − C); slots before `lo` (and before key 0) hold 0.
    for (var sl = 0u; sl < w; sl = sl + 1u) {
        rows[row + sl] = 0.0;
        rows[half + row + sl] = 0.0;
    }
    for (var j = lo; j <= a; j = j + 1u) {
        let sl = j + pq.ctx - a;
        let ds = pr[j - lo] * (da[j - lo] - mean) * pq.scale;
        rows[row + sl] = ds;
        rows[half + row + sl] = pr[j - lo] * keep(pq, bi, hh, i, j);
        // Reuse `da` for the scaled score gradient.
        da[j - lo] = ds;
    }
    let ob = (bi * pq.t + i) * hd + hh * pq.d;
    for (var e = 0u; e < pq.d; e = e + 1u) {
        var c = 0.0;
        var ps = 0.0;
        for (var j = lo; j <= a; j = j + 1u) {
            c = c + da[j - lo] * bk[pq.off_k + (bi * pq.s + j) * hd + hh * pq.d + e];
            ps = ps + da[j - lo] * bpos[pq.off_pos + (a - j) * hd + hh * pq.d + e];
        }
        dq[ob + e] = c;
        dq[pq.b * pq.t * hd + ob + e] = ps;
    }
}

// ---- backward, per (b, j, h): dk_j = Σ_i ds_ij (q_i + u), dv_j = Σ_i A'_ij g_i over the
// queries whose window holds key j.
@group(0) @binding(0) var<uniform> pk: P;
@group(0) @binding(1) var<storage, read> kq: array<f32>;
@group(0) @binding(2) var<storage, read> kaux: array<f32>;
@group(0) @binding(3) var<storage, read> kg: array<f32>;
@group(0) @binding(4) var<storage, read> krows: array<f32>;
@group(0) @binding(5) var<storage, read_write> dk: array<f32>;
@group(0) @binding(6) var<storage, read_write> dv: array<f32>;

@compute @workgroup_size(WG)
fn attn_backward_kv(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let r = lin(gid, nwg);
    if (r >= pk.b * pk.s * pk.h) { return; }
    let hh = r % pk.h;
    let j = (r / pk.h) % pk.s;
    let bi = r / (pk.h * pk.s);
    let hd = pk.h * pk.d;
    let th = pk.s - pk.t;
    let w = pk.ctx + 1u;
    let half = pk.b * pk.h * pk.t * w;
    // Queries i with a_i = th + i in [j, j + C].
    let i0 = select(0u, j - th, j >= th);
    let i1 = min(pk.t, j + pk.ctx + 1u - min(j + pk.ctx + 1u, th));
    let ob = (bi * pk.s + j) * hd + hh * pk.d;
    for (var e = 0u; e < pk.d; e = e + 1u) {
        var ak = 0.0;
        var av = 0.0;
        for (var i = i0; i < i1; i = i + 1u) {
            let sl = j + pk.ctx - (th + i);
            let row = ((bi * pk.h + hh) * pk.t + i) * w;
            let qi = kq[pk.off_q + (bi * pk.t + i) * hd + hh * pk.d + e] + kaux[pk.off_u + hh * pk.d + e];
            ak = ak + krows[row + sl] * qi;
            av = av + krows[half + row + sl] * kg[pk.off_g + (bi * pk.t + i) * hd + hh * pk.d + e];
        }
        dk[ob + e] = ak;
        dv[ob + e] = av;
    }
}

// ---- backward, per (distance d, h, e): dpos_d = Σ_{b, i} ds_{i, a_i − d} (q_i + vb); slot
// C − d, so distances above C get 0.
@group(0) @binding(0) var<uniform> pp: P;
@group(0) @binding(1) var<storage, read> pq2: array<f32>;
@group(0) @binding(2) var<storage, read> paux: array<f32>;
@group(0) @binding(3) var<storage, read> pds: array<f32>;
@group(0) @binding(4) var<storage, read_write> dpos: array<f32>;

@compute @workgroup_size(WG)
fn attn_backward_pos(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let r = lin(gid, nwg);
    let hd = pp.h * pp.d;
    if (r >= pp.s * hd) { return; }
    let col = r % hd;
    let hh = col / pp.d;
    let dist = r / hd;
    var acc = 0.0;
    if (dist <= pp.ctx) {
        let w = pp.ctx + 1u;
        let sl = pp.ctx - dist;
        for (var bi = 0u; bi < pp.b; bi = bi + 1u) {
            for (var i = 0u; i < pp.t; i = i + 1u) {
                let row = ((bi * pp.h + hh) * pp.t + i) * w;
                acc = acc + pds[row + sl] * (pq2[pp.off_q + (bi * pp.t + i) * hd + col] + paux[pp.off_vb + col]);
            }
        }
    }
    dpos[r] = acc;
}
