// Symlog twohot cross-entropy (spec emerald.md §6.1), forward and gradient in one pass, one
// invocation per row: logits (N, 255) over bins linspace(−20, 20, 255) in symlog space,
// target x (N) raw. y = symlog(x) = sign(x)·ln(1 + |x|); below = #(bins ≤ y) − 1 and
// above = 255 − #(bins > y), clipped to [0, 254]; weight 1 on one bin when they agree, else
// w_below = |b_above − y| / (|b_below − y| + |b_above − y|), w_above = 1 − w_below.
// loss[n] = −Σ_k t_k · log_softmax(logits)_k; dlogits[n, k] = softmax_k − t_k (for a unit
// upstream gradient; the op scales it).

const BINS: u32 = 255u;

struct P {
    rows: u32,
    off_l: u32,
    off_x: u32,
    off_loss: u32,
}

@group(0) @binding(0) var<uniform> p: P;
@group(0) @binding(1) var<storage, read> logits: array<f32>;
@group(0) @binding(2) var<storage, read> targ: array<f32>;
@group(0) @binding(3) var<storage, read_write> loss: array<f32>;
@group(0) @binding(4) var<storage, read_write> grad: array<f32>;

fn bin(i: u32) -> f32 {
    // numpy linspace: start + i·step, the last element exactly the stop.
    if (i == BINS - 1u) { return 20.0; }
    return -20.0 + f32(i) * (40.0 / 254.0);
}

@compute @workgroup_size(256)
fn symlog_twohot(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let r = gid.x + gid.y * nwg.x * 256u;
    if (r >= p.rows) { return; }
    let x = targ[p.off_x + r];
    let y = sign(x) * log(1.0 + abs(x));
    var n_le = 0u;
    var n_gt = 0u;
    for (var k = 0u; k < BINS; k = k + 1u) {
        let b = bin(k);
        n_le = n_le + select(0u, 1u, b <= y);
        n_gt = n_gt + select(0u, 1u, b > y);
    }
    let below = u32(clamp(i32(n_le) - 1, 0, 254));
    let above = u32(clamp(i32(BINS) - i32(n_gt), 0, 254));
    var w_below = 1.0;
    var w_above = 0.0;
    if (below != above) {
        let db = abs(bin(below) - y);
        let da = abs(bin(above) - y);
        w_below = da / (db + da);
        w_above = 1.0 - w_below;
    }
    let base = p.off_l + r * BINS;
    var m = logits[base];
    for (var k = 1u; k < BINS; k = k + 1u) { m = max(m, logits[base + k]); }
    var s = 0.0;
    for (var k = 0u; k < BINS; k = k + 1u) { s = s + exp(logits[base + k] - m); }
    let lse = m + log(s);
    var ce = 0.0;
    for (var k = 0u; k < BINS; k = k + 1u) {
        var t = 0.0;
        if (k == below) { t = t + w_below; }
        if (k == above) { t = t + w_above; }
        let lp = logits[base + k] - lse;
        ce = ce - t * lp;
        grad[r * BINS + k] = exp(lp) - t;
    }
    loss[p.off_loss + r] = ce;
}
