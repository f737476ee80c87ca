// Matmul variants for CPU adapters (engine/variants.rs: `shuffle`, `packed`), shaped by how
// llvmpipe compiles a compute shader (engine-notes, "How llvmpipe compiles …"):
// - a storage-buffer load inside a loop is a per-lane runtime loop with branches, even when
//   the 8 lanes of a SIMD group read one address; so each A value is loaded once per 8 k by
//   the 8 lanes together (lane l loads k0 + l) and handed to the others with
//   `subgroupShuffle(x, c)`, c a constant: one vector permute;
// - a uniform-buffer load with a computed offset is a branch-free gather: `packed` reads both
//   operands from 64 KiB uniform tiles that `matmul_pack.wgsl` wrote on the device;
// - constant loops of ≤ 32 trips unroll and their private arrays stay in registers: R rows of
//   accumulators per lane, the 8 k steps written out so every shuffle index is a literal.
// Both need subgroups of exactly 8 lanes made of 8 consecutive local_invocation_id.x
// (llvmpipe's SIMD group); variants.rs never selects them elsewhere. Lanes run along N with
// 4 columns each (a vec4 of accumulators), so a SIMD group covers 32 columns.

const R: u32 = 32u; // rows of C per lane (32 measured ~20 % faster than 16 on llvmpipe)

// ---- `shuffle`: operands read in place (any strides, batch by workgroup z), one dispatch.
//! include matmul_params

fn a_base(z: u32) -> u32 {
    return p.off_a + (z / p.nb1) * p.a_sb + (z % p.nb1) * p.a_sb1;
}

fn b_base(z: u32) -> u32 {
    return p.off_b + (z / p.nb1) * p.b_sb + (z % p.nb1) * p.b_sb1;
}

// SIMD groups per workgroup along M (the host picks 1 for M ≤ 16 … 4).
override WGY: u32 = 4u;

@group(0) @binding(0) var<uniform> p: Mm;
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read> b: array<f32>;
@group(0) @binding(3) var<storage, read_write> c: array<f32>;
// C += bias (N) over every row, in the store: a Linear layer's bias add without a dispatch
// and a pass over C of its own (`ops::linear`). Without BIAS the host binds A here.
override BIAS: bool = false;
@group(0) @binding(4) var<storage, read> bias: array<f32>;
// Then max(·, 0): a Linear layer followed by a ReLU (`ops::linear_relu`).
override RELU: bool = false;

// B's rows read as vec4s by `matmul_shuffle_b4` (B contiguous along N, N % 4 == 0, offsets
// and strides multiples of 4: the host checks). Same buffer as `b`, other entry point.
@group(0) @binding(2) var<storage, read> b4: array<vec4<f32>>;

var<private> av: array<f32, R>;
var<private> acc: array<vec4<f32>, R>;

// acc[i] += (lane `lane`'s A value of row i) · bv. `lane` is a literal at every call site:
// after inlining each shuffle is a permute.
fn mac(bv: vec4<f32>, lane: u32) {
    for (var i = 0u; i < R; i = i + 1u) {
        acc[i] = acc[i] + subgroupShuffle(av[i], lane) * bv;
    }
}

// Row kk of B (clamped), this lane's 4 columns at element offsets `cb`.
fn b_row(kk: u32, cb: vec4<u32>) -> vec4<f32> {
    let ib = min(kk, p.k - 1u) * p.b_sk + cb;
    return vec4<f32>(b[ib.x], b[ib.y], b[ib.z], b[ib.w]);
}

fn b4_row(kk: u32, cb: u32) -> vec4<f32> {
    return b4[(min(kk, p.k - 1u) * p.b_sk + cb) / 4u];
}

// The 8 k steps from k0 over B's rows (scalar loads / vec4 rows), each lane's A value of
// step c shared from lane c: written out so that every shuffle index is a literal.
fn mac8(k0: u32, cb: vec4<u32>) {
    mac(b_row(k0, cb), 0u);
    mac(b_row(k0 + 1u, cb), 1u);
    mac(b_row(k0 + 2u, cb), 2u);
    mac(b_row(k0 + 3u, cb), 3u);
    mac(b_row(k0 + 4u, cb), 4u);
    mac(b_row(k0 + 5u, cb), 5u);
    mac(b_row(k0 + 6u, cb), 6u);
    mac(b_row(k0 + 7u, cb), 7u);
}

