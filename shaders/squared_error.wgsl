// Scaled sum of squared errors, L = scale · Σᵢ (aᵢ − bᵢ)², and its gradient, one pass over
// the two tensors each (engine/ops/squared_error.rs; the world model's reconstruction loss,
// spec emerald.md §5). `squared_error_partial`: invocation o sums the squares of elements
// [o·chunk, (o+1)·chunk) into partial o; the host sums the partials and scales the sum
// (ops::reduce, then an affine). With chunk = 16 384 (engine::ops::LOOP_CHUNK, inside
// llvmpipe's 65 535 loop iterations) those are the f32 additions sub + square + sum made.
// `squared_error_backward`: dL/da = (2·scale·g)·(a − b), dL/db its negative (WHICH = 1):
// bit for bit the chain's 2(a − b)·(scale·g), as 2· is exact.
// Before, the loss was four passes (sub, square, sum, and the sum's backward broadcast)
// plus the square's backward: five full passes over a (B·T, 64, 64, 3) image batch.

struct P {
    n: u32,
    chunk: u32,
    off_a: u32,
    off_b: u32,
    off_out: u32,
    off_g: u32,
    scale: f32,
}

override WHICH: u32 = 0u;

fn lin(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * 256u;
}

@group(0) @binding(0) var<uniform> p: P;
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read> b: array<f32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;
@group(0) @binding(4) var<storage, read> g: array<f32>;

@compute @workgroup_size(256)
fn squared_error_partial(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let o = lin(gid, nwg);
    let k0 = o * p.chunk;
    if (k0 >= p.n) { return; }
    let k1 = min(p.n, k0 + p.chunk);
    var acc = 0.0;
    for (var k = k0; k < k1; k = k + 1u) {
        let d = a[p.off_a + k] - b[p.off_b + k];
        acc = acc + d * d;
    }
    out[p.off_out + o] = acc;
}

@compute @workgroup_size(256)
fn squared_error_backward(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = lin(gid, nwg);
    if (i >= p.n) { return; }
    var s = 2.0 * p.scale * g[p.off_g];
    if (WHICH == 1u) { s = -s; }
    out[p.off_out + i] = s * (a[p.off_a + i] - b[p.off_b + i]);
}
