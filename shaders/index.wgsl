// Index ops. Indices are f32 holding exact integers (exact below 2^24). An index outside
// [0, V) yields NaN rows (embedding) or all-zero rows (one-hot) rather than reading out of
// bounds or silently aliasing another row.

struct Idx {
    n: u32,
    d: u32,
    v: u32,
    off_t: u32,
    off_i: u32,
    off_o: u32,
    chunk: u32,
}

// llvmpipe (lavapipe) ends every invocation's loops after 65535 iterations in total (its
// loop limiter counts all loops of the invocation together), so no invocation here loops
// over more than 16384 elements (`engine::ops::LOOP_CHUNK`): the embedding backward writes
// one partial table per chunk of indices, summed afterwards.


fn lin(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * 256u;
}

fn index_of(x: f32, v: u32) -> i32 {
    let r = round(x);
    if (r < 0.0 || r >= f32(v) || r != x) { return -1; }
    return i32(r);
}

// out (N, D) = table (V, D) [idx (N)].
@group(0) @binding(0) var<uniform> pe: Idx;
@group(0) @binding(1) var<storage, read> et: array<f32>;
@group(0) @binding(2) var<storage, read> ei: array<f32>;
@group(0) @binding(3) var<storage, read_write> eo: array<f32>;

@compute @workgroup_size(256)
fn embedding_forward(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let o = lin(gid, nwg);
    if (o >= pe.n * pe.d) { return; }
    let row = index_of(ei[pe.off_i + o / pe.d], pe.v);
    var val = bitcast<f32>(0x7fc00000u);
    if (row >= 0) { val = et[pe.off_t + u32(row) * pe.d + o % pe.d]; }
    eo[pe.off_o + o] = val;
}

// Partial dtable (⌈N/chunk⌉, V, D): for each (chunk, v, d), Σ over n in the chunk with
// idx[n] = v of g[n, d]. One invocation per partial-table element (no float atomics in WGSL).
@group(0) @binding(0) var<uniform> pb: Idx;
@group(0) @binding(1) var<storage, read> bi: array<f32>;
@group(0) @binding(2) var<storage, read> bg: array<f32>;
@group(0) @binding(3) var<storage, read_write> bo: array<f32>;

@compute @workgroup_size(256)
fn embedding_backward(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let o = lin(gid, nwg);
    let nch = (pb.n + pb.chunk - 1u) / pb.chunk;
    if (o >= nch * pb.v * pb.d) { return; }
    let v = i32((o / pb.d) % pb.v);
    let c = o % pb.d;
    let i0 = (o / (pb.d * pb.v)) * pb.chunk;
    var acc = 0.0;
    for (var i = i0; i < min(pb.n, i0 + pb.chunk); i = i + 1u) {
        if (index_of(bi[pb.off_i + i], pb.v) == v) {
            acc = acc + bg[pb.off_t + i * pb.d + c];
        }
    }
    bo[o] = acc;
}

// out (N, C) one-hot of idx (N); here d = C.
@group(0) @binding(0) var<uniform> ph: Idx;
@group(0) @binding(1) var<storage, read> hi: array<f32>;
@group(0) @binding(2) var<storage, read_write> ho: array<f32>;

@compute @workgroup_size(256)
fn one_hot(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let o = lin(gid, nwg);
    if (o >= ph.n * ph.d) { return; }
    let k = index_of(hi[ph.off_i + o / ph.d], ph.d);
    ho[ph.off_o + o] = select(0.0, 1.0, k == i32(o % ph.d));
}

// out (N) = first index of the maximum of each row of x (N, D); NaN compares false.
@group(0) @binding(0) var<uniform> pa: Idx;
@group(0) @binding(1) var<storage, read> ax: array<f32>;
@group(0) @binding(2) var<storage, read_write> ao: array<f32>;

@compute @workgroup_size(256)
fn argmax(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let r = lin(gid, nwg);
    if (r >= pa.n) { return; }
    let b = pa.off_t + r * pa.d;
    var best = ax[b];
    var arg = 0u;
    for (var c = 1u; c < pa.d; c = c + 1u) {
        let v = ax[b + c];
        if (v > best) { best = v; arg = c; }
    }
    ao[pa.off_o + r] = f32(arg);
}

// out (R, D) = base (R, D) + Σ_g tables (G, V, D)[g, idx (R, G)[r, g], :]: the sum of one
// row per group. MaskGIT's input layer in imagination: its G token embeddings times the
// layer's weight are a sum of G rows of precomputed (V, D) tables, 32 loads per output
// instead of a 1 280-long dot product. G is a constant (≤ 32 unrolls the loop: no loop left
// on llvmpipe). An index outside [0, V) makes the output NaN.
override G: u32 = 1u;

struct Esum {
    r: u32,
    d: u32,
    v: u32,
    off_t: u32,
    off_i: u32,
    off_b: u32,
    off_o: u32,
}

@group(0) @binding(0) var<uniform> ps: Esum;
@group(0) @binding(1) var<storage, read> st: array<f32>;
@group(0) @binding(2) var<storage, read> si: array<f32>;
@group(0) @binding(3) var<storage, read> sb: array<f32>;
@group(0) @binding(4) var<storage, read_write> so: array<f32>;

@compute @workgroup_size(256)
fn embedding_sum(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let o = lin(gid, nwg);
    if (o >= ps.r * ps.d) { return; }
    let r = o / ps.d;
    let c = o % ps.d;
    var acc = sb[ps.off_b + o];
    for (var g = 0u; g < G; g = g + 1u) {
        let row = index_of(si[ps.off_i + r * G + g], ps.v);
        let val = st[ps.off_t + (g * ps.v + u32(max(row, 0))) * ps.d + c];
        acc = acc + select(bitcast<f32>(0x7fc00000u), val, row >= 0);
    }
    so[ps.off_o + o] = acc;
}

// `embedding_sum` with 4 consecutive outputs per invocation (D % 4 == 0, offsets multiples
// of 4): one index load per group for 4 outputs, and vec4 table rows.
@group(0) @binding(1) var<storage, read> st4: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> sb4: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read_write> so4: array<vec4<f32>>;

@compute @workgroup_size(256)
fn embedding_sum4(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let o = lin(gid, nwg);
    let d4 = ps.d / 4u;
    if (o >= ps.r * d4) { return; }
    let r = o / d4;
    let c = o % d4;
    var acc = sb4[ps.off_b / 4u + o];
    for (var g = 0u; g < G; g = g + 1u) {
        let row = index_of(si[ps.off_i + r * G + g], ps.v);
        let val = st4[ps.off_t / 4u + (g * ps.v + u32(max(row, 0))) * d4 + c];
        acc = acc + select(vec4<f32>(bitcast<f32>(0x7fc00000u)), val, row >= 0);
    }
    so4[ps.off_o / 4u + o] = acc;
}
