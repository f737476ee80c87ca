// Counter-based random numbers: Threefry-2x32-20 (adds, rotations, xors only, so identical
// bits on every adapter). The host derives the stream key from (seed, stream); element i
// of the stream is threefry(key, (i_lo, i_hi)).x, exactly as `engine::rng` on the CPU.

// 0 uniform [0, 1), 1 Gumbel.
override DIST: u32 = 0u;

struct Rng {
    n: u32,
    off_x: u32,
    off_y: u32,
    off_g: u32,
    key0: u32,
    key1: u32,
    base_lo: u32,
    base_hi: u32,
    prob: f32,
}

//! include threefry

fn lin(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * 256u;
}

fn bits_at(i: u32) -> u32 {
    // 64-bit counter base + i, carried by hand.
    let lo = p.base_lo + i;
    let hi = p.base_hi + select(0u, 1u, lo < i);
    return threefry(p.key0, p.key1, lo, hi).x;
}

@group(0) @binding(0) var<uniform> p: Rng;
@group(0) @binding(1) var<storage, read_write> y: array<f32>;

@compute @workgroup_size(256)
fn random_fill(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = lin(gid, nwg);
    if (i >= p.n) { return; }
    let b = bits_at(i) >> 8u;
    if (DIST == 0u) {
        y[p.off_y + i] = f32(b) * (1.0 / 16777216.0);
    } else {
        let u = (f32(b) + 0.5) * (1.0 / 16777216.0);
        y[p.off_y + i] = -log(-log(u));
    }
}

// Dropout: keep where u ≥ prob, scaled by 1/(1 − prob). The backward regenerates the same
// mask from the same key, so no mask tensor is stored.
@group(0) @binding(0) var<uniform> pd: Rng;
@group(0) @binding(1) var<storage, read> dx: array<f32>;
@group(0) @binding(2) var<storage, read_write> dy: array<f32>;

@compute @workgroup_size(256)
fn dropout(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = lin(gid, nwg);
    if (i >= pd.n) { return; }
    let lo = pd.base_lo + i;
    let hi = pd.base_hi + select(0u, 1u, lo < i);
    let u = f32(threefry(pd.key0, pd.key1, lo, hi).x >> 8u) * (1.0 / 16777216.0);
    let keep = u >= pd.prob;
    dy[pd.off_y + i] = select(0.0, dx[pd.off_x + i] / (1.0 - pd.prob), keep);
}