fn mac8_b4(k0: u32, cb: u32) {
    mac(b4_row(k0, cb), 0u);
    mac(b4_row(k0 + 1u, cb), 1u);
    mac(b4_row(k0 + 2u, cb), 2u);
    mac(b4_row(k0 + 3u, cb), 3u);
    mac(b4_row(k0 + 4u, cb), 4u);
    mac(b4_row(k0 + 5u, cb), 5u);
    mac(b4_row(k0 + 6u, cb), 6u);
    mac(b4_row(k0 + 7u, cb), 7u);
}

// Rows of A this lane's SIMD group computes, from `row0`: clamped offsets; zeroes acc.
fn a_rows(row0: u32, ab: u32) -> array<u32, R> {
    var ra: array<u32, R>;
    for (var i = 0u; i < R; i = i + 1u) {
        ra[i] = ab + min(row0 + i, p.m - 1u) * p.a_sm;
        acc[i] = vec4<f32>(0.0);
    }
    return ra;
}

// Lane l holds A[row][k0 + l]; past K it holds 0, so the clamped B rows add nothing.
fn a_group(ra: array<u32, R>, k0: u32, l: u32) {
    let ka = k0 + l;
    let ia = min(ka, p.k - 1u) * p.a_sk;
    for (var i = 0u; i < R; i = i + 1u) {
        av[i] = select(0.0, a[ra[i] + ia], ka < p.k);
    }
}

// The C column of each of a lane's 4 accumulators, clamped as their B loads were: past N
// a lane holds a copy of the last columns' sums (and past M of the last row's: `a_rows`),
// so it stores those same values there again instead of branching around its stores —
// a store under a branch is a per-lane loop with a branch per lane on llvmpipe, and the
// stores were most of a small-K product's time (issue 33).
fn cols_scalar(col0: u32) -> vec4<u32> {
    return min(vec4<u32>(col0) + vec4<u32>(0u, 1u, 2u, 3u), vec4<u32>(p.n - 1u));
}

// B read as quads: a lane past N read the last quad.
fn cols_quad(col0: u32) -> vec4<u32> {
    return vec4<u32>(min(col0, p.n - 4u)) + vec4<u32>(0u, 1u, 2u, 3u);
}

fn store(row0: u32, cols: vec4<u32>, z: u32) {
    let cbase = p.off_c + (z / p.nb1) * p.c_sb0 + (z % p.nb1) * p.c_sb1;
    var bv = vec4<f32>(0.0);
    if (BIAS) {
        let cc = cols + vec4<u32>(p.off_bias + (z / p.nb1) * p.bias_sb);
        bv = vec4<f32>(bias[cc.x], bias[cc.y], bias[cc.z], bias[cc.w]);
    }
    for (var i = 0u; i < R; i = i + 1u) {
        var v = acc[i] + bv;
        if (RELU) { v = max(v, vec4<f32>(0.0)); }
        let rb = cbase + min(row0 + i, p.m - 1u) * p.c_sm;
        c[rb + cols.x] = v.x;
        c[rb + cols.y] = v.y;
        c[rb + cols.z] = v.z;
        c[rb + cols.w] = v.w;
    }
}

@compute @workgroup_size(8, WGY)
fn matmul_shuffle(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) li: vec3<u32>) {
    let l = li.x;
    let row0 = (wg.y * WGY + li.y) * R;
    let col0 = wg.x * 32u + l * 4u;
    let ra = a_rows(row0, a_base(wg.z));
    // Out-of-range columns are clamped for loads (and skipped by `store`).
    let bb = b_base(wg.z);
    let cb = vec4<u32>(bb) + min(vec4<u32>(col0) + vec4<u32>(0u, 1u, 2u, 3u), vec4<u32>(p.n - 1u)) * p.b_sn;
    for (var k0 = 0u; k0 < p.k; k0 = k0 + 8u) {
        a_group(ra, k0, l);
        mac8(k0, cb);
    }
    store(row0, cols_scalar(col0), wg.z);
}

@compute @workgroup_size(8, WGY)
fn matmul_shuffle_b4(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) li: vec3<u32>) {
    let l = li.x;
    let row0 = (wg.y * WGY + li.y) * R;
    let col0 = wg.x * 32u + l * 4u;
    let ra = a_rows(row0, a_base(wg.z));
    let cb = b_base(wg.z) + min(col0, p.n - 4u);
    for (var k0 = 0u; k0 < p.k; k0 = k0 + 8u) {
        a_group(ra, k0, l);
        mac8_b4(k0, cb);
    }
    store(row0, cols_quad(col0), wg.z);
}

