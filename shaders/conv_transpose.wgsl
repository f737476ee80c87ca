// The gather form of a transposed convolution, for narrow channels (engine/ops/conv2d.rs
// `conv_transpose_gather`): what col2im makes of a matmul's patch matrix, without the patch
// matrix. A small grid S (frames, HS, WS, CS) and weights W over the K×K window make the big
// grid B (frames, HB, WB, CB):
//   B[f, y, x, cb] = bias[cb] + Σ_{kh, kw} Σ_cs S[f, (y + PAD_H − kh)/STRIDE, (x + PAD_W − kw)/STRIDE, cs]
//                                             · W[kh, kw, cb, cs]
// over the taps whose divisions are exact and land in the small grid: a transposed
// convolution's forward pass (S its input, W (K, K, CS, CB): `WT`) and a strided
// convolution's input gradient (S the output gradient, W the convolution's (K, K, CB, CS)).
//
// llvmpipe shape (shared/spec/engine-notes.md; the patterns of matmul_shuffle.wgsl): a
// workgroup is one big-grid row of one x-phase (x ≡ phase mod STRIDE), so all its lanes meet
// the same taps; a lane is one pixel and holds its CB sums as up to four vec4s. Per tap and
// 8 small-grid channels, lane l loads the weights of channel l (CB of them) and the 8 lanes
// share them by `subgroupShuffle(·, literal)`, a vector permute; each lane loads its own
// pixel's 8 values. An invalid tap loads a clamped pixel and multiplies it by 0; lanes past
// the row store their clamped pixel's sums again instead of branching around the store.
// Needs subgroups of exactly 8 lanes of consecutive local_invocation_id.x, as matmul_shuffle.

override HB: u32 = 1u;
override WB: u32 = 1u;
override CB: u32 = 1u;
override HS: u32 = 1u;
override WS: u32 = 1u;
override CS: u32 = 1u;
override K: u32 = 1u;
override STRIDE: u32 = 1u;
override PAD_H: u32 = 0u;
override PAD_W: u32 = 0u;
// W is (K, K, CS, CB) (a transposed convolution's weights) instead of (K, K, CB, CS).
override WT: bool = false;
override BIAS: bool = false;
// Lanes per workgroup (a multiple of 8).
override WGX: u32 = 32u;
// Taps per axis a phase meets, and the vec4s of CB (at most 4: CB ≤ 16, the host checks).
override TAPS: u32 = (K + STRIDE - 1u) / STRIDE;
override CB4: u32 = (CB + 3u) / 4u;

struct P {
    // The first big-grid row (frame · HB + y) of this dispatch: a grid's y is < 65 536.
    row0: u32,
    off_s: u32,
    off_w: u32,
    off_bias: u32,
    off_out: u32,
}

@group(0) @binding(0) var<uniform> p: P;
@group(0) @binding(1) var<storage, read> s: array<f32>;
@group(0) @binding(2) var<storage, read> w: array<f32>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> out: array<f32>;

var<private> w0: vec4<f32>;
var<private> w1: vec4<f32>;
var<private> w2: vec4<f32>;
var<private> w3: vec4<f32>;
var<private> acc0: vec4<f32>;
var<private> acc1: vec4<f32>;
var<private> acc2: vec4<f32>;
var<private> acc3: vec4<f32>;
// One tap's sums, added to acc0..3 after the tap: the matmul + col2im path's order (each
// tap's patch entry summed over the channels, then the taps in increasing kh, kw), so both
// paths give the same f32 values.
var<private> tap0: vec4<f32>;
var<private> tap1: vec4<f32>;
var<private> tap2: vec4<f32>;
var<private> tap3: vec4<f32>;

// W[tap, cb, cs] (0 past CB or CS; the address clamped).
fn wv(tap: u32, cb: u32, cs: u32) -> f32 {
    let cbc = min(cb, CB - 1u);
    let csc = min(cs, CS - 1u);
    var i = (tap * CB + cbc) * CS + csc;
    if (WT) {
        i = (tap * CS + csc) * CB + cbc;
    }
    return select(0.0, w[p.off_w + i], cb < CB && cs < CS);
}

