// Packs a strided matrix (op(A) or op(B) of a matmul, any strides, batched) into the
// zero-padded tiles that `matmul_packed` reads through 64 KiB uniform bindings:
//   dst[((bi · blocks) + br · bs_r + bc · bs_c) · 16384 + i · tc + j]
//     = src[off + bi · s_b + (br · tr + i) · s_r + (bc · tc + j) · s_c]   (0 outside rows × cols)
// for the tile (br, bc) of tr × tc elements. A's tiles go row-block-major (bs_r = K tiles,
// bs_c = 1), B's column-block-major (bs_r = 1, bs_c = K tiles), so that one dispatch of
// `matmul_packed` binds consecutive K tiles. One invocation per 4 consecutive j (tc % 4 == 0).

struct Pack {
    rows: u32,
    cols: u32,
    off: u32,
    s_b: u32,
    s_r: u32,
    s_c: u32,
    tr: u32,
    tc: u32,
    // tiles along columns, tiles in one batch element, block strides
    nbc: u32,
    blocks: u32,
    bs_r: u32,
    bs_c: u32,
}

@group(0) @binding(0) var<uniform> p: Pack;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<vec4<f32>>;

// Loaded at a clamped address and zeroed after: no branch around the load (on llvmpipe a
// load inside a branch is a per-lane loop).
fn at(base: u32, r: u32, cc: u32) -> f32 {
    let v = src[base + min(r, p.rows - 1u) * p.s_r + min(cc, p.cols - 1u) * p.s_c];
    return select(0.0, v, r < p.rows && cc < p.cols);
}

// Grid: x over a tile's tr · tc / 4 quads in groups of 64, y over the tiles of one batch
// element, z over the batch.
@compute @workgroup_size(64)
fn matmul_pack(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) li: vec3<u32>) {
    let t = wg.x * 64u + li.x;
    let tc4 = p.tc / 4u;
    if (t >= p.tr * tc4) { return; }
    let i = t / tc4;
    let j = (t % tc4) * 4u;
    let br = wg.y / p.nbc;
    let bc = wg.y % p.nbc;
    let bi = wg.z;
    let base = p.off + bi * p.s_b;
    let r = br * p.tr + i;
    let cc = bc * p.tc + j;
    let v = vec4<f32>(at(base, r, cc), at(base, r, cc + 1u), at(base, r, cc + 2u), at(base, r, cc + 3u));
    let tile = bi * p.blocks + br * p.bs_r + bc * p.bs_c;
    dst[tile * 4096u + (i * p.tc + j) / 4u] = v;
}

// ---- `conv_pack` (conv family `packed`, engine/ops/conv2d.rs): the same tiles of a
// convolution's patch matrix, read straight from the image, so no patch matrix is written.
// The image `src` is a big grid (frames, HB, WB, GC) in NHWC from `p.off`; the patch matrix
// has a row per small-grid position q = (frame, qi, qj) (HS × WS per frame) and a column per
// window entry pc = (kh, kw, c) (KS × KS × GC), its element the pixel
// (frame, qi·STRIDE − PAD_H + kh, qj·STRIDE − PAD_W + kw, c), 0 outside (conv2d.wgsl's
// im2col). TRANS packs its transpose (rows pc, columns q: a weight gradient's A). `rows` and
// `cols` bound the packed matrix; the strides of `Pack` are unused.
//! include conv_geometry

// The patch matrix's element (q, pc), q and pc in range; loaded at a clamped address and
// zeroed outside the image (no branch around the load).
fn patch_at(q: u32, pc: u32) -> f32 {
    let f = q / (HS * WS);
    let qi = (q / WS) % HS;
    let qj = q % WS;
    let c = pc % GC;
    let kw = (pc / GC) % KS;
    let kh = pc / (GC * KS);
    let y = i32(qi * STRIDE + kh) - i32(PAD_H);
    let x = i32(qj * STRIDE + kw) - i32(PAD_W);
    let yc = u32(clamp(y, 0, i32(HB) - 1));
    let xc = u32(clamp(x, 0, i32(WB) - 1));
    let v = src[p.off + ((f * HB + yc) * WB + xc) * GC + c];
    return select(0.0, v, y >= 0 && y < i32(HB) && x >= 0 && x < i32(WB));
}

fn conv_at(r: u32, cc: u32) -> f32 {
    let rr = min(r, p.rows - 1u);
    let c2 = min(cc, p.cols - 1u);
    var v: f32;
    if (TRANS) { v = patch_at(c2, rr); } else { v = patch_at(rr, c2); }
    return select(0.0, v, r < p.rows && cc < p.cols);
}

// Grid: x over a tile's tr · tc / 4 quads in groups of 64, y over the tiles.
@compute @workgroup_size(64)
fn conv_pack(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) li: vec3<u32>) {
    let t = wg.x * 64u + li.x;
    let tc4 = p.tc / 4u;
    if (t >= p.tr * tc4) { return; }
    let i = t / tc4;
    let j = (t % tc4) * 4u;
    let br = wg.y / p.nbc;
    let bc = wg.y % p.nbc;
    let r = br * p.tr + i;
    let cc = bc * p.tc + j;
    let v = vec4<f32>(conv_at(r, cc), conv_at(r, cc + 1u), conv_at(r, cc + 2u), conv_at(r, cc + 3u));
    let tile = br * p.bs_r + bc * p.bs_c;
    dst[tile * 4096u + (i * p.tc + j) / 4u] = v;
}
