// Threefry-2x32 with 20 rounds (Salmon et al., 2011), as `engine::rng` on the CPU: adds,
// rotations and xors only, so every adapter produces the same bits. Included by the kernels
// that draw random numbers (`//! include threefry`).

fn rotl(x: u32, r: u32) -> u32 {
    return (x << r) | (x >> (32u - r));
}

fn threefry(k0: u32, k1: u32, c0: u32, c1: u32) -> vec2<u32> {
    let ks = array<u32, 3>(k0, k1, k0 ^ k1 ^ 0x1BD11BDAu);
    let rot = array<u32, 8>(13u, 15u, 26u, 6u, 17u, 29u, 16u, 24u);
    var x0 = c0 + ks[0];
    var x1 = c1 + ks[1];
    for (var blk = 0u; blk < 5u; blk = blk + 1u) {
        for (var r = 0u; r < 4u; r = r + 1u) {
            x0 = x0 + x1;
            x1 = rotl(x1, rot[(blk % 2u) * 4u + r]) ^ x0;
        }
        let s = blk + 1u;
        x0 = x0 + ks[s % 3u];
        x1 = x1 + ks[(s + 1u) % 3u] + s;
    }
    return vec2<u32>(x0, x1);
}
