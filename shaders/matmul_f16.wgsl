// The `tiled_f16` matmul (engine/ops/matmul.rs, engine/half.rs): `matmul_tiled` with f16
// operands and f32 accumulation, for products no gradient flows through inside a
// `Gpu::half_precision` scope (imagination). Needs SHADER_F16.
//
// `to_f16`: a copy of op(B) as a contiguous f16 (batch, K, N), made once per scope for a
// parameter (half the weight traffic of every product that reads it afterwards).
// `matmul_tiled_f16`: A read as f32 (any strides) and rounded to f16 into workgroup memory,
// B read from such a copy; 64×64 tiles, K tiles of 16 double-buffered (8 KiB of workgroup
// memory, half of `matmul_tiled`'s), 4×4 outputs per invocation. A product of two f16
// values is exact in f32, so C = Σ_k f32(f16(a)) · f32(f16(b)) summed in f32 — what
// `cpu::matmul_f16` computes. Values beyond f16's range are clamped to ±65504 first.
enable f16;

//! include matmul_params

const F16_MAX: f32 = 65504.0;

fn half(x: f32) -> f16 {
    return f16(clamp(x, -F16_MAX, F16_MAX));
}

struct ToF16 {
    k: u32,
    n: u32,
    batch: u32,
    off: u32,
    sb: u32,
    sk: u32,
    sn: u32,
}

@group(0) @binding(0) var<uniform> t: ToF16;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f16>;

// One invocation per element of the copy, row-major (batch, K, N); grid x·y in groups of 256.
@compute @workgroup_size(256)
fn to_f16(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
    let i = gid.x + gid.y * nw.x * 256u;
    let per = t.k * t.n;
    if (i >= per * t.batch) { return; }
    let bi = i / per;
    let kk = (i % per) / t.n;
    let j = i % t.n;
    dst[i] = half(src[t.off + bi * t.sb + kk * t.sk + j * t.sn]);
}

@group(0) @binding(0) var<uniform> p: Mm;
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read> b16: array<f16>;
@group(0) @binding(3) var<storage, read_write> c: array<f32>;

const TM: u32 = 64u;
const TK: u32 = 16u;
var<workgroup> sa: array<f16, 2048>; // [stage][k][row]: 2 × 16 × 64
var<workgroup> sb: array<f16, 2048>; // [stage][k][col]

fn tile_fma(stage: u32, ty: u32, tx: u32, acc: ptr<function, array<vec4<f32>, 4>>) {
    let base = stage * TK * TM;
    for (var kk = 0u; kk < TK; kk = kk + 1u) {
        let o = base + kk * TM;
        let bv = vec4<f32>(vec4<f16>(sb[o + tx * 4u], sb[o + tx * 4u + 1u], sb[o + tx * 4u + 2u], sb[o + tx * 4u + 3u]));
        let av = vec4<f32>(vec4<f16>(sa[o + ty * 4u], sa[o + ty * 4u + 1u], sa[o + ty * 4u + 2u], sa[o + ty * 4u + 3u]));
        (*acc)[0] = (*acc)[0] + av.x * bv;
        (*acc)[1] = (*acc)[1] + av.y * bv;
        (*acc)[2] = (*acc)[2] + av.z * bv;
        (*acc)[3] = (*acc)[3] + av.w * bv;
    }
}

fn load_tiles(stage: u32, tile: u32, lid: u32, row0: u32, col0: u32, ab: u32, bb: u32) {
    let k0 = tile * TK;
    for (var j = 0u; j < 4u; j = j + 1u) {
        let e = lid + 256u * j;
        // A: consecutive invocations along K.
        let r = e / TK;
        let ka = e % TK;
        var va = f16(0.0);
        if (row0 + r < p.m && k0 + ka < p.k) {
            va = half(a[ab + (row0 + r) * p.a_sm + (k0 + ka) * p.a_sk]);
        }
        sa[stage * TK * TM + ka * TM + r] = va;
        // B: consecutive invocations along N.
        let kb = e / TM;
        let cc = e % TM;
        var vb = f16(0.0);
        if (col0 + cc < p.n && k0 + kb < p.k) {
            vb = b16[bb + (k0 + kb) * p.b_sk + (col0 + cc) * p.b_sn];
        }
        sb[stage * TK * TM + kb * TM + cc] = vb;
    }
}

@compute @workgroup_size(16, 16)
fn matmul_tiled_f16(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) li: vec3<u32>) {
    let row0 = wg.y * TM;
    let col0 = wg.x * TM;
    let lid = li.y * 16u + li.x;
    let ab = p.off_a + wg.z * p.a_sb;
    let bb = p.off_b + wg.z * p.b_sb;
    let tiles = (p.k + TK - 1u) / TK;
    var acc: array<vec4<f32>, 4>;
    for (var i = 0u; i < 4u; i = i + 1u) { acc[i] = vec4<f32>(0.0); }
    load_tiles(0u, 0u, lid, row0, col0, ab, bb);
    workgroupBarrier();
    for (var tile = 0u; tile < tiles; tile = tile + 1u) {
        if (tile + 1u < tiles) {
            load_tiles((tile + 1u) % 2u, tile + 1u, lid, row0, col0, ab, bb);
        }
        tile_fma(tile % 2u, li.y, li.x, &acc);
        workgroupBarrier();
    }
    let cb = p.off_c + wg.z * p.m * p.n;
    for (var i = 0u; i < 4u; i = i + 1u) {
        let r = row0 + li.y * 4u;
        if (r + i < p.m) {
            for (var j = 0u; j < 4u; j = j + 1u) {
                let cc = col0 + li.x * 4u + j;
                if (cc < p.n) {
                    c[cb + (r + i) * p.n + cc] = acc[i][j];
                }
            }
        }
    }
}
