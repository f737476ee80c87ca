// Reductions. `reduce_axis` views x as (outer, len, inner) and reduces the middle axis, one
// invocation per (outer, inner) output; `max_backward` routes the gradient to the first
// maximum; `sum_to` sums a broadcast gradient back to its operand's shape.

// 0 sum, 1 mean, 2 max.
override OP: u32 = 0u;

struct Axis {
    outer: u32,
    len: u32,
    inner: u32,
    off_x: u32,
    off_y: u32,
    off_g: u32,
}

fn lin(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * 64u;
}

@group(0) @binding(0) var<uniform> pr: Axis;
@group(0) @binding(1) var<storage, read> rx: array<f32>;
@group(0) @binding(2) var<storage, read_write> ry: array<f32>;

@compute @workgroup_size(64)
fn reduce_axis(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let o = lin(gid, nwg);
    if (o >= pr.outer * pr.inner) { return; }
    let base = pr.off_x + (o / pr.inner) * pr.len * pr.inner + o % pr.inner;
    var acc = 0.0;
    if (OP == 2u) {
        acc = rx[base];
        for (var k = 1u; k < pr.len; k = k + 1u) {
            acc = max(acc, rx[base + k * pr.inner]);
        }
    } else {
        for (var k = 0u; k < pr.len; k = k + 1u) {
            acc = acc + rx[base + k * pr.inner];
        }
        if (OP == 1u) { acc = acc / f32(pr.len); }
    }
    ry[pr.off_y + o] = acc;
}

// dx: the gradient of each output goes to the first index holding the maximum, 0 elsewhere.
@group(0) @binding(0) var<uniform> pm: Axis;
@group(0) @binding(1) var<storage, read> mx: array<f32>;
@group(0) @binding(2) var<storage, read> mg: array<f32>;
@group(0) @binding(3) var<storage, read_write> mdx: array<f32>;

@compute @workgroup_size(64)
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

struct SumTo {
    n_out: u32,
    rank: u32,
    n_red: u32,
    off_x: u32,
    off_y: u32,
    full: array<vec4<u32>, 2>,
    sx: array<vec4<u32>, 2>,
    out: array<vec4<u32>, 2>,
}

@group(0) @binding(0) var<uniform> ps: SumTo;
@group(0) @binding(1) var<storage, read> sx: array<f32>;
@group(0) @binding(2) var<storage, read_write> sy: array<f32>;

// One invocation per output element: its coordinates fix the kept dimensions; the loop runs
// over every combination of the summed ones (dimensions where out is 1 and full is not).
@compute @workgroup_size(64)
fn sum_to(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let o = lin(gid, nwg);
    if (o >= ps.n_out) { return; }
    var rem = o;
    var base = 0u;
    for (var d = i32(ps.rank) - 1; d >= 0; d = d - 1) {
        let du = u32(d);
        let n = ps.out[du / 4u][du % 4u];
        base = base + (rem % n) * ps.sx[du / 4u][du % 4u];
        rem = rem / n;
    }
    var acc = 0.0;
    for (var k = 0u; k < ps.n_red; k = k + 1u) {
        var r = k;
        var off = base;
        for (var d = i32(ps.rank) - 1; d >= 0; d = d - 1) {
            let du = u32(d);
            let f = ps.full[du / 4u][du % 4u];
            if (ps.out[du / 4u][du % 4u] == 1u && f != 1u) {
                off = off + (r % f) * ps.sx[du / 4u][du % 4u];
                r = r / f;
            }
        }
        acc = acc + sx[ps.off_x + off];
    }
    sy[ps.off_y + o] = acc;
}