fn wq(tap: u32, cb0: u32, cs: u32) -> vec4<f32> {
    return vec4<f32>(wv(tap, cb0, cs), wv(tap, cb0 + 1u, cs), wv(tap, cb0 + 2u, cs), wv(tap, cb0 + 3u, cs));
}

// This lane's weights: small-grid channel cs of the tap, every CB.
fn w_lane(tap: u32, cs: u32) {
    w0 = wq(tap, 0u, cs);
    if (CB4 > 1u) { w1 = wq(tap, 4u, cs); }
    if (CB4 > 2u) { w2 = wq(tap, 8u, cs); }
    if (CB4 > 3u) { w3 = wq(tap, 12u, cs); }
}

// tap += v · (lane `lane`'s weights); `lane` a literal at every call site.
fn mac(v: f32, lane: u32) {
    tap0 = tap0 + v * subgroupShuffle(w0, lane);
    if (CB4 > 1u) { tap1 = tap1 + v * subgroupShuffle(w1, lane); }
    if (CB4 > 2u) { tap2 = tap2 + v * subgroupShuffle(w2, lane); }
    if (CB4 > 3u) { tap3 = tap3 + v * subgroupShuffle(w3, lane); }
}

// This lane's pixel value at channel cs (0 past CS or on an invalid tap).
fn sv(sb: u32, cs: u32, m: f32) -> f32 {
    return select(0.0, s[sb + min(cs, CS - 1u)], cs < CS) * m;
}

fn acc_at(cb: u32) -> f32 {
    let q = cb / 4u;
    var v = acc0;
    if (q == 1u) { v = acc1; }
    if (q == 2u) { v = acc2; }
    if (q == 3u) { v = acc3; }
    return v[cb % 4u];
}

// Grid: x = STRIDE · ⌈⌈WB/STRIDE⌉ / WGX⌉ (phase-minor), y = big-grid rows.
@compute @workgroup_size(WGX)
fn conv_transpose_gather(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) li: vec3<u32>) {
    let l = li.x % 8u;
    let px = wg.x % STRIDE;
    let j = (wg.x / STRIDE) * WGX + li.x;
    let row = p.row0 + wg.y;
    let f = row / HB;
    let y = row % HB;
    // Past the row: the phase's last pixel (its sums stored again).
    let x = min(j * STRIDE + px, ((WB - 1u - px) / STRIDE) * STRIDE + px);
    acc0 = vec4<f32>(0.0);
    acc1 = vec4<f32>(0.0);
    acc2 = vec4<f32>(0.0);
    acc3 = vec4<f32>(0.0);
    let ny = y + PAD_H;
    let nx = x + PAD_W;
    // Taps kh ≡ ny (mod STRIDE), increasing; the pixel row (ny − kh)/STRIDE = ny/STRIDE − a.
    let kh0 = ny % STRIDE;
    let kw0 = (px + PAD_W) % STRIDE;
    for (var a = 0u; a < TAPS; a = a + 1u) {
        let kh = kh0 + a * STRIDE;
        let qi = i32(ny / STRIDE) - i32(a);
        let row_ok = kh < K && qi >= 0 && qi < i32(HS);
        let qic = u32(clamp(qi, 0, i32(HS) - 1));
        for (var b = 0u; b < TAPS; b = b + 1u) {
            let kw = kw0 + b * STRIDE;
            let qj = i32(nx / STRIDE) - i32(b);
            let m = select(0.0, 1.0, row_ok && kw < K && qj >= 0 && qj < i32(WS));
            let qjc = u32(clamp(qj, 0, i32(WS) - 1));
            let sb = p.off_s + ((f * HS + qic) * WS + qjc) * CS;
            let tap = min(kh, K - 1u) * K + min(kw, K - 1u);
            tap0 = vec4<f32>(0.0);
            tap1 = vec4<f32>(0.0);
            tap2 = vec4<f32>(0.0);
            tap3 = vec4<f32>(0.0);
            for (var c0 = 0u; c0 < CS; c0 = c0 + 8u) {
                w_lane(tap, c0 + l);
                mac(sv(sb, c0, m), 0u);
                mac(sv(sb, c0 + 1u, m), 1u);
                mac(sv(sb, c0 + 2u, m), 2u);
                mac(sv(sb, c0 + 3u, m), 3u);
                mac(sv(sb, c0 + 4u, m), 4u);
                mac(sv(sb, c0 + 5u, m), 5u);
                mac(sv(sb, c0 + 6u, m), 6u);
                mac(sv(sb, c0 + 7u, m), 7u);
            }
            // A tap outside the small grid adds +0 (col2im skips it: the same sum).
            acc0 = acc0 + tap0;
            acc1 = acc1 + tap1;
            acc2 = acc2 + tap2;
            acc3 = acc3 + tap3;
        }
    }
    let ob = p.off_out + ((f * HB + y) * WB + x) * CB;
    for (var cb = 0u; cb < CB; cb = cb + 1u) {
        var v = acc_at(cb);
        if (BIAS) {
            v = v + bias[p.off_bias + cb];
        }
        out[ob + cb] = v;
    }
}

