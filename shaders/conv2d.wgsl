// 2-D convolution in NHWC with weights (K, K, Cin, Cout), as gathers, one invocation per
// output element (spec emerald.md §3). Two gather patterns serve conv2d, conv_transpose2d and
// both of their input gradients:
//   PATTERN 0 ("down"): out[b, i, j, o] = Σ_{kh, kw, c} src[b, i·s − ph + kh, j·s − pw + kw, c] · W(kh, kw, c, o)
//   PATTERN 1 ("up"):   out[b, i, j, o] = Σ_{kh, kw, c} src[b, (i + ph − kh)/s, (j + pw − kw)/s, c] · W(kh, kw, c, o)
//                       over the kh, kw for which the division is exact and in range;
// W(kh, kw, c, o) = w[kh·K·w_kh + kw·w_kw... ] through strides, so the same kernel reads W
// with its channel roles swapped for the input gradients. Out-of-range source pixels are 0.
// `conv2d_weight_grad` sums x·dy over positions in chunks (partial tables, summed by the host).

override PATTERN: u32 = 0u;
// Weight gradient: 0 when `big` (indexed i·s − p + k) carries c (conv: x), 1 when it carries
// o (transposed conv: dy).
override SWAP: u32 = 0u;

struct P {
    b: u32,
    h_in: u32,
    w_in: u32,
    c_red: u32,
    h_out: u32,
    w_out: u32,
    c_out: u32,
    k: u32,
    stride: u32,
    pad_h: u32,
    pad_w: u32,
    off_src: u32,
    off_w: u32,
    off_out: u32,
    w_sk: u32,
    w_sred: u32,
    w_sout: u32,
    has_bias: u32,
    off_bias: u32,
    chunk: u32,
}

fn lin(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * 256u;
}

@group(0) @binding(0) var<uniform> p: P;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read> wt: array<f32>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(256)
fn conv2d_gather(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    _ = bias[0];
    let t = lin(gid, nwg);
    if (t >= p.b * p.h_out * p.w_out * p.c_out) { return; }
    let o = t % p.c_out;
    let j = (t / p.c_out) % p.w_out;
    let i = (t / (p.c_out * p.w_out)) % p.h_out;
    let bi = t / (p.c_out * p.w_out * p.h_out);
    var acc = 0.0;
    if (p.has_bias == 1u) { acc = bias[p.off_bias + o]; }
    for (var kh = 0u; kh < p.k; kh = kh + 1u) {
        var y: i32;
        if (PATTERN == 0u) {
            y = i32(i * p.stride + kh) - i32(p.pad_h);
        } else {
            let num = i32(i + p.pad_h) - i32(kh);
            if (num < 0 || num % i32(p.stride) != 0) { continue; }
            y = num / i32(p.stride);
        }
        if (y < 0 || y >= i32(p.h_in)) { continue; }
        for (var kw = 0u; kw < p.k; kw = kw + 1u) {
            var x: i32;
            if (PATTERN == 0u) {
                x = i32(j * p.stride + kw) - i32(p.pad_w);
            } else {
                let num = i32(j + p.pad_w) - i32(kw);
                if (num < 0 || num % i32(p.stride) != 0) { continue; }
                x = num / i32(p.stride);
            }
            if (x < 0 || x >= i32(p.w_in)) { continue; }
            let sb = p.off_src + ((bi * p.h_in + u32(y)) * p.w_in + u32(x)) * p.c_red;
            let wb = p.off_w + (kh * p.k + kw) * p.w_sk + o * p.w_sout;
            for (var c = 0u; c < p.c_red; c = c + 1u) {
                acc = acc + src[sb + c] * wt[wb + c * p.w_sred];
            }
        }
    }
    out[p.off_out + t] = acc;
}

// dW(kh, kw, ci, co) partial over the chunk of positions q (b, qi, qj) of the small grid:
// Σ_q big[b, qi·s − ph + kh, qj·s − pw + kw, ·] · small[b, qi, qj, ·], channels ci and co
// taken from x and dy as SWAP says. out (chunks, K, K, Cin, Cout). Here h_in/w_in is the big
// grid, h_out/w_out the small one, c_red = Cin and c_out = Cout.
struct G {
    b: u32,
    h_big: u32,
    w_big: u32,
    c_in: u32,
    h_small: u32,
    w_small: u32,
    c_out: u32,
    k: u32,
    stride: u32,
    pad_h: u32,
    pad_w: u32,
    off_big: u32,
    off_small: u32,
    chunk: u32,
}

@group(0) @binding(0) var<uniform> q: G;
@group(0) @binding(1) var<storage, read> big: array<f32>;
@group(0) @binding(2) var<storage, read> small: array<f32>;
@group(0) @binding(3) var<storage, read_write> dw: array<f32>;

@compute @workgroup_size(256)
fn conv2d_weight_grad(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let t = lin(gid, nwg);
    let per = q.k * q.k * q.c_in * q.c_out;
    let positions = q.b * q.h_small * q.w_small;
    let chunks = (positions + q.chunk - 1u) / q.chunk;
    if (t >= chunks * per) { return; }
    let co = t % q.c_out;
    let ci = (t / q.c_out) % q.c_in;
    let kw = (t / (q.c_out * q.c_in)) % q.k;
    let kh = (t / (q.c_out * q.c_in * q.k)) % q.k;
    let ch = t / per;
    // Channels: the big grid carries ci (SWAP 0) or co (SWAP 1); the small grid the other.
    let c_big = select(ci, co, SWAP == 1u);
    let c_small = select(co, ci, SWAP == 1u);
    let n_big = select(q.c_in, q.c_out, SWAP == 1u);
    let n_small = select(q.c_out, q.c_in, SWAP == 1u);
    var acc = 0.0;
    for (var pos = ch * q.chunk; pos < min(positions, ch * q.chunk + q.chunk); pos = pos + 1u) {
        let qj = pos % q.w_small;
        let qi = (pos / q.w_small) % q.h_small;
        let bi = pos / (q.w_small * q.h_small);
        let y = i32(qi * q.stride + kh) - i32(q.pad_h);
        let x = i32(qj * q.stride + kw) - i32(q.pad_w);
        if (y < 0 || y >= i32(q.h_big) || x < 0 || x >= i32(q.w_big)) { continue; }
        let vb = big[q.off_big + ((bi * q.h_big + u32(y)) * q.w_big + u32(x)) * n_big + c_big];
        let vs = small[q.off_small + pos * n_small + c_small];
        acc = acc + vb * vs;
    }
    dw[t] = acc;
}
