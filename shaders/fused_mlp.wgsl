// A narrow MLP over concatenated inputs, fused (issue 43): off the tape, for the CPU presets'
// heads (`model::heads::Head`: latent projection, concat h, Linear → LN → SiLU, output
// layer) and the world model's step input (`ActionMixer` over the latent projection and the
// action), the chain
//   per part: a latent projection  u_p = SiLU(LN(z_p·Wc + bc)) per position p (the 1×1
//             convolution), e = flat(u)·Wl + bl — or the part's row as it is
//   x = concat(parts)
//   per layer: x = act(LN(x·W (+ b)))   (LN and SiLU each optional)
// — in one dispatch instead of 3 per projection, one for the concat and 1–2 per layer.
// Each step does the f32 arithmetic of the kernel it replaces in the same order (the shuffle
// matmul's sums over k from 0 with a multiply and an add, its bias added after; the layer
// norm's two sequential passes and inverseSqrt; its SiLU), so where those kernels run
// (llvmpipe under the CPU rule: every product of the chain on `shuffle`) the output is the
// chain's bit for bit (kernels-tests/fused_mlp.rs checks it).
//
// Layout: an invocation is one row (sample), a workgroup one SIMD group: lane x of
// workgroup w is row 8w + x, rows past N clamped to N − 1 (they redo and store the last row's values
// again: no branch around a store). Every lane needs the same weights: lane l loads element
// j0 + l of a weight row and the group shares it by literal-index `subgroupShuffle` (a vector
// permute on llvmpipe), one storage load per 8 weights. Every loop's trip count is uniform,
// the inner ones run in unrolled steps of 8, so an invocation's loops stay far under
// llvmpipe's 65535-iteration limit (the host checks its estimate). Needs subgroups of
// exactly 8 lanes (llvmpipe's); the host runs it only where the `shuffle` matmul runs.

// Row capacity per lane: widths ≤ 256, plus a step of 8 past the end for the unrolled
// stores of a width that is not a multiple of 8.
const MX: u32 = 264u;

struct Fm {
    n: u32,
    parts: u32,
    layers: u32,
    off_out: u32,
    // Every layer norm's epsilon (the host checks they agree).
    eps: f32,
    pad0: u32,
    pad1: u32,
    pad2: u32,
    // The program, parts then layers, cursor by cursor:
    //   a row as it is:       (0, data offset, width E, 0)
    //   a latent projection:  (1, data offset, positions P, channels C),
    //                         (projected channels Q, width E, conv w, conv b),
    //                         (norm γ, norm β, linear w, linear b)
    //   a layer:              (K, N, w, b), (γ, β, flags: 1 bias, 2 LN, 4 SiLU, 0)
    prog: array<vec4<u32>, 14>,
}

@group(0) @binding(0) var<uniform> p: Fm;
// The parameters (one buffer: the model's parameter group).
@group(0) @binding(1) var<storage, read> w: array<f32>;
// Each part's data: (N, P, C) for a projection, (N, E) for a row.
@group(0) @binding(2) var<storage, read> d0: array<f32>;
@group(0) @binding(3) var<storage, read> d1: array<f32>;
@group(0) @binding(4) var<storage, read> d2: array<f32>;
@group(0) @binding(5) var<storage, read> d3: array<f32>;
// (N, O): the last layer's output.
@group(0) @binding(6) var<storage, read_write> out: array<f32>;

var<private> xa: array<f32, MX>;
var<private> ya: array<f32, MX>;
var<private> fa: array<f32, MX>;

fn data(part: u32, i: u32) -> f32 {
    switch part {
        case 0u: { return d0[i]; }
        case 1u: { return d1[i]; }
        case 2u: { return d2[i]; }
        default: { return d3[i]; }
    }
}

//! include layer_norm_silu

// acc[c] += xk · (lane c's v), c = 0..7, every index a literal (registers, and a vector
// permute per shuffle): the shuffle matmul's `acc + a·b`.
fn mac8(acc: ptr<function, array<f32, 8>>, xk: f32, v: f32) {
    (*acc)[0] = (*acc)[0] + xk * subgroupShuffle(v, 0u);
    (*acc)[1] = (*acc)[1] + xk * subgroupShuffle(v, 1u);
    (*acc)[2] = (*acc)[2] + xk * subgroupShuffle(v, 2u);
    (*acc)[3] = (*acc)[3] + xk * subgroupShuffle(v, 3u);
    (*acc)[4] = (*acc)[4] + xk * subgroupShuffle(v, 4u);
    (*acc)[5] = (*acc)[5] + xk * subgroupShuffle(v, 5u);
    (*acc)[6] = (*acc)[6] + xk * subgroupShuffle(v, 6u);
    (*acc)[7] = (*acc)[7] + xk * subgroupShuffle(v, 7u);
}

