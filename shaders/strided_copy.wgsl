// dst[off_dst + Σ i_d·ds_d] (+)= scale · src[off_src + Σ i_d·ss_d] over every index i of
// `shape`. One kernel for permute, slice, concat, broadcast (stride 0) and their backward.

// Add into dst instead of overwriting (scatter-add of a slice's gradient).
override ACC: bool = false;
// Rank after the host merged contiguous dimensions (equals `rank`): a constant, so the
// index loop unrolls.
override RANK: u32 = 8u;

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

//! include bcast_index

@compute @workgroup_size(256)
fn strided_copy(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i0 = gid.x + gid.y * nwg.x * 256u;
    // Past the end an overwrite clamps (element n − 1 copied again, the same value: no
    // branch around the loads and stores, as elementwise.wgsl); an add returns.
    if (ACC && i0 >= p.n) { return; }
    let i = min(i0, p.n - 1u);
    let o = bidx3(i, p.shape[0], p.shape[1], p.ss[0], p.ss[1], p.ds[0], p.ds[1], p.ds[0], p.ds[1]);
    let si = p.off_src + o.x;
    let di = p.off_dst + o.y;
    let v = p.scale * src[si];
    if (ACC) {
        dst[di] = dst[di] + v;
    } else {
        dst[di] = v;
    }
}
