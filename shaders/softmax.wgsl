// Softmax and log-softmax along the last axis, one invocation per row (rows are short in
// this model: 17 actions, 32 classes, 255 bins, attention over ≤ 80 keys).

// false: softmax, true: log-softmax.
override LOG: bool = false;

struct Rows {
    rows: u32,
    cols: u32,
    off_x: u32,
    off_y: u32,
    off_g: u32,
}

fn lin(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * 256u;
}

@group(0) @binding(0) var<uniform> p: Rows;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> y: array<f32>;

@compute @workgroup_size(256)
fn softmax_forward(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let r = lin(gid, nwg);
    if (r >= p.rows) { return; }
    let xb = p.off_x + r * p.cols;
    let yb = p.off_y + r * p.cols;
    var m = x[xb];
    for (var c = 1u; c < p.cols; c = c + 1u) { m = max(m, x[xb + c]); }
    var s = 0.0;
    for (var c = 0u; c < p.cols; c = c + 1u) { s = s + exp(x[xb + c] - m); }
    if (LOG) {
        let lse = m + log(s);
        for (var c = 0u; c < p.cols; c = c + 1u) { y[yb + c] = x[xb + c] - lse; }
    } else {
        let inv = 1.0 / s;
        for (var c = 0u; c < p.cols; c = c + 1u) { y[yb + c] = exp(x[xb + c] - m) * inv; }
    }
}

// softmax:     dx = y · (g − Σ g·y)
// log-softmax: dx = g − exp(y) · Σ g
@group(0) @binding(0) var<uniform> pb: Rows;
@group(0) @binding(1) var<storage, read> by: array<f32>;
@group(0) @binding(2) var<storage, read> bg: array<f32>;
@group(0) @binding(3) var<storage, read_write> bdx: array<f32>;

@compute @workgroup_size(256)
fn softmax_backward(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let r = lin(gid, nwg);
    if (r >= pb.rows) { return; }
    let yb = pb.off_y + r * pb.cols;
    let gb = pb.off_g + r * pb.cols;
    let ob = r * pb.cols;
    var s = 0.0;
    if (LOG) {
        for (var c = 0u; c < pb.cols; c = c + 1u) { s = s + bg[gb + c]; }
        for (var c = 0u; c < pb.cols; c = c + 1u) { bdx[ob + c] = bg[gb + c] - exp(by[yb + c]) * s; }
    } else {
        for (var c = 0u; c < pb.cols; c = c + 1u) { s = s + bg[gb + c] * by[yb + c]; }
        for (var c = 0u; c < pb.cols; c = c + 1u) { bdx[ob + c] = by[yb + c] * (bg[gb + c] - s); }
    }
}
