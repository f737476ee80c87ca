// 2-D convolution in NHWC with weights (K, K, Cin, Cout) as im2col + GEMM (spec emerald.md
// §3): the two kernels here move pixels between an image and its patch matrix, and the fast
// matmul does the arithmetic. Geometry: a "big" grid (h_b, w_b) and the "small" grid
// (h_s, w_s) that a K×K, stride-s convolution with padding (top pad_h, left pad_w) makes of it.
//   im2col: col[q, kh, kw, c] = big[b, qi·s − pad_h + kh, qj·s − pad_w + kw, c]  (0 outside),
//           q = (b, qi, qj) over the small grid;
//   col2im: big[b, y, x, c] = Σ_{kh, kw} col[(b, (y + pad_h − kh)/s, (x + pad_w − kw)/s), kh, kw, c]
//           over the kh, kw whose divisions are exact and in range: the adjoint of im2col.
// conv2d is im2col then GEMM; its input gradient is GEMM then col2im. The transposed
// convolution is the same pair the other way round.

struct P {
    b: u32,
    h_b: u32,
    w_b: u32,
    c: u32,
    h_s: u32,
    w_s: u32,
    k: u32,
    stride: u32,
    pad_h: u32,
    pad_w: u32,
    off_src: u32,
    off_out: u32,
}

fn lin(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * 256u;
}

@group(0) @binding(0) var<uniform> p: P;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> out: array<f32>;

// One invocation per patch-matrix element: out (b·h_s·w_s, K, K, C).
@compute @workgroup_size(256)
fn im2col(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let t = lin(gid, nwg);
    if (t >= p.b * p.h_s * p.w_s * p.k * p.k * p.c) { return; }
    let c = t % p.c;
    let kw = (t / p.c) % p.k;
    let kh = (t / (p.c * p.k)) % p.k;
    let q = t / (p.c * p.k * p.k);
    let qj = q % p.w_s;
    let qi = (q / p.w_s) % p.h_s;
    let bi = q / (p.w_s * p.h_s);
    let y = i32(qi * p.stride + kh) - i32(p.pad_h);
    let x = i32(qj * p.stride + kw) - i32(p.pad_w);
    var v = 0.0;
    if (y >= 0 && y < i32(p.h_b) && x >= 0 && x < i32(p.w_b)) {
        v = src[p.off_src + ((bi * p.h_b + u32(y)) * p.w_b + u32(x)) * p.c + c];
    }
    out[p.off_out + t] = v;
}

// One invocation per image element: out (b, h_b, w_b, C), at most K² patch entries each.
@compute @workgroup_size(256)
fn col2im(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let t = lin(gid, nwg);
    if (t >= p.b * p.h_b * p.w_b * p.c) { return; }
    let c = t % p.c;
    let x = (t / p.c) % p.w_b;
    let y = (t / (p.c * p.w_b)) % p.h_b;
    let bi = t / (p.c * p.w_b * p.h_b);
    let s = i32(p.stride);
    var acc = 0.0;
    for (var kh = 0u; kh < p.k; kh = kh + 1u) {
        let ny = i32(y + p.pad_h) - i32(kh);
        if (ny < 0 || ny % s != 0 || ny / s >= i32(p.h_s)) { continue; }
        let qi = u32(ny / s);
        for (var kw = 0u; kw < p.k; kw = kw + 1u) {
            let nx = i32(x + p.pad_w) - i32(kw);
            if (nx < 0 || nx % s != 0 || nx / s >= i32(p.w_s)) { continue; }
            let qj = u32(nx / s);
            let q = (bi * p.h_s + qi) * p.w_s + qj;
            acc = acc + src[p.off_src + ((q * p.k + kh) * p.k + kw) * p.c + c];
        }
    }
    out[p.off_out + t] = acc;
}
