// Categorical distributions over the last axis with unimix (spec emerald.md §2):
// p = (1 − mix)·softmax(l) + mix/K, one invocation per row of K logits.
//   `categorical_sample`: one-hot of the inverse-CDF sample idx = Σ_{k<K−1} [u > cdf_k], with
//     u the row's counter-based uniform (Threefry, as random.wgsl);
//   `categorical_entropy`: H = −Σ p ln p, and `categorical_log_prob`: Σ a_k ln p_k for a
//     one-hot (or any weight) row a;
//   `categorical_backward`: the gradients, by MODE: 0 straight-through (g through p),
//     1 entropy, 2 log-prob;
//   `maskgit_merge`: a MaskGIT decoding pass's update in one dispatch (issue 43): rows the
//     pass re-predicted (mask a = 1) take its logits l and their sample (the same draw as
//     `categorical_sample` of l, row for row), the others keep the previous logits g and
//     sample `prev_stoch`: a sample and two where_selects before.
//   `maskgit_step`: between two decoding passes, one workgroup per sample: the merge (or,
//     after the first pass, the sample of every token), the next pass's confidences
//     (maskgit.wgsl's), its selection (`maskgit_select_count`'s rank, counted over the
//     confidences in workgroup memory) and its input tokens (`maskgit_tokens`'): four
//     dispatches in one, the same values.
// Every entry point uses the same four bindings (phony reads keep the unused ones in the
// automatic layout, which the host's binding order relies on).

override MODE: u32 = 0u;

struct P {
    rows: u32,
    k: u32,
    off_l: u32,
    off_a: u32,
    off_g: u32,
    off_out: u32,
    key0: u32,
    key1: u32,
    mix: f32,
    // maskgit_merge: the previous sample's and the merged logits' offsets.
    off_prev: u32,
    off_merged: u32,
    // maskgit_step: tokens per sample, the next pass's count, whether this pass had a mask
    // (0: the first pass, every token sampled), the next confidences' key, the offsets of
    // the next mask and tokens, the MASK token.
    len: u32,
    count: u32,
    has_mask: u32,
    ckey0: u32,
    ckey1: u32,
    off_mask: u32,
    off_tok: u32,
    mask_token: f32,
}

fn lin(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * 256u;
}

//! include threefry
//! include maskgit_confidence

@group(0) @binding(0) var<uniform> p: P;
@group(0) @binding(1) var<storage, read> l: array<f32>;
@group(0) @binding(2) var<storage, read> a: array<f32>;
@group(0) @binding(3) var<storage, read> g: array<f32>;
@group(0) @binding(4) var<storage, read_write> out: array<f32>;

// (max, ln Σ exp(l − max)) of row r.
fn stats(base: u32) -> vec2<f32> {
    var m = l[base];
    for (var k = 1u; k < p.k; k = k + 1u) { m = max(m, l[base + k]); }
    var s = 0.0;
    for (var k = 0u; k < p.k; k = k + 1u) { s = s + exp(l[base + k] - m); }
    return vec2<f32>(m, log(s));
}

fn soft(base: u32, k: u32, st: vec2<f32>) -> f32 {
    return exp(l[base + k] - st.x - st.y);
}

// The inverse-CDF sample of row r (its first logit at `base`): Σ_{k<K−1} [u > cdf_k].
fn sample_index(base: u32, r: u32) -> u32 {
    let st = stats(base);
    let u = f32(threefry(p.key0, p.key1, r, 0u).x >> 8u) * (1.0 / 16777216.0);
    let um = p.mix / f32(p.k);
    var cdf = 0.0;
    var idx = 0u;
    for (var k = 0u; k + 1u < p.k; k = k + 1u) {
        cdf = cdf + (1.0 - p.mix) * soft(base, k, st) + um;
        idx = idx + select(0u, 1u, u > cdf);
    }
    return idx;
}

// Row `o` (its first element) of `out`: the one-hot of class idx.
fn store_one_hot(o: u32, idx: u32) {
    for (var k = 0u; k < p.k; k = k + 1u) {
        out[p.off_out + o + k] = select(0.0, 1.0, k == idx);
    }
}

@compute @workgroup_size(256)
fn categorical_sample(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    _ = a[0];
    _ = g[0];
    _ = l[0];
    let r = lin(gid, nwg);
    if (r >= p.rows) { return; }
    store_one_hot(r * p.k, sample_index(p.off_l + r * p.k, r));
}

@group(0) @binding(5) var<storage, read> prev_stoch: array<f32>;
@group(0) @binding(6) var<storage, read_write> merged: array<f32>;

@compute @workgroup_size(256)
fn maskgit_merge(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let r = lin(gid, nwg);
    if (r >= p.rows) { return; }
    merge_row(r, a[p.off_a + r] != 0.0);
}

// Row r of the merge: re-predicted (`fresh`) rows take the pass's logits and their sample,
// the others keep the previous logits and sample.
fn merge_row(r: u32, fresh: bool) {
    let o = r * p.k;
    if (fresh) {
        let base = p.off_l + o;
        store_one_hot(o, sample_index(base, r));
        for (var k = 0u; k < p.k; k = k + 1u) {
            merged[p.off_merged + o + k] = l[base + k];
        }
    } else {
        for (var k = 0u; k < p.k; k = k + 1u) {
            out[p.off_out + o + k] = prev_stoch[p.off_prev + o + k];
            merged[p.off_merged + o + k] = g[p.off_g + o + k];
        }
    }
}

