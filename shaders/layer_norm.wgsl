// Layer norm over the last axis: y = (x − μ) · rstd · γ + β, rstd = 1/√(σ² + eps), σ² the
// biased variance (as torch). Forward keeps (μ, rstd) per row for the backward.
// ACT = 1: the SiLU that follows every layer norm of the model's MLPs and convolution
// stacks, fused: z = y · σ(y), one dispatch and one pass over the row instead of two, and
// in the backward dy = dz · σ(y)(1 + y(1 − σ(y))) with y recomputed from x. Both formulas
// are `elementwise.wgsl`'s, so the fused op computes the same f32 values as the pair.

override ACT: u32 = 0u;
// RES: the row normalised is x + r (a post-norm residual block's LN(x + f(x))), added as it
// is read, so the sum is never written; the backward recomputes it the same way. Both
// inputs' gradient is that of the sum.
override RES: bool = false;

//! include layer_norm_silu

// The activation of the normalised value y.
fn act(y: f32) -> f32 {
    if (ACT == 1u) { return y * sig(y); }
    return y;
}

// The upstream gradient g of act(y) times act'(y): the gradient of y.
fn act_back(g: f32, y: f32) -> f32 {
    if (ACT == 1u) { let s = sig(y); return g * (s * (1.0 + y * (1.0 - s))); }
    return g;
}

struct Ln {
    rows: u32,
    cols: u32,
    off_x: u32,
    off_y: u32,
    off_g: u32,
    off_gamma: u32,
    off_beta: u32,
    eps: f32,
    chunk: u32,
    // RES: element offset of the residual r, normalised as x + r.
    off_res: u32,
}

// llvmpipe (lavapipe) ends every invocation's loops after 65535 iterations in total (its
// loop limiter counts all loops of the invocation together), so no invocation here loops
// over more than 16384 elements (`engine::ops::LOOP_CHUNK`): rows are at most 16384 long
// (checked on the host) and the parameter gradient is summed over chunks of rows.


fn lin(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * 256u;
}

@group(0) @binding(0) var<uniform> p: Ln;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> gamma: array<f32>;
@group(0) @binding(3) var<storage, read> beta: array<f32>;
@group(0) @binding(4) var<storage, read_write> y: array<f32>;
// (rows, 2): mean, rstd.
@group(0) @binding(5) var<storage, read_write> stats: array<f32>;
// The residual under RES (the host binds x's buffer again without it).
@group(0) @binding(6) var<storage, read> res: array<f32>;

// Element i of the row input: x, or x + r under RES.
fn x_in(i: u32) -> f32 {
    if (RES) { return x[p.off_x + i] + res[p.off_res + i]; }
    return x[p.off_x + i];
}

@compute @workgroup_size(256)
fn layer_norm_forward(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let r = lin(gid, nwg);
    if (r >= p.rows) { return; }
    let xb = r * p.cols;
    var s = 0.0;
    for (var c = 0u; c < p.cols; c = c + 1u) { s = s + x_in(xb + c); }
    let mean = s / f32(p.cols);
    var v = 0.0;
    for (var c = 0u; c < p.cols; c = c + 1u) { let d = x_in(xb + c) - mean; v = v + d * d; }
    let rstd = inverseSqrt(v / f32(p.cols) + p.eps);
    let yb = p.off_y + r * p.cols;
    for (var c = 0u; c < p.cols; c = c + 1u) {
        y[yb + c] = act((x_in(xb + c) - mean) * rstd * gamma[p.off_gamma + c] + beta[p.off_beta + c]);
    }
    stats[2u * r] = mean;
    stats[2u * r + 1u] = rstd;
}

// dx = rstd · (ĝ − mean(ĝ) − x̂ · mean(ĝ·x̂)), ĝ = g·γ, x̂ = (x − μ)·rstd.
@group(0) @binding(0) var<uniform> pd: Ln;
@group(0) @binding(1) var<storage, read> dx_x: array<f32>;
@group(0) @binding(2) var<storage, read> dx_gamma: array<f32>;
@group(0) @binding(3) var<storage, read> dx_stats: array<f32>;
@group(0) @binding(4) var<storage, read> dx_g: array<f32>;
@group(0) @binding(5) var<storage, read_write> dx_out: array<f32>;
// β, for y = x̂·γ + β under ACT, and the residual under RES (both always bound: x's
// buffer stands in for the residual without RES).
@group(0) @binding(6) var<storage, read> dx_beta: array<f32>;
@group(0) @binding(7) var<storage, read> dx_res: array<f32>;