// ---- The block form (`conv_transpose_block`): a lane is BJ neighbouring STRIDE × STRIDE
// blocks of the big grid (rows STRIDE·I + py, columns STRIDE·J + px, J = BJ·j .. BJ·j + BJ − 1),
// whose pixels all read one neighbourhood of NR × (NC + BJ − 1) small-grid pixels: loaded
// once into registers (9 loads a pixel instead of 32 for the `learn` decoder's last layer:
// k 4, stride 2, 8 → 3 channels, BJ 4), then each phase (py, px) in turn sums its taps
// exactly as `conv_transpose_gather` does (each tap over the channels, the taps in
// increasing kh, kw, the bias after), so both give the same f32 values; a tap's weights are
// loaded once for the BJ blocks. A workgroup is one block row of one frame, its lanes along
// J; every lane meets the same taps in the same order, so the weights are shared by shuffles
// as above. Needs HB and WB multiples of STRIDE and NJ of BJ (the host checks; else the row
// form runs).

// The neighbourhood's row offsets from I: (py + PAD_H)/STRIDE − a over py < STRIDE, a < TAPS.
override DMIN_H: i32 = i32(PAD_H / STRIDE) - i32(TAPS) + 1;
override NR: u32 = (STRIDE - 1u + PAD_H) / STRIDE - PAD_H / STRIDE + TAPS;
override DMIN_W: i32 = i32(PAD_W / STRIDE) - i32(TAPS) + 1;
override NC: u32 = (STRIDE - 1u + PAD_W) / STRIDE - PAD_W / STRIDE + TAPS;
// Blocks a lane (1, 2 or 4; BJ · CB4 ≤ 16), blocks along x (WB / STRIDE) and their rows (HB / STRIDE).
override BJ: u32 = 1u;
override NJ: u32 = 1u;
override NI: u32 = 1u;
override NCB: u32 = NC + BJ - 1u;

// The neighbourhood (NR, NCB, CS), each value already multiplied by its validity (0 or 1).
const MAXNB: u32 = 256u;
var<private> nb: array<f32, MAXNB>;
// Per block t: its pixel's sums and one tap's, CB4 vec4s each (index CB4·t + q).
var<private> bacc: array<vec4<f32>, 16>;
var<private> btap: array<vec4<f32>, 16>;

fn nbv(i: u32, m: f32) -> f32 {
    return nb[min(i, MAXNB - 1u)] * m;
}

// Block t's tap += v · (lane `lane`'s weights); `lane` a literal at every call site.
fn bmac(t: u32, v: f32, lane: u32) {
    let i = CB4 * t;
    btap[i] = btap[i] + v * subgroupShuffle(w0, lane);
    if (CB4 > 1u) { btap[i + 1u] = btap[i + 1u] + v * subgroupShuffle(w1, lane); }
    if (CB4 > 2u) { btap[i + 2u] = btap[i + 2u] + v * subgroupShuffle(w2, lane); }
    if (CB4 > 3u) { btap[i + 3u] = btap[i + 3u] + v * subgroupShuffle(w3, lane); }
}

// Channel c0 + i of the neighbourhood pixel at `base` (0 past CS), times the tap's mask.
fn nbc(base: u32, c0: u32, i: u32, mk: f32) -> f32 {
    return select(0.0, nbv(base + c0 + i, mk), c0 + i < CS);
}

