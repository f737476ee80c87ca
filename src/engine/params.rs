//! The uniform block of one dispatch: 64 little-endian 32-bit words, laid out exactly as the
//! kernel's WGSL `Params` struct (scalars 4-byte aligned, `array<vec4<u32>, 2>` 16-byte aligned).

/// Largest rank the shape-generic kernels (broadcast, strided copy) take.
pub const MAX_RANK: usize = 8;
/// Bytes of uniform data one dispatch may use (and the arena stride it takes).
pub const PARAMS_BYTES: usize = 256;

#[derive(Debug, Clone, Default)]
pub struct Params {
    pub(crate) words: Vec<u32>,
}

impl Params {
    pub fn new() -> Params {
        Params {
            words: Vec::with_capacity(16),
        }
    }
    pub fn u(mut self, x: usize) -> Params {
        debug_assert!(x <= u32::MAX as usize);
        self.words.push(x as u32);
        self
    }
    pub fn f(mut self, x: f32) -> Params {
        self.words.push(x.to_bits());
        self
    }
    /// An `array<vec4<u32>, 2>` field: aligned to 16 bytes, padded with `pad` to 8 entries.
    pub fn arr(mut self, xs: &[usize], pad: usize) -> Params {
        debug_assert!(xs.len() <= MAX_RANK);
        while !self.words.len().is_multiple_of(4) {
            self.words.push(0);
        }
        for i in 0..MAX_RANK {
            self.words.push(*xs.get(i).unwrap_or(&pad) as u32);
        }
        self
    }
}
