// Reductions. `reduce_axis` views x as (outer, len, inner) and reduces chunks of `chunk`
// elements of the middle axis, one invocation per (outer, chunk, inner) output, so an
// output has shape (outer, ⌈len/chunk⌉, inner); the host repeats it until one chunk is
// left. Mean sums and divides by `div` in the last stage. `max_backward` routes the
// gradient to the first maximum (len ≤ 16384, checked on the host).
// llvmpipe (lavapipe) ends every invocation's loops after 65535 iterations in total (its
// loop limiter counts all loops of the invocation together), so no invocation here loops
// over more than 16384 elements (`engine::ops::LOOP_CHUNK`): longer axes are reduced in stages (see ops/reduce.rs).

// 0 sum, 1 mean, 2 max.
override OP: u32 = 0u;

struct Axis {
    outer: u32,
    len: u32,
    inner: u32,
    off_x: u32,
    off_y: u32,
    off_g: u32,
    chunk: u32,
    div: f32,
}

fn lin(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * 256u;
}

@group(0) @binding(0) var<uniform> pr: Axis;
@group(0) @binding(1) var<storage, read> rx: array<f32>;
@group(0) @binding(2) var<storage, read_write> ry: array<f32>;

@compute @workgroup_size(256)
fn reduce_axis(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let o = lin(gid, nwg);
    let nch = (pr.len + pr.chunk - 1u) / pr.chunk;
    if (o >= pr.outer * nch * pr.inner) { return; }
    let i = o % pr.inner;
    let ch = (o / pr.inner) % nch;
    let ou = o / (pr.inner * nch);
    let k0 = ch * pr.chunk;
    let k1 = min(pr.len, k0 + pr.chunk);
    let base = pr.off_x + ou * pr.len * pr.inner + i;
    var acc = 0.0;
    if (OP == 2u) {
        acc = rx[base + k0 * pr.inner];
        for (var k = k0 + 1u; k < k1; k = k + 1u) {
            acc = max(acc, rx[base + k * pr.inner]);
        }
    } else {
        for (var k = k0; k < k1; k = k + 1u) {
            acc = acc + rx[base + k * pr.inner];
        }
        if (OP == 1u) { acc = acc / pr.div; }
    }
    ry[pr.off_y + o] = acc;
}

// dx: the gradient of each output goes to the first index holding the maximum, 0 elsewhere.
@group(0) @binding(0) var<uniform> pm: Axis;
@group(0) @binding(1) var<storage, read> mx: array<f32>;
@group(0) @binding(2) var<storage, read> mg: array<f32>;
@group(0) @binding(3) var<storage, read_write> mdx: array<f32>;

@compute @workgroup_size(256)
fn max_backward(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let o = lin(gid, nwg);
    if (o >= pm.outer * pm.inner) { return; }
    let rel = (o / pm.inner) * pm.len * pm.inner + o % pm.inner;
    var best = mx[pm.off_x + rel];
    var arg = 0u;
    for (var k = 1u; k < pm.len; k = k + 1u) {
        let v = mx[pm.off_x + rel + k * pm.inner];
        if (v > best) { best = v; arg = k; }
    }
    let g = mg[pm.off_g + o];
    for (var k = 0u; k < pm.len; k = k + 1u) {
        mdx[rel + k * pm.inner] = select(0.0, g, k == arg);
    }
}