@compute @workgroup_size(WGX)
fn conv_transpose_block(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) li: vec3<u32>) {
    let l = li.x % 8u;
    // Past the row: the last BJ blocks (their sums stored again).
    let bj0 = min(wg.x * WGX + li.x, NJ / BJ - 1u) * BJ;
    let brow = p.row0 + wg.y;
    let f = brow / NI;
    let bi = brow % NI;
    for (var dy = 0u; dy < NR; dy = dy + 1u) {
        let qi = i32(bi) + DMIN_H + i32(dy);
        let qic = u32(clamp(qi, 0, i32(HS) - 1));
        for (var dx = 0u; dx < NCB; dx = dx + 1u) {
            let qj = i32(bj0) + DMIN_W + i32(dx);
            let qjc = u32(clamp(qj, 0, i32(WS) - 1));
            let m = select(0.0, 1.0, qi >= 0 && qi < i32(HS) && qj >= 0 && qj < i32(WS));
            let sb = p.off_s + ((f * HS + qic) * WS + qjc) * CS;
            for (var c = 0u; c < CS; c = c + 1u) {
                nb[(dy * NCB + dx) * CS + c] = s[sb + c] * m;
            }
        }
    }
    for (var py = 0u; py < STRIDE; py = py + 1u) {
        let kh0 = (py + PAD_H) % STRIDE;
        // Row offset in the neighbourhood of tap a: (py + PAD_H)/STRIDE − a − DMIN_H.
        let r0 = i32((py + PAD_H) / STRIDE) - DMIN_H;
        for (var px = 0u; px < STRIDE; px = px + 1u) {
            let kw0 = (px + PAD_W) % STRIDE;
            let c0x = i32((px + PAD_W) / STRIDE) - DMIN_W;
            for (var i = 0u; i < BJ * CB4; i = i + 1u) { bacc[i] = vec4<f32>(0.0); }
            for (var a = 0u; a < TAPS; a = a + 1u) {
                let kh = kh0 + a * STRIDE;
                let ry = u32(r0 - i32(a));
                for (var b = 0u; b < TAPS; b = b + 1u) {
                    let kw = kw0 + b * STRIDE;
                    let rx = u32(c0x - i32(b));
                    let mk = select(0.0, 1.0, kh < K && kw < K);
                    let tap = min(kh, K - 1u) * K + min(kw, K - 1u);
                    for (var i = 0u; i < BJ * CB4; i = i + 1u) { btap[i] = vec4<f32>(0.0); }
                    for (var c0 = 0u; c0 < CS; c0 = c0 + 8u) {
                        w_lane(tap, c0 + l);
                        for (var t = 0u; t < BJ; t = t + 1u) {
                            // Block t's pixel of this phase: neighbourhood column rx + t.
                            let nbase = (ry * NCB + rx + t) * CS;
                            bmac(t, nbc(nbase, c0, 0u, mk), 0u);
                            bmac(t, nbc(nbase, c0, 1u, mk), 1u);
                            bmac(t, nbc(nbase, c0, 2u, mk), 2u);
                            bmac(t, nbc(nbase, c0, 3u, mk), 3u);
                            bmac(t, nbc(nbase, c0, 4u, mk), 4u);
                            bmac(t, nbc(nbase, c0, 5u, mk), 5u);
                            bmac(t, nbc(nbase, c0, 6u, mk), 6u);
                            bmac(t, nbc(nbase, c0, 7u, mk), 7u);
                        }
                    }
                    for (var i = 0u; i < BJ * CB4; i = i + 1u) { bacc[i] = bacc[i] + btap[i]; }
                }
            }
            let y = bi * STRIDE + py;
            for (var t = 0u; t < BJ; t = t + 1u) {
                let x = (bj0 + t) * STRIDE + px;
                let ob = p.off_out + ((f * HB + y) * WB + x) * CB;
                for (var cb = 0u; cb < CB; cb = cb + 1u) {
                    var v = bacc[CB4 * t + cb / 4u][cb % 4u];
                    if (BIAS) {
                        v = v + bias[p.off_bias + cb];
                    }
                    out[ob + cb] = v;
                }
            }
        }
    }
}