// (*dst)[j + c] = acc[c] (+ lane c's v: the store's bias add).
fn store8(dst: ptr<private, array<f32, MX>>, j: u32, acc: ptr<function, array<f32, 8>>, v: f32, bias: bool) {
    var b = array<f32, 8>();
    if (bias) {
        b[0] = subgroupShuffle(v, 0u);
        b[1] = subgroupShuffle(v, 1u);
        b[2] = subgroupShuffle(v, 2u);
        b[3] = subgroupShuffle(v, 3u);
        b[4] = subgroupShuffle(v, 4u);
        b[5] = subgroupShuffle(v, 5u);
        b[6] = subgroupShuffle(v, 6u);
        b[7] = subgroupShuffle(v, 7u);
    }
    for (var c = 0u; c < 8u; c = c + 1u) {
        (*dst)[j + c] = select((*acc)[c], (*acc)[c] + b[c], bias);
    }
}

// Weight element j0 + lane of a row of `nn` at `off` (clamped: a lane past the row loads
// the last element, whose products land past the row and are never read).
fn wrow(off: u32, j0: u32, nn: u32, lane: u32) -> f32 {
    return w[off + min(j0 + lane, nn - 1u)];
}

// (*dst)[o + j] = Σ_{k<kk} (*src)[s + k]·w[wo + k·nn + j] (+ w[bo + j]), j < nn: summed from
// 0 in k order, the bias after. Columns in steps of 8 outside, k inside, so the 8 sums stay
// in registers. (Steps of 16, reading the row once per two steps, measured no faster: the
// weight loads, one per-lane loop per 8 weights, are the cost.)
fn linear(src: ptr<private, array<f32, MX>>, s: u32, kk: u32, dst: ptr<private, array<f32, MX>>, o: u32, nn: u32, wo: u32, bo: u32, bias: bool, lane: u32) {
    for (var j0 = 0u; j0 < nn; j0 = j0 + 8u) {
        var acc = array<f32, 8>();
        for (var k = 0u; k < kk; k = k + 1u) {
            mac8(&acc, (*src)[s + k], wrow(wo + k * nn, j0, nn, lane));
        }
        store8(dst, o + j0, &acc, wrow(bo, j0, nn, lane), bias);
    }
}

// The 1×1 convolution of one position: (*dst)[o + j] = Σ_{k<nc} data(part, zb + k)·w[wo +
// k·nn + j] + w[bo + j], as `linear` with its row read from the part's buffer.
fn conv(part: u32, zb: u32, nc: u32, dst: ptr<private, array<f32, MX>>, o: u32, nn: u32, wo: u32, bo: u32, lane: u32) {
    for (var j0 = 0u; j0 < nn; j0 = j0 + 8u) {
        var acc = array<f32, 8>();
        for (var k = 0u; k < nc; k = k + 1u) {
            mac8(&acc, data(part, zb + k), wrow(wo + k * nn, j0, nn, lane));
        }
        store8(dst, o + j0, &acc, wrow(bo, j0, nn, lane), true);
    }
}

// One normalised value: layer_norm.wgsl's (x − μ)·rstd·γ + β, then its SiLU.
fn ln1(x: f32, mean: f32, rstd: f32, g: f32, b: f32, silu: bool) -> f32 {
    let y = (x - mean) * rstd * g + b;
    return select(y, y * sig(y), silu);
}

