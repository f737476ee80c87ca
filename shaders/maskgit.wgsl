// MaskGIT (spec emerald.md §5): token confidences and the batched lowest-n selection.
//
// `maskgit_confidence`, one invocation per token (N·L tokens of K classes):
//   conf = ln(Σ_k softmax(logits)_k · stoch_k) + Gumbel,  or +∞ (3e38) for a token that was
//   not masked in the previous pass (`prev_mask` 0): fixed tokens are never re-masked.
// `maskgit_select`, one workgroup per sample: mask = 1 on the n lowest confidences of the
//   sample's L tokens (L ≤ 1024), ties broken by the lower token index, via a bitonic sort
//   of (conf, index) pairs in workgroup memory. n comes from `counts` (per sample, from the
//   host) or, without counts, from the uniform.
// `maskgit_select_count`, one invocation per token: the same mask from the token's rank,
//   counted — the number of the sample's tokens before it in (conf, index) order — with no
//   workgroup memory and no barrier. O(L) loads per token against the sort's O(log² L)
//   barriered stages: the variant for short rows (engine/variants.rs, family `maskgit`).
// `maskgit_tokens`, one invocation per token: a decoding pass's input, the mask token K
//   where the pass re-predicts, the token's sampled class elsewhere (the first index of the
//   max of its one-hot row, as `argmax`): argmax and where_select in one dispatch (issue 43).
//   The pass's other fused step, the merge of its prediction, is categorical.wgsl's
//   `maskgit_merge` (it samples).

const MAXL: u32 = 1024u;

struct C {
    tokens: u32,
    k: u32,
    off_l: u32,
    off_s: u32,
    off_prev: u32,
    has_prev: u32,
    key0: u32,
    key1: u32,
}

//! include threefry
//! include maskgit_confidence

@group(0) @binding(0) var<uniform> pc: C;
@group(0) @binding(1) var<storage, read> logits: array<f32>;
@group(0) @binding(2) var<storage, read> stoch: array<f32>;
@group(0) @binding(3) var<storage, read> prev: array<f32>;
@group(0) @binding(4) var<storage, read_write> conf: array<f32>;

@compute @workgroup_size(256)
fn maskgit_confidence(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    _ = prev[0];
    let t = gid.x + gid.y * nwg.x * 256u;
    if (t >= pc.tokens) { return; }
    if (pc.has_prev == 1u && prev[pc.off_prev + t] == 0.0) {
        conf[t] = 3.0e38;
        return;
    }
    conf[t] = token_confidence(pc.off_l + t * pc.k, pc.off_s + t * pc.k, pc.k, t, pc.key0, pc.key1);
}

fn conf_logit(i: u32) -> f32 { return logits[i]; }
fn conf_stoch(i: u32) -> f32 { return stoch[i]; }

struct S {
    samples: u32,
    len: u32,
    pow2: u32,
    has_counts: u32,
    fixed_n: u32,
    off_conf: u32,
    off_counts: u32,
}

@group(0) @binding(0) var<uniform> ps: S;
@group(0) @binding(1) var<storage, read> sconf: array<f32>;
@group(0) @binding(2) var<storage, read> counts: array<f32>;
@group(0) @binding(3) var<storage, read_write> mask: array<f32>;

var<workgroup> keys: array<f32, 1024>;
var<workgroup> ids: array<u32, 1024>;

@compute @workgroup_size(256)
fn maskgit_select(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) li: vec3<u32>) {
    _ = counts[0];
    let smp = wg.x + wg.y * 65535u;
    // Every invocation of the workgroup runs the same barriers; only the writes are guarded.
    let live = smp < ps.samples;
    let base = ps.off_conf + smp * ps.len;
    for (var e = li.x; e < ps.pow2; e = e + 256u) {
        var c = 3.4e38;
        if (live && e < ps.len) { c = sconf[base + e]; }
        keys[e] = c;
        ids[e] = e;
    }
    workgroupBarrier();
    for (var size = 2u; size <= ps.pow2; size = size * 2u) {
        for (var stride = size / 2u; stride > 0u; stride = stride / 2u) {
            for (var e = li.x; e < ps.pow2; e = e + 256u) {
                let partner = e ^ stride;
                if (partner > e) {
                    let up = (e & size) == 0u;
                    let ke = keys[e];
                    let kp = keys[partner];
                    // (conf, index) order: the smaller index first on equal confidence.
                    let greater = ke > kp || (ke == kp && ids[e] > ids[partner]);
                    if (greater == up) {
                        keys[e] = kp;
                        keys[partner] = ke;
                        let t = ids[e];
                        ids[e] = ids[partner];
                        ids[partner] = t;
                    }
                }
            }
            workgroupBarrier();
        }
    }
    var n = ps.fixed_n;
    if (ps.has_counts == 1u && live) { n = u32(counts[ps.off_counts + smp]); }
    for (var e = li.x; e < ps.pow2; e = e + 256u) {
        if (live && ids[e] < ps.len) {
            mask[smp * ps.len + ids[e]] = select(0.0, 1.0, e < n);
        }
    }
}

@compute @workgroup_size(64)
fn maskgit_select_count(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    _ = counts[0];
    let t = gid.x + gid.y * nwg.x * 64u;
    if (t >= ps.samples * ps.len) { return; }
    let smp = t / ps.len;
    let e = t - smp * ps.len;
    let base = ps.off_conf + smp * ps.len;
    let c = sconf[base + e];
    // Tokens before e in (conf, index) order: smaller, or equal with a lower index.
    var rank = 0u;
    for (var j = 0u; j < ps.len; j = j + 1u) {
        let cj = sconf[base + j];
        rank = rank + select(0u, 1u, cj < c || (cj == c && j < e));
    }
    var n = ps.fixed_n;
    if (ps.has_counts == 1u) { n = u32(counts[ps.off_counts + smp]); }
    mask[t] = select(0.0, 1.0, rank < n);
}

struct T {
    tokens: u32,
    k: u32,
    off_mask: u32,
    off_s: u32,
    mask_token: f32,
}

@group(0) @binding(0) var<uniform> pt: T;
@group(0) @binding(1) var<storage, read> tmask: array<f32>;
@group(0) @binding(2) var<storage, read> tstoch: array<f32>;
@group(0) @binding(3) var<storage, read_write> tokens: array<f32>;

@compute @workgroup_size(256)
fn maskgit_tokens(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let t = gid.x + gid.y * nwg.x * 256u;
    if (t >= pt.tokens) { return; }
    let b = pt.off_s + t * pt.k;
    var best = tstoch[b];
    var arg = 0u;
    for (var c = 1u; c < pt.k; c = c + 1u) {
        let v = tstoch[b + c];
        if (v > best) { best = v; arg = c; }
    }
    tokens[t] = select(f32(arg), pt.mask_token, tmask[pt.off_mask + t] != 0.0);
}
