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

// The geometry as override constants (one pipeline per geometry; a model has a handful):
// every index division below is by a constant, which LLVM turns into a multiply and shift.
// With the divisors in the uniform block each was 8 scalar divisions per SIMD group on
// llvmpipe, and im2col + col2im took half of a small world-model update (issue 14).
override HB: u32 = 1u;
override WB: u32 = 1u;
override C: u32 = 1u;
override HS: u32 = 1u;
override WS: u32 = 1u;
override K: u32 = 1u;
override STRIDE: u32 = 1u;
override PAD_H: u32 = 0u;
override PAD_W: u32 = 0u;

// Only b (frames) and the offsets are read from here; the rest mirrors the overrides.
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
    off_bias: u32,
}

// col2im adds bias[c] (a transposed convolution's, binding 3) in its store: one pass over
// the image fewer than an add after it.
override BIAS: bool = false;

fn lin(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * 256u;
}

@group(0) @binding(0) var<uniform> p: P;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> out: array<f32>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;

// One invocation per patch-matrix element: out (b·HS·WS, K, K, C).
@compute @workgroup_size(256)
fn im2col(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let t = lin(gid, nwg);
    if (t >= p.b * HS * WS * K * K * C) { return; }
    let c = t % C;
    let kw = (t / C) % K;
    let kh = (t / (C * K)) % K;
    let q = t / (C * K * K);
    let qj = q % WS;
    let qi = (q / WS) % HS;
    let bi = q / (WS * HS);
    let y = i32(qi * STRIDE + kh) - i32(PAD_H);
    let x = i32(qj * STRIDE + kw) - i32(PAD_W);
    let inside = y >= 0 && y < i32(HB) && x >= 0 && x < i32(WB);
    // Clamped address, loaded unconditionally: no branch around the load.
    let yc = u32(clamp(y, 0, i32(HB) - 1));
    let xc = u32(clamp(x, 0, i32(WB) - 1));
    let v = src[p.off_src + ((bi * HB + yc) * WB + xc) * C + c];
    out[p.off_out + t] = select(0.0, v, inside);
}

// One invocation per image element: out (b, HB, WB, C), at most K² patch entries each.
@compute @workgroup_size(256)
fn col2im(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let t = lin(gid, nwg);
    if (t >= p.b * HB * WB * C) { return; }
    let c = t % C;
    let x = (t / C) % WB;
    let y = (t / (C * WB)) % HB;
    let bi = t / (C * WB * HB);
    var acc = 0.0;
    // Only the taps with kh ≡ y + PAD_H (mod STRIDE) can cover y: ⌈K/STRIDE⌉ of them per
    // axis, in increasing kh (and kw) as a scan of all K would meet them, so the sum is the
    // same f32 value. A constant trip count: NIR unrolls both loops, and a stride-2 4×4
    // kernel visits 4 taps instead of testing 16 (issue 33: col2im 1.9× faster at 64×64).
    let ny = y + PAD_H;
    let nx = x + PAD_W;
    for (var i = 0u; i < (K + STRIDE - 1u) / STRIDE; i = i + 1u) {
        let kh = ny % STRIDE + i * STRIDE;
        if (kh >= K || kh > ny || (ny - kh) / STRIDE >= HS) { continue; }
        let qi = (ny - kh) / STRIDE;
        for (var j = 0u; j < (K + STRIDE - 1u) / STRIDE; j = j + 1u) {
            let kw = nx % STRIDE + j * STRIDE;
            if (kw >= K || kw > nx || (nx - kw) / STRIDE >= WS) { continue; }
            let qj = (nx - kw) / STRIDE;
            let q = (bi * HS + qi) * WS + qj;
            acc = acc + src[p.off_src + ((q * K + kh) * K + kw) * C + c];
        }
    }
    if (BIAS) { acc = acc + bias[p.off_bias + c]; }
    out[p.off_out + t] = acc;
}
