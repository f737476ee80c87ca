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