@compute @workgroup_size(256)
fn categorical_entropy(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    _ = a[0];
    _ = g[0];
    _ = l[0];
    let r = lin(gid, nwg);
    if (r >= p.rows) { return; }
    let base = p.off_l + r * p.k;
    let st = stats(base);
    let um = p.mix / f32(p.k);
    var h = 0.0;
    for (var k = 0u; k < p.k; k = k + 1u) {
        let q = (1.0 - p.mix) * soft(base, k, st) + um;
        h = h - q * log(q);
    }
    out[p.off_out + r] = h;
}

@compute @workgroup_size(256)
fn categorical_log_prob(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    _ = a[0];
    _ = g[0];
    _ = l[0];
    let r = lin(gid, nwg);
    if (r >= p.rows) { return; }
    let base = p.off_l + r * p.k;
    let st = stats(base);
    let um = p.mix / f32(p.k);
    var lp = 0.0;
    for (var k = 0u; k < p.k; k = k + 1u) {
        let w = a[p.off_a + r * p.k + k];
        if (w != 0.0) { lp = lp + w * log((1.0 - p.mix) * soft(base, k, st) + um); }
    }
    out[p.off_out + r] = lp;
}

// MODE 0 (straight-through, g per element):   dl_j = (1 − mix)·s_j·(g_j − Σ_k g_k s_k)
// MODE 1 (entropy, g per row):                 dl_j = g·(1 − mix)·s_j·(Σ_k s_k ln p_k − ln p_j)
// MODE 2 (log-prob of a, g per row):           dl_j = g·(1 − mix)·s_j·(a_j/p_j − Σ_k a_k s_k/p_k)
@compute @workgroup_size(256)
fn categorical_backward(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    _ = a[0];
    _ = g[0];
    _ = l[0];
    let r = lin(gid, nwg);
    if (r >= p.rows) { return; }
    let base = p.off_l + r * p.k;
    let st = stats(base);
    let um = p.mix / f32(p.k);
    var mean = 0.0;
    for (var k = 0u; k < p.k; k = k + 1u) {
        let s = soft(base, k, st);
        let q = (1.0 - p.mix) * s + um;
        if (MODE == 0u) {
            mean = mean + g[p.off_g + r * p.k + k] * s;
        } else if (MODE == 1u) {
            mean = mean + s * log(q);
        } else {
            mean = mean + a[p.off_a + r * p.k + k] * s / q;
        }
    }
    for (var k = 0u; k < p.k; k = k + 1u) {
        let s = soft(base, k, st);
        let q = (1.0 - p.mix) * s + um;
        var d = 0.0;
        if (MODE == 0u) {
            d = g[p.off_g + r * p.k + k] - mean;
        } else if (MODE == 1u) {
            d = g[p.off_g + r] * (mean - log(q));
        } else {
            d = g[p.off_g + r] * (a[p.off_a + r * p.k + k] / q - mean);
        }
        out[r * p.k + k] = (1.0 - p.mix) * s * d;
    }
}

// The next pass's mask (binding 7 at `off_mask`) and tokens (at `off_tok`), one buffer.
@group(0) @binding(7) var<storage, read_write> next: array<f32>;

var<workgroup> step_conf: array<f32, 1024>;

// The confidence reads the merged rows this invocation has just written.
fn conf_logit(i: u32) -> f32 { return merged[i]; }
fn conf_stoch(i: u32) -> f32 { return out[i]; }

@compute @workgroup_size(64)
fn maskgit_step(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) li: vec3<u32>) {
    _ = a[0];
    _ = g[0];
    _ = prev_stoch[0];
    let smp = wg.x + wg.y * 65535u;
    let first = smp * p.len;
    // Workgroups past the last sample (a grid split over y) write nothing, yet meet the barrier.
    let live = first < p.rows;
    for (var e = li.x; live && e < p.len; e = e + 64u) {
        let r = first + e;
        let o = r * p.k;
        let fresh = p.has_mask == 0u || a[p.off_a + r] != 0.0;
        merge_row(r, fresh);
        // A token this pass did not re-predict is fixed for good (+∞, never selected).
        var c = 3.0e38;
        if (fresh) {
            c = token_confidence(p.off_merged + o, p.off_out + o, p.k, r, p.ckey0, p.ckey1);
        }
        step_conf[e] = c;
    }
    workgroupBarrier();
    for (var e = li.x; live && e < p.len; e = e + 64u) {
        let c = step_conf[e];
        var rank = 0u;
        for (var j = 0u; j < p.len; j = j + 1u) {
            let cj = step_conf[j];
            rank = rank + select(0u, 1u, cj < c || (cj == c && j < e));
        }
        let r = first + e;
        let sb = p.off_out + r * p.k;
        var best = out[sb];
        var arg = 0u;
        for (var k = 1u; k < p.k; k = k + 1u) {
            let v = out[sb + k];
            if (v > best) { best = v; arg = k; }
        }
        let masked = rank < p.count;
        next[p.off_mask + r] = select(0.0, 1.0, masked);
        next[p.off_tok + r] = select(f32(arg), p.mask_token, masked);
    }
}