// B transposed ((N, K) rows contiguous along K, K % 4 == 0, offsets and strides multiples
// of 4): each lane reads its own 4 columns' next 8 k as 2 vec4s per column, the same 8 vec4
// loads per 8 k as `matmul_shuffle_b4`, and assembles each step's vec4 from registers.
fn bt_cols(kk: u32, cb: vec4<u32>) -> array<vec4<f32>, 8> {
    // Columns j = 0..3, halves 0 (k0..k0+3) and 1 (k0+4..k0+7); past K the rows are clamped
    // (A holds 0 there).
    let k0 = min(kk, p.k - 4u);
    let k1 = min(kk + 4u, p.k - 4u);
    return array<vec4<f32>, 8>(
        b4[(cb.x + k0) / 4u], b4[(cb.x + k1) / 4u],
        b4[(cb.y + k0) / 4u], b4[(cb.y + k1) / 4u],
        b4[(cb.z + k0) / 4u], b4[(cb.z + k1) / 4u],
        b4[(cb.w + k0) / 4u], b4[(cb.w + k1) / 4u],
    );
}

@compute @workgroup_size(8, WGY)
fn matmul_shuffle_bt4(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) li: vec3<u32>) {
    let l = li.x;
    let row0 = (wg.y * WGY + li.y) * R;
    let col0 = wg.x * 32u + l * 4u;
    let ra = a_rows(row0, a_base(wg.z));
    let bb = b_base(wg.z);
    let cb = vec4<u32>(bb) + min(vec4<u32>(col0) + vec4<u32>(0u, 1u, 2u, 3u), vec4<u32>(p.n - 1u)) * p.b_sn;
    for (var k0 = 0u; k0 < p.k; k0 = k0 + 8u) {
        a_group(ra, k0, l);
        let t = bt_cols(k0, cb);
        mac(vec4<f32>(t[0].x, t[2].x, t[4].x, t[6].x), 0u);
        mac(vec4<f32>(t[0].y, t[2].y, t[4].y, t[6].y), 1u);
        mac(vec4<f32>(t[0].z, t[2].z, t[4].z, t[6].z), 2u);
        mac(vec4<f32>(t[0].w, t[2].w, t[4].w, t[6].w), 3u);
        mac(vec4<f32>(t[1].x, t[3].x, t[5].x, t[7].x), 4u);
        mac(vec4<f32>(t[1].y, t[3].y, t[5].y, t[7].y), 5u);
        mac(vec4<f32>(t[1].z, t[3].z, t[5].z, t[7].z), 6u);
        mac(vec4<f32>(t[1].w, t[3].w, t[5].w, t[7].w), 7u);
    }
    store(row0, cols_scalar(col0), wg.z);
}

// ---- Narrow products (N ≤ 8: a 3-channel convolution's 8 filters, an 8-wide MaskGIT
// layer): one column per lane, so a SIMD group covers 8 columns instead of 32 and no lane
// computes a clamped copy of another's. Each column's sum is the 4-column kernels' (the same
// k order, the same f32 multiply and add per component), so the results are bit for bit
// theirs; chosen by the host by shape inside the `shuffle` and `implicit` variants.
var<private> acc1: array<f32, R>;

fn mac1(bv: f32, lane: u32) {
    for (var i = 0u; i < R; i = i + 1u) {
        acc1[i] = acc1[i] + subgroupShuffle(av[i], lane) * bv;
    }
}

// B's row kk (clamped) at this lane's column offset `cb`.
fn b1(kk: u32, cb: u32) -> f32 {
    return b[min(kk, p.k - 1u) * p.b_sk + cb];
}

fn mac8_n1(k0: u32, cb: u32) {
    mac1(b1(k0, cb), 0u);
    mac1(b1(k0 + 1u, cb), 1u);
    mac1(b1(k0 + 2u, cb), 2u);
    mac1(b1(k0 + 3u, cb), 3u);
    mac1(b1(k0 + 4u, cb), 4u);
    mac1(b1(k0 + 5u, cb), 5u);
    mac1(b1(k0 + 6u, cb), 6u);
    mac1(b1(k0 + 7u, cb), 7u);
}