// (*dst)[o .. o + nn] = act(LN(·)): layer_norm.wgsl's arithmetic (two sequential passes,
// inverseSqrt of the biased variance + eps, then ln1).
fn norm(dst: ptr<private, array<f32, MX>>, o: u32, nn: u32, go: u32, bo: u32, eps: f32, silu: bool, lane: u32) {
    var s = 0.0;
    for (var c = 0u; c < nn; c = c + 1u) { s = s + (*dst)[o + c]; }
    let mean = s / f32(nn);
    var v = 0.0;
    for (var c = 0u; c < nn; c = c + 1u) { let d = (*dst)[o + c] - mean; v = v + d * d; }
    let rstd = inverseSqrt(v / f32(nn) + eps);
    for (var j0 = 0u; j0 < nn; j0 = j0 + 8u) {
        let g = wrow(go, j0, nn, lane);
        let b = wrow(bo, j0, nn, lane);
        let j = o + j0;
        (*dst)[j] = ln1((*dst)[j], mean, rstd, subgroupShuffle(g, 0u), subgroupShuffle(b, 0u), silu);
        (*dst)[j + 1u] = ln1((*dst)[j + 1u], mean, rstd, subgroupShuffle(g, 1u), subgroupShuffle(b, 1u), silu);
        (*dst)[j + 2u] = ln1((*dst)[j + 2u], mean, rstd, subgroupShuffle(g, 2u), subgroupShuffle(b, 2u), silu);
        (*dst)[j + 3u] = ln1((*dst)[j + 3u], mean, rstd, subgroupShuffle(g, 3u), subgroupShuffle(b, 3u), silu);
        (*dst)[j + 4u] = ln1((*dst)[j + 4u], mean, rstd, subgroupShuffle(g, 4u), subgroupShuffle(b, 4u), silu);
        (*dst)[j + 5u] = ln1((*dst)[j + 5u], mean, rstd, subgroupShuffle(g, 5u), subgroupShuffle(b, 5u), silu);
        (*dst)[j + 6u] = ln1((*dst)[j + 6u], mean, rstd, subgroupShuffle(g, 6u), subgroupShuffle(b, 6u), silu);
        (*dst)[j + 7u] = ln1((*dst)[j + 7u], mean, rstd, subgroupShuffle(g, 7u), subgroupShuffle(b, 7u), silu);
    }
}

@compute @workgroup_size(8)
fn fused_mlp(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) li: vec3<u32>) {
    let lane = li.x;
    let r = min((wg.x + wg.y * 65535u) * 8u + lane, p.n - 1u);
    // The concatenated input, part by part, into xa.
    var at = 0u;
    var pc = 0u;
    for (var i = 0u; i < p.parts; i = i + 1u) {
        let h0 = p.prog[pc];
        if (h0.x == 1u) {
            let h1 = p.prog[pc + 1u];
            let h2 = p.prog[pc + 2u];
            pc = pc + 3u;
            // Positions P of C channels → Q each (the 1×1 convolution, LN, SiLU) into fa.
            let np = h0.z;
            let nc = h0.w;
            let nq = h1.x;
            for (var q = 0u; q < np; q = q + 1u) {
                let zb = h0.y + (r * np + q) * nc;
                let o = q * nq;
                conv(i, zb, nc, &fa, o, nq, h1.z, h1.w, lane);
                norm(&fa, o, nq, h2.x, h2.y, p.eps, true, lane);
            }
            linear(&fa, 0u, np * nq, &xa, at, h1.y, h2.z, h2.w, true, lane);
            at = at + h1.y;
        } else {
            pc = pc + 1u;
            for (var c = 0u; c < h0.z; c = c + 1u) { xa[at + c] = data(i, h0.y + r * h0.z + c); }
            at = at + h0.z;
        }
    }
    // The layers, xa → ya → xa …; `cur` says where the last output is.
    var cur = 0u;
    var o = 0u;
    for (var l = 0u; l < p.layers; l = l + 1u) {
        let a = p.prog[pc];
        let b = p.prog[pc + 1u];
        pc = pc + 2u;
        let bias = (b.z & 1u) != 0u;
        let ln = (b.z & 2u) != 0u;
        let silu = (b.z & 4u) != 0u;
        if (cur == 0u) {
            linear(&xa, 0u, a.x, &ya, 0u, a.y, a.z, a.w, bias, lane);
            if (ln) { norm(&ya, 0u, a.y, b.x, b.y, p.eps, silu, lane); }
        } else {
            linear(&ya, 0u, a.x, &xa, 0u, a.y, a.z, a.w, bias, lane);
            if (ln) { norm(&xa, 0u, a.y, b.x, b.y, p.eps, silu, lane); }
        }
        cur = 1u - cur;
        o = a.y;
    }
    let ob = p.off_out + r * o;
    for (var j = 0u; j < o; j = j + 1u) {
        out[ob + j] = select(xa[j], ya[j], cur == 1u);
    }
}