fn dx_in(i: u32) -> f32 {
    if (RES) { return dx_x[pd.off_x + i] + dx_res[pd.off_res + i]; }
    return dx_x[pd.off_x + i];
}

// The gradient of y at (row r, column c) from the upstream one.
fn dx_dy(r: u32, c: u32, xh: f32) -> f32 {
    let g = dx_g[pd.off_g + r * pd.cols + c];
    if (ACT == 0u) { return g; }
    return act_back(g, xh * dx_gamma[pd.off_gamma + c] + dx_beta[pd.off_beta + c]);
}

@compute @workgroup_size(256)
fn layer_norm_backward_x(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let r = lin(gid, nwg);
    if (r >= pd.rows) { return; }
    let mean = dx_stats[2u * r];
    let rstd = dx_stats[2u * r + 1u];
    let xb = r * pd.cols;
    var s1 = 0.0;
    var s2 = 0.0;
    for (var c = 0u; c < pd.cols; c = c + 1u) {
        let xi = dx_in(xb + c);
        let gh = dx_dy(r, c, (xi - mean) * rstd) * dx_gamma[pd.off_gamma + c];
        s1 = s1 + gh;
        s2 = s2 + gh * (xi - mean) * rstd;
    }
    let m1 = s1 / f32(pd.cols);
    let m2 = s2 / f32(pd.cols);
    for (var c = 0u; c < pd.cols; c = c + 1u) {
        let xh = (dx_in(xb + c) - mean) * rstd;
        let gh = dx_dy(r, c, xh) * dx_gamma[pd.off_gamma + c];
        dx_out[r * pd.cols + c] = rstd * (gh - m1 - xh * m2);
    }
}

// Partial sums over chunks of rows: out (⌈rows/chunk⌉, 2, cols) with dγ_c = Σ g·x̂ and
// dβ_c = Σ g over the chunk's rows. One invocation per (chunk, column).
@group(0) @binding(0) var<uniform> pp: Ln;
@group(0) @binding(1) var<storage, read> dp_x: array<f32>;
@group(0) @binding(2) var<storage, read> dp_stats: array<f32>;
@group(0) @binding(3) var<storage, read> dp_g: array<f32>;
@group(0) @binding(4) var<storage, read_write> dp_out: array<f32>;
// γ and β, for y under ACT, and the residual under RES (always bound, as above).
@group(0) @binding(5) var<storage, read> dp_gamma: array<f32>;
@group(0) @binding(6) var<storage, read> dp_beta: array<f32>;
@group(0) @binding(7) var<storage, read> dp_res: array<f32>;

@compute @workgroup_size(256)
fn layer_norm_backward_params(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let o = lin(gid, nwg);
    let nch = (pp.rows + pp.chunk - 1u) / pp.chunk;
    if (o >= nch * pp.cols) { return; }
    let c = o % pp.cols;
    let ch = o / pp.cols;
    var dg = 0.0;
    var db = 0.0;
    for (var r = ch * pp.chunk; r < min(pp.rows, ch * pp.chunk + pp.chunk); r = r + 1u) {
        var xi = dp_x[pp.off_x + r * pp.cols + c];
        if (RES) { xi = xi + dp_res[pp.off_res + r * pp.cols + c]; }
        let xh = (xi - dp_stats[2u * r]) * dp_stats[2u * r + 1u];
        var g = dp_g[pp.off_g + r * pp.cols + c];
        if (ACT != 0u) {
            g = act_back(g, xh * dp_gamma[pp.off_gamma + c] + dp_beta[pp.off_beta + c]);
        }
        dg = dg + g * xh;
        db = db + g;
    }
    dp_out[ch * 2u * pp.cols + c] = dg;
    dp_out[ch * 2u * pp.cols + pp.cols + c] = db;
}
