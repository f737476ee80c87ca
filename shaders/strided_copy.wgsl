// dst[off_dst + Σ i_d·ds_d] (+)= scale · src[off_src + Σ i_d·ss_d] over every index i of
// `shape`. One kernel for permute, slice, concat, broadcast (stride 0) and their backward.

// Add into dst instead of overwriting (scatter-add of a slice's gradient).
override ACC: bool = false;

struct Copy {
    n: u32,
    rank: u32,
    off_src: u32,
    off_dst: u32,
    scale: f32,
    shape: array<vec4<u32>, 2>,
    ss: array<vec4<u32>, 2>,
    ds: array<vec4<u32>, 2>,
}

@group(0) @binding(0) var<uniform> p: Copy;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;

@compute @workgroup_size(256)
fn strided_copy(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 256u;
    if (i >= p.n) { return; }
    var rem = i;
    var si = p.off_src;
    var di = p.off_dst;
    for (var d = i32(p.rank) - 1; d >= 0; d = d - 1) {
        let du = u32(d);
        let n = p.shape[du / 4u][du % 4u];
        let c = rem % n;
        rem = rem / n;
        si = si + c * p.ss[du / 4u][du % 4u];
        di = di + c * p.ds[du / 4u][du % 4u];
    }
    let v = p.scale * src[si];
    if (ACC) {
        dst[di] = dst[di] + v;
    } else {
        dst[di] = v;
    }
}