// As `store`: a lane past N (or a row past M) stores the last column's (row's) value again.
fn store1(row0: u32, col0: u32, z: u32) {
    let col = min(col0, p.n - 1u);
    let cbase = p.off_c + (z / p.nb1) * p.c_sb0 + (z % p.nb1) * p.c_sb1;
    var bv = 0.0;
    if (BIAS) { bv = bias[p.off_bias + (z / p.nb1) * p.bias_sb + col]; }
    for (var i = 0u; i < R; i = i + 1u) {
        var v = acc1[i] + bv;
        if (RELU) { v = max(v, 0.0); }
        c[cbase + min(row0 + i, p.m - 1u) * p.c_sm + col] = v;
    }
}

@compute @workgroup_size(8, WGY)
fn matmul_shuffle_n1(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) li: vec3<u32>) {
    let l = li.x;
    let row0 = (wg.y * WGY + li.y) * R;
    let col = wg.x * 8u + l;
    let ra = a_rows(row0, a_base(wg.z));
    for (var i = 0u; i < R; i = i + 1u) { acc1[i] = 0.0; }
    let cb = b_base(wg.z) + min(col, p.n - 1u) * p.b_sn;
    for (var k0 = 0u; k0 < p.k; k0 = k0 + 8u) {
        a_group(ra, k0, l);
        mac8_n1(k0, cb);
    }
    store1(row0, col, wg.z);
}

// ---- `packed`: A and B tiles in uniform buffers, written by `matmul_pack.wgsl`.
// A tile: MT rows × KC of op(A), row-major (index r·KC + k); B tile: KC × NT of op(B)
// (index k·NT + n); both zero-padded, one 64 KiB binding each. One dispatch computes one
// MT × NT block of C from NKB = 4 consecutive K tiles (bindings 1–4 A, 5–8 B; `nk` of them
// used), adding into C after the first K group. Workgroup (8, NT/32): y picks a 32-column
// group; workgroup x a group of R rows.
struct Pk {
    m: u32,
    n: u32,
    // K per tile (a multiple of 8), used tiles of the 4 bound, add into C (0: overwrite)
    kc: u32,
    nk: u32,
    accum: u32,
    off_c: u32,
    // first row and column of this block of C
    row0: u32,
    col0: u32,
}

// 32-column groups per workgroup: NT / 32 (1, 2 or 4).
override CG: u32 = 4u;

@group(0) @binding(0) var<uniform> q: Pk;
@group(0) @binding(1) var<uniform> ua0: array<vec4<f32>, 4096>;
@group(0) @binding(2) var<uniform> ua1: array<vec4<f32>, 4096>;
@group(0) @binding(3) var<uniform> ua2: array<vec4<f32>, 4096>;
@group(0) @binding(4) var<uniform> ua3: array<vec4<f32>, 4096>;
@group(0) @binding(5) var<uniform> ub0: array<vec4<f32>, 4096>;
@group(0) @binding(6) var<uniform> ub1: array<vec4<f32>, 4096>;
@group(0) @binding(7) var<uniform> ub2: array<vec4<f32>, 4096>;
@group(0) @binding(8) var<uniform> ub3: array<vec4<f32>, 4096>;
@group(0) @binding(9) var<storage, read_write> cp: array<f32>;

var<private> ar: array<u32, R>;

