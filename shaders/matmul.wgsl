// Batched matmul C = op(A) · op(B), C contiguous (batch, M, N).
//
// `matmul_general`: any strides (transposes, broadcast batch with stride 0), scalar loads,
// 4×4 outputs per invocation, 8×8 invocations → 32×32 tile.
// `matmul_fast`: A rows contiguous along K (K % 4 == 0) read as vec4; B either (K, N) with
// N % 4 == 0 (BT = false) or (N, K) (BT = true), read as vec4; 8×8 outputs per invocation,
// 8×8 invocations → 64×64 tile, no workgroup memory. On lavapipe every invocation's load
// is a gather and workgroup memory is ordinary memory, so many FMAs per load wins
// (engine-notes). Out-of-range rows and columns are clamped for loads, skipped for stores.

override BT: bool = false;

struct Mm {
    m: u32,
    n: u32,
    k: u32,
    batch: u32,
    off_a: u32,
    off_b: u32,
    off_c: u32,
    a_sb: u32,
    a_sm: u32,
    a_sk: u32,
    b_sb: u32,
    b_sk: u32,
    b_sn: u32,
}

@group(0) @binding(0) var<uniform> p: Mm;
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read> b: array<f32>;
@group(0) @binding(3) var<storage, read_write> c: array<f32>;

@compute @workgroup_size(8, 8)
fn matmul_general(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) li: vec3<u32>) {
    let row0 = wg.y * 32u + li.y * 4u;
    let col0 = wg.x * 32u + li.x * 4u;
    let bi = wg.z;
    let ab = p.off_a + bi * p.a_sb;
    let bb = p.off_b + bi * p.b_sb;
    var acc: array<vec4<f32>, 4>;
    var rows: array<u32, 4>;
    var cols: array<u32, 4>;
    for (var i = 0u; i < 4u; i = i + 1u) {
        rows[i] = min(row0 + i, p.m - 1u);
        cols[i] = min(col0 + i, p.n - 1u);
        acc[i] = vec4<f32>(0.0);
    }
    for (var kk = 0u; kk < p.k; kk = kk + 1u) {
        let bv = vec4<f32>(
            b[bb + kk * p.b_sk + cols[0] * p.b_sn],
            b[bb + kk * p.b_sk + cols[1] * p.b_sn],
            b[bb + kk * p.b_sk + cols[2] * p.b_sn],
            b[bb + kk * p.b_sk + cols[3] * p.b_sn],
        );
        for (var i = 0u; i < 4u; i = i + 1u) {
            acc[i] = acc[i] + a[ab + rows[i] * p.a_sm + kk * p.a_sk] * bv;
        }
    }
    let cb = p.off_c + bi * p.m * p.n;
    for (var i = 0u; i < 4u; i = i + 1u) {
        let r = row0 + i;
        if (r < p.m) {
            for (var j = 0u; j < 4u; j = j + 1u) {
                if (col0 + j < p.n) {
                    c[cb + r * p.n + col0 + j] = acc[i][j];
                }
            }
        }
    }
}

@group(0) @binding(0) var<uniform> q: Mm;
@group(0) @binding(1) var<storage, read> a4: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> b4: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> c1: array<f32>;

@compute @workgroup_size(8, 8)
fn matmul_fast(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) li: vec3<u32>) {
    let row0 = wg.y * 64u + li.y * 8u;
    let col0 = wg.x * 64u + li.x * 8u;
    let bi = wg.z;
    let k4 = q.k / 4u;
    // Offsets and batch strides are multiples of 4 (checked on the host).
    let ab = (q.off_a + bi * q.a_sb) / 4u;
    let bb = (q.off_b + bi * q.b_sb) / 4u;
    var ra: array<u32, 8>;
    for (var i = 0u; i < 8u; i = i + 1u) {
        ra[i] = ab + min(row0 + i, q.m - 1u) * k4;
    }
    var acc: array<vec4<f32>, 16>;
    for (var i = 0u; i < 16u; i = i + 1u) { acc[i] = vec4<f32>(0.0); }
    if (BT) {
        var rb: array<u32, 8>;
        for (var j = 0u; j < 8u; j = j + 1u) {
            rb[j] = bb + min(col0 + j, q.n - 1u) * k4;
        }
        for (var kk = 0u; kk < k4; kk = kk + 1u) {
            // Columns of lo/hi are rows of B: v * M gives (dot(v, col_0), …, dot(v, col_3)).
            let lo = mat4x4<f32>(b4[rb[0] + kk], b4[rb[1] + kk], b4[rb[2] + kk], b4[rb[3] + kk]);
            let hi = mat4x4<f32>(b4[rb[4] + kk], b4[rb[5] + kk], b4[rb[6] + kk], b4[rb[7] + kk]);
            for (var i = 0u; i < 8u; i = i + 1u) {
                let av = a4[ra[i] + kk];
                acc[2u * i] = acc[2u * i] + av * lo;
                acc[2u * i + 1u] = acc[2u * i + 1u] + av * hi;
            }
        }
    } else {
        let n4 = q.n / 4u;
        let c4a = bb + min(col0 / 4u, n4 - 1u);
        let c4b = bb + min(col0 / 4u + 1u, n4 - 1u);
        for (var kk = 0u; kk < k4; kk = kk + 1u) {
            let r = 4u * kk * n4;
            // Columns of lo/hi are rows k..k+3 of B: M * v = Σ_c B[k+c][n..n+4] · v[c].
            let lo = mat4x4<f32>(b4[c4a + r], b4[c4a + r + n4], b4[c4a + r + 2u * n4], b4[c4a + r + 3u * n4]);
            let hi = mat4x4<f32>(b4[c4b + r], b4[c4b + r + n4], b4[c4b + r + 2u * n4], b4[c4b + r + 3u * n4]);
            for (var i = 0u; i < 8u; i = i + 1u) {
                let av = a4[ra[i] + kk];
                acc[2u * i] = acc[2u * i] + lo * av;
                acc[2u * i + 1u] = acc[2u * i + 1u] + hi * av;
            }
        }
    }
    let cb = q.off_c + bi * q.m * q.n;
    for (var i = 0u; i < 8u; i = i + 1u) {
        let r = row0 + i;
        if (r < q.m) {
            for (var j = 0u; j < 8u; j = j + 1u) {
                if (col0 + j < q.n) {
                    c1[cb + r * q.n + col0 + j] = acc[2u * i + j / 4u][j % 4u];
                }
            }
        }
    }
}
