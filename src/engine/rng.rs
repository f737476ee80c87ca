//! Counter-based random numbers: Threefry-2x32 with 20 rounds (Salmon et al., 2011; the
//! generator JAX uses). Only adds, rotations and xors, so the GPU and the CPU produce the
//! same bits on every adapter.
//!
//! A stream is keyed by `(seed, stream)`: the host derives the per-stream key
//! `k = threefry(seed, (stream_lo, stream_hi))` once, and element `i` of the stream is
//! `threefry(k, (i_lo, i_hi)).0`. Callers build `stream` from what must differ between draws,
//! e.g. `stream_id(step, tensor_tag)`.

const ROT: [u32; 8] = [13, 15, 26, 6, 17, 29, 16, 24];
const PARITY: u32 = 0x1BD1_1BDA;

/// Threefry-2x32-20 of counter `c` under key `k`.
pub fn threefry2x32(k: [u32; 2], c: [u32; 2]) -> [u32; 2] {
    let ks = [k[0], k[1], k[0] ^ k[1] ^ PARITY];
    let mut x0 = c[0].wrapping_add(ks[0]);
    let mut x1 = c[1].wrapping_add(ks[1]);
    for block in 0..5u32 {
        for r in 0..4 {
            let rot = ROT[((block % 2) * 4 + r) as usize];
            x0 = x0.wrapping_add(x1);
            x1 = x1.rotate_left(rot) ^ x0;
        }
        let s = block + 1;
        x0 = x0.wrapping_add(ks[(s % 3) as usize]);
        x1 = x1.wrapping_add(ks[((s + 1) % 3) as usize]).wrapping_add(s);
    }
    [x0, x1]
}

/// The key of stream `stream` under `seed`.
pub fn stream_key(seed: u64, stream: u64) -> [u32; 2] {
    threefry2x32(
        [seed as u32, (seed >> 32) as u32],
        [stream as u32, (stream >> 32) as u32],
    )
}

/// A stream id from a training step and a tag naming the tensor being drawn.
pub fn stream_id(step: u64, tag: u32) -> u64 {
    (step << 16) ^ tag as u64
}

/// 32 random bits: element `index` of the stream with key `key`.
pub fn bits(key: [u32; 2], index: u64) -> u32 {
    threefry2x32(key, [index as u32, (index >> 32) as u32])[0]
}

/// Uniform in [0, 1) with 24 random bits: exactly representable, identical on every adapter.
pub fn uniform(key: [u32; 2], index: u64) -> f32 {
    (bits(key, index) >> 8) as f32 * (1.0 / 16_777_216.0)
}

/// Uniform in (0, 1): the open interval Gumbel noise needs.
pub fn uniform_open(key: [u32; 2], index: u64) -> f32 {
    ((bits(key, index) >> 8) as f32 + 0.5) * (1.0 / 16_777_216.0)
}

/// Standard Gumbel noise −log(−log u), u in (0, 1).
pub fn gumbel(key: [u32; 2], index: u64) -> f32 {
    -(-(uniform_open(key, index).ln())).ln()
}

#[cfg(test)]
mod tests {
    use super::threefry2x32;

    #[test]
    fn threefry_matches_the_published_known_answers() {
        // Known-answer tests of Random123 (kat_vectors, threefry2x32_20).
        assert_eq!(threefry2x32([0, 0], [0, 0]), [0x6b20_0159, 0x99ba_4efe]);
        assert_eq!(
            threefry2x32([0xffff_ffff, 0xffff_ffff], [0xffff_ffff, 0xffff_ffff]),
            [0x1cb9_96fc, 0xbb00_2be7]
        );
        assert_eq!(
            threefry2x32([0x1319_8a2e, 0x0370_7344], [0x243f_6a88, 0x85a3_08d3]),
            [0xc492_3a9c, 0x483d_f7a0]
        );
    }
}