@compute @workgroup_size(8, CG)
fn matmul_packed(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) li: vec3<u32>) {
    let l = li.x;
    // vec4 column of this lane in a B tile row, and the tile row's length in vec4s
    let c4 = li.y * 8u + l;
    let nt4 = CG * 8u;
    let r0 = wg.x * R;
    for (var i = 0u; i < R; i = i + 1u) {
        ar[i] = (r0 + i) * q.kc + l;
        acc[i] = vec4<f32>(0.0);
    }
    // The four K tiles are four bindings; WGSL cannot index bindings, so four loops.
    let kc0 = q.kc;
    let kc1 = select(0u, q.kc, q.nk > 1u);
    let kc2 = select(0u, q.kc, q.nk > 2u);
    let kc3 = select(0u, q.kc, q.nk > 3u);
    for (var k0 = 0u; k0 < kc0; k0 = k0 + 8u) {
        for (var i = 0u; i < R; i = i + 1u) { let x = ar[i] + k0; av[i] = ua0[x >> 2u][x & 3u]; }
        let ib = k0 * nt4 + c4;
        mac(ub0[ib], 0u); mac(ub0[ib + nt4], 1u); mac(ub0[ib + 2u * nt4], 2u); mac(ub0[ib + 3u * nt4], 3u);
        mac(ub0[ib + 4u * nt4], 4u); mac(ub0[ib + 5u * nt4], 5u); mac(ub0[ib + 6u * nt4], 6u); mac(ub0[ib + 7u * nt4], 7u);
    }
    for (var k0 = 0u; k0 < kc1; k0 = k0 + 8u) {
        for (var i = 0u; i < R; i = i + 1u) { let x = ar[i] + k0; av[i] = ua1[x >> 2u][x & 3u]; }
        let ib = k0 * nt4 + c4;
        mac(ub1[ib], 0u); mac(ub1[ib + nt4], 1u); mac(ub1[ib + 2u * nt4], 2u); mac(ub1[ib + 3u * nt4], 3u);
        mac(ub1[ib + 4u * nt4], 4u); mac(ub1[ib + 5u * nt4], 5u); mac(ub1[ib + 6u * nt4], 6u); mac(ub1[ib + 7u * nt4], 7u);
    }
    for (var k0 = 0u; k0 < kc2; k0 = k0 + 8u) {
        for (var i = 0u; i < R; i = i + 1u) { let x = ar[i] + k0; av[i] = ua2[x >> 2u][x & 3u]; }
        let ib = k0 * nt4 + c4;
        mac(ub2[ib], 0u); mac(ub2[ib + nt4], 1u); mac(ub2[ib + 2u * nt4], 2u); mac(ub2[ib + 3u * nt4], 3u);
        mac(ub2[ib + 4u * nt4], 4u); mac(ub2[ib + 5u * nt4], 5u); mac(ub2[ib + 6u * nt4], 6u); mac(ub2[ib + 7u * nt4], 7u);
    }
    for (var k0 = 0u; k0 < kc3; k0 = k0 + 8u) {
        for (var i = 0u; i < R; i = i + 1u) { let x = ar[i] + k0; av[i] = ua3[x >> 2u][x & 3u]; }
        let ib = k0 * nt4 + c4;
        mac(ub3[ib], 0u); mac(ub3[ib + nt4], 1u); mac(ub3[ib + 2u * nt4], 2u); mac(ub3[ib + 3u * nt4], 3u);
        mac(ub3[ib + 4u * nt4], 4u); mac(ub3[ib + 5u * nt4], 5u); mac(ub3[ib + 6u * nt4], 6u); mac(ub3[ib + 7u * nt4], 7u);
    }
    let col = q.col0 + c4 * 4u;
    for (var i = 0u; i < R; i = i + 1u) {
        let r = q.row0 + r0 + i;
        if (r < q.m) {
            for (var j = 0u; j < 4u; j = j + 1u) {
                if (col + j < q.n) {
                    let ci = q.off_c + r * q.n + col + j;
                    var v = acc[i][j];
                    if (q.accum != 0u) { v = v + cp[ci]; }
                    cp[ci] = v;
                }
            }
        }
    }
}

// ---- `implicit` (conv family, engine/ops/conv2d.rs): a convolution's GEMM with A the patch
// matrix of an image, never written. The image `a` is a big grid (b, HB, WB, GC) in NHWC;
// the patch matrix has a row per small-grid position q = (b, qi, qj) (HS × WS per frame) and
// a column per window entry pc = (kh, kw, c) (KS × KS × GC), its element the pixel
// (b, qi·STRIDE − PAD_H + kh, qj·STRIDE − PAD_W + kw, c), 0 outside (conv2d.wgsl's im2col).
// TRANS: A is the patch matrix transposed (rows pc, K runs over q): a weight gradient. Its
// long K (every pixel of the batch) is split over workgroup z, `p.a_sb` positions each, into
// partial products at C + z·c_sb0 that the host sums. Otherwise z = 0 and a_sb ≥ K.
// Each element is the sum of a row part and a column part, so a lane keeps R row parts and
// decodes its own k once per 8 k: (offset, y, x) with the pixel at offset_q + offset_pc when
// 0 ≤ y_q + kh < HB and 0 ≤ x_q + kw < WB.
//! include conv_geometry

// A patch row's part (q: its top-left pixel, possibly outside) or a column's (pc: kh, kw).
struct Part {
    off: i32,
    y: i32,
    x: i32,
}

