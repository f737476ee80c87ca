// Elementwise kernels: unary ops and their backward, broadcasting binary ops and the
// full-shape gradient of each operand, select (where), in-place accumulate, and fill.
// Every tensor is a contiguous run at an element offset (`off_*`) in its buffer.
// One invocation per output element; the linear index spans x and y of the grid so that
// more than 65535 workgroups fit.
// Out-of-place kernels clamp the index instead of returning past the end: the invocations
// past n recompute element n − 1 and store the same value there. On llvmpipe a load or
// store under any branch is a per-lane loop with a branch per lane, a branch-free one a
// gather; the clamp made a 16 384-element unary 1.9× faster (issue 33). In-place kernels
// (`accumulate`) keep the early return: a second read-modify-write would add twice.

// Unary ops (OP): 0 exp, 1 log, 2 tanh, 3 sigmoid, 4 relu, 5 silu, 6 square, 7 sqrt, 8 abs,
// 9 sign, 10 affine a·x+b, 11 clamp(x, a, b), 12 powf x^a (x > 0), 13 recip 1/x,
// 14 softplus ln(1 + eˣ), 15 symlog sign(x)·ln(1 + |x|), 16 symexp sign(x)·(e^|x| − 1).
override OP: u32 = 0u;
// Binary ops (BOP): 0 add, 1 sub, 2 mul, 3 div, 4 maximum, 5 minimum.
override BOP: u32 = 0u;
// Which operand a gradient kernel produces: 0 for a, 1 for b.
override WHICH: u32 = 0u;
// Rank of the broadcasting kernels' index space after the host merged contiguous
// dimensions: a constant, so the index loop unrolls (`rank` in the uniform equals it).
override RANK: u32 = 8u;

struct Unary {
    n: u32,
    off_x: u32,
    off_y: u32,
    off_g: u32,
    a: f32,
    b: f32,
}

struct Bcast {
    n: u32,
    rank: u32,
    off_a: u32,
    off_b: u32,
    off_c: u32,
    off_y: u32,
    off_g: u32,
    _pad: u32,
    shape: array<vec4<u32>, 2>,
    sa: array<vec4<u32>, 2>,
    sb: array<vec4<u32>, 2>,
    sc: array<vec4<u32>, 2>,
}

fn lin(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * 256u;
}

fn sigmoid(x: f32) -> f32 {
    // Split by sign so exp never overflows.
    if (x >= 0.0) {
        return 1.0 / (1.0 + exp(-x));
    }
    let e = exp(x);
    return e / (1.0 + e);
}

fn unary_f(x: f32, a: f32, b: f32) -> f32 {
    switch OP {
        case 0u: { return exp(x); }
        case 1u: { return log(x); }
        case 2u: { return tanh(x); }
        case 3u: { return sigmoid(x); }
        case 4u: { return max(x, 0.0); }
        case 5u: { return x * sigmoid(x); }
        case 6u: { return x * x; }
        case 7u: { return sqrt(x); }
        case 8u: { return abs(x); }
        case 9u: { return sign(x); }
        case 10u: { return a * x + b; }
        case 11u: { return clamp(x, a, b); }
        case 12u: { return pow(x, a); }
        case 13u: { return 1.0 / x; }
        // Stable for large |x|: max(x, 0) + ln(1 + e^−|x|).
        case 14u: { return max(x, 0.0) + log(1.0 + exp(-abs(x))); }
        case 15u: { return sign(x) * log(1.0 + abs(x)); }
        default: { return sign(x) * (exp(abs(x)) - 1.0); }
    }
}

// d y / d x given x and y = f(x).
fn unary_df(x: f32, y: f32, a: f32, b: f32) -> f32 {
    switch OP {
        case 0u: { return y; }
        case 1u: { return 1.0 / x; }
        case 2u: { return 1.0 - y * y; }
        case 3u: { return y * (1.0 - y); }
        case 4u: { return select(0.0, 1.0, x > 0.0); }
        case 5u: { let s = sigmoid(x); return s * (1.0 + x * (1.0 - s)); }
        case 6u: { return 2.0 * x; }
        case 7u: { return 0.5 / y; }
        case 8u: { return sign(x); }
        case 9u: { return 0.0; }
        case 10u: { return a; }
        case 11u: { return select(0.0, 1.0, x >= a && x <= b); }
        case 12u: { return a * pow(x, a - 1.0); }
        case 13u: { return -y * y; }
        case 14u: { return sigmoid(x); }
        case 15u: { return 1.0 / (1.0 + abs(x)); }
        default: { return exp(abs(x)); }
    }
}

@group(0) @binding(0) var<uniform> pu: Unary;
@group(0) @binding(1) var<storage, read> ux: array<f32>;
@group(0) @binding(2) var<storage, read_write> uy: array<f32>;

@compute @workgroup_size(256)
fn unary(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = min(lin(gid, nwg), pu.n - 1u);
    uy[pu.off_y + i] = unary_f(ux[pu.off_x + i], pu.a, pu.b);
}

// dx = g · f'(x); binding 1 holds x, binding 2 y, binding 3 g, binding 4 dx.
@group(0) @binding(0) var<uniform> pub_: Unary;
@group(0) @binding(1) var<storage, read> bx: array<f32>;
@group(0) @binding(2) var<storage, read> by: array<f32>;
@group(0) @binding(3) var<storage, read> bg: array<f32>;
@group(0) @binding(4) var<storage, read_write> bdx: array<f32>;