fn q_part(q: u32) -> Part {
    let qj = q % WS;
    let qi = (q / WS) % HS;
    let bi = q / (WS * HS);
    let y0 = i32(qi * STRIDE) - i32(PAD_H);
    let x0 = i32(qj * STRIDE) - i32(PAD_W);
    return Part(i32(bi * HB * WB * GC) + (y0 * i32(WB) + x0) * i32(GC), y0, x0);
}

fn pc_part(pc: u32) -> Part {
    let c = pc % GC;
    let kw = (pc / GC) % KS;
    let kh = pc / (GC * KS);
    return Part(i32((kh * WB + kw) * GC + c), i32(kh), i32(kw));
}

// The part of A's row `r` or column `kk` (which is which: TRANS).
fn row_part(r: u32) -> Part {
    if (TRANS) { return pc_part(r); }
    return q_part(r);
}

fn col_part(kk: u32) -> Part {
    if (TRANS) { return q_part(kk); }
    return pc_part(kk);
}

var<private> rp: array<Part, R>;

// Lane l holds A[row][k0 + l], 0 past `kend` (and outside the image). Loaded at a clamped
// address unconditionally: no branch around the load.
fn conv_group(k0: u32, kend: u32, l: u32) {
    let ka = k0 + l;
    let cp0 = col_part(min(ka, p.k - 1u));
    let live = ka < kend;
    for (var i = 0u; i < R; i = i + 1u) {
        let y = rp[i].y + cp0.y;
        let x = rp[i].x + cp0.x;
        let inside = live && u32(y) < HB && u32(x) < WB;
        let ia = u32(select(0, rp[i].off + cp0.off, inside));
        av[i] = select(0.0, a[p.off_a + ia], inside);
    }
}

fn conv_rows(row0: u32) {
    for (var i = 0u; i < R; i = i + 1u) {
        rp[i] = row_part(min(row0 + i, p.m - 1u));
        acc[i] = vec4<f32>(0.0);
    }
}

@compute @workgroup_size(8, WGY)
fn conv_implicit(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) li: vec3<u32>) {
    let l = li.x;
    let row0 = (wg.y * WGY + li.y) * R;
    let col0 = wg.x * 32u + l * 4u;
    conv_rows(row0);
    let cb = vec4<u32>(p.off_b) + min(vec4<u32>(col0) + vec4<u32>(0u, 1u, 2u, 3u), vec4<u32>(p.n - 1u)) * p.b_sn;
    let kbeg = wg.z * p.a_sb;
    let kend = min(kbeg + p.a_sb, p.k);
    for (var k0 = kbeg; k0 < kend; k0 = k0 + 8u) {
        conv_group(k0, kend, l);
        mac8(k0, cb);
    }
    store(row0, cols_scalar(col0), wg.z);
}

// B's rows as vec4s (contiguous along N, N % 4 == 0, its offset and row stride quads).
@compute @workgroup_size(8, WGY)
fn conv_implicit_b4(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) li: vec3<u32>) {
    let l = li.x;
    let row0 = (wg.y * WGY + li.y) * R;
    let col0 = wg.x * 32u + l * 4u;
    conv_rows(row0);
    let cb = p.off_b + min(col0, p.n - 4u);
    let kbeg = wg.z * p.a_sb;
    let kend = min(kbeg + p.a_sb, p.k);
    for (var k0 = kbeg; k0 < kend; k0 = k0 + 8u) {
        conv_group(k0, kend, l);
        mac8_b4(k0, cb);
    }
    store(row0, cols_quad(col0), wg.z);
}

// One column per lane (N ≤ 8), as `matmul_shuffle_n1`.
@compute @workgroup_size(8, WGY)
fn conv_implicit_n1(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) li: vec3<u32>) {
    let l = li.x;
    let row0 = (wg.y * WGY + li.y) * R;
    let col = wg.x * 8u + l;
    conv_rows(row0);
    for (var i = 0u; i < R; i = i + 1u) { acc1[i] = 0.0; }
    let cb = p.off_b + min(col, p.n - 1u) * p.b_sn;
    let kbeg = wg.z * p.a_sb;
    let kend = min(kbeg + p.a_sb, p.k);
    for (var k0 = kbeg; k0 < kend; k0 = k0 + 8u) {
        conv_group(k0, kend, l);
        mac8_n1(k0, cb);
    }
    store1(row0, col, wg.z);
}