@compute @workgroup_size(256)
fn unary_backward(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = min(lin(gid, nwg), pub_.n - 1u);
    let x = bx[pub_.off_x + i];
    let y = by[pub_.off_y + i];
    bdx[i] = bg[pub_.off_g + i] * unary_df(x, y, pub_.a, pub_.b);
}

//! include bcast_index

fn binary_f(a: f32, b: f32) -> f32 {
    switch BOP {
        case 0u: { return a + b; }
        case 1u: { return a - b; }
        case 2u: { return a * b; }
        case 3u: { return a / b; }
        case 4u: { return max(a, b); }
        default: { return min(a, b); }
    }
}

// d(a op b)/da when WHICH = 0, d/db when WHICH = 1. maximum/minimum send the gradient to a on ties.
fn binary_df(a: f32, b: f32) -> f32 {
    switch BOP {
        case 0u: { return 1.0; }
        case 1u: { return select(1.0, -1.0, WHICH == 1u); }
        case 2u: { return select(b, a, WHICH == 1u); }
        case 3u: { return select(1.0 / b, -a / (b * b), WHICH == 1u); }
        case 4u: { return select(select(0.0, 1.0, a >= b), select(0.0, 1.0, a < b), WHICH == 1u); }
        default: { return select(select(0.0, 1.0, a <= b), select(0.0, 1.0, a > b), WHICH == 1u); }
    }
}

@group(0) @binding(0) var<uniform> pb: Bcast;
@group(0) @binding(1) var<storage, read> ba: array<f32>;
@group(0) @binding(2) var<storage, read> bb: array<f32>;
@group(0) @binding(3) var<storage, read_write> bout: array<f32>;

@compute @workgroup_size(256)
fn binary(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = min(lin(gid, nwg), pb.n - 1u);
    let o = bidx3(i, pb.shape[0], pb.shape[1], pb.sa[0], pb.sa[1], pb.sb[0], pb.sb[1], pb.sc[0], pb.sc[1]);
    let a = ba[pb.off_a + o.x];
    let b = bb[pb.off_b + o.y];
    bout[pb.off_y + i] = binary_f(a, b);
}

// Full-shape gradient g · d(a op b)/d(operand); reducing it to the operand's shape is `sum_to`.
@group(0) @binding(0) var<uniform> pg: Bcast;
@group(0) @binding(1) var<storage, read> ga: array<f32>;
@group(0) @binding(2) var<storage, read> gb: array<f32>;
@group(0) @binding(3) var<storage, read> gg: array<f32>;
@group(0) @binding(4) var<storage, read_write> gout: array<f32>;

@compute @workgroup_size(256)
fn binary_grad(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = min(lin(gid, nwg), pg.n - 1u);
    let o = bidx3(i, pg.shape[0], pg.shape[1], pg.sa[0], pg.sa[1], pg.sb[0], pg.sb[1], pg.sc[0], pg.sc[1]);
    let a = ga[pg.off_a + o.x];
    let b = gb[pg.off_b + o.y];
    gout[i] = gg[pg.off_g + i] * binary_df(a, b);
}

// y = select(b, a, c != 0), all three broadcast to the output shape.
@group(0) @binding(0) var<uniform> ps: Bcast;
@group(0) @binding(1) var<storage, read> sc: array<f32>;
@group(0) @binding(2) var<storage, read> sa: array<f32>;
@group(0) @binding(3) var<storage, read> sb: array<f32>;
@group(0) @binding(4) var<storage, read_write> sout: array<f32>;

@compute @workgroup_size(256)
fn select_op(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = min(lin(gid, nwg), ps.n - 1u);
    let o = bidx3(i, ps.shape[0], ps.shape[1], ps.sa[0], ps.sa[1], ps.sb[0], ps.sb[1], ps.sc[0], ps.sc[1]);
    let c = sc[ps.off_c + o.z];
    let a = sa[ps.off_a + o.x];
    let b = sb[ps.off_b + o.y];
    sout[ps.off_y + i] = select(b, a, c != 0.0);
}

// Full-shape gradient of select: g where the condition picks the operand (WHICH 0: a), else 0.
@group(0) @binding(0) var<uniform> psg: Bcast;
@group(0) @binding(1) var<storage, read> sgc: array<f32>;
@group(0) @binding(2) var<storage, read> sgg: array<f32>;
@group(0) @binding(3) var<storage, read_write> sgout: array<f32>;

@compute @workgroup_size(256)
fn select_grad(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = min(lin(gid, nwg), psg.n - 1u);
    let c = sgc[psg.off_c + bidx3(i, psg.shape[0], psg.shape[1], psg.sa[0], psg.sa[1], psg.sb[0], psg.sb[1], psg.sc[0], psg.sc[1]).z];
    let picked = (c != 0.0) == (WHICH == 0u);
    sgout[i] = select(0.0, sgg[psg.off_g + i], picked);
}

// y[i] (+)= x[i]: gradient accumulation into a parameter's gradient, in place.
@group(0) @binding(0) var<uniform> pa: Unary;
@group(0) @binding(1) var<storage, read> ax: array<f32>;
@group(0) @binding(2) var<storage, read_write> ay: array<f32>;

@compute @workgroup_size(256)
fn accumulate(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = lin(gid, nwg);
    if (i >= pa.n) { return; }
    ay[pa.off_y + i] = ay[pa.off_y + i] + ax[pa.off_x + i];
}

@group(0) @binding(0) var<uniform> pf: Unary;
@group(0) @binding(1) var<storage, read_write> fy: array<f32>;

// y[i] = a.
@compute @workgroup_size(256)
fn fill(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = min(lin(gid, nwg), pf.n - 1u);
    fy[pf.off_y + i] = pf.a;
}
