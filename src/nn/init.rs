//! Parameter initialisations of spec emerald.md §3 and §7.1, deterministic from a seed and the
//! parameter's name: the same seed gives the same weights on every machine.

use crate::engine::rng;

/// How a parameter starts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Init {
    Zeros,
    Ones,
    /// DreamerV3's `dreamerv3_normal`: a normal of std 1.1368467·√(2/(fan_in + fan_out))
    /// truncated at ±2σ (the factor restores the std the truncation removes).
    DreamerNormal {
        fan_in: usize,
        fan_out: usize,
    },
    /// Glorot/Xavier uniform: U(−a, a), a = √(6/(fan_in + fan_out)).
    XavierUniform {
        fan_in: usize,
        fan_out: usize,
    },
    /// PyTorch's default Linear/Conv init: U(−1/√fan_in, 1/√fan_in).
    TorchDefault {
        fan_in: usize,
    },
}

/// A stream id for a parameter name (FNV-1a), so that the values do not depend on the order
/// in which parameters are created.
fn name_stream(name: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in name.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// `n` values of `init` for the parameter `name` under `seed`.
pub fn init_values(init: Init, n: usize, seed: u64, name: &str) -> Vec<f32> {
    let key = rng::stream_key(seed, name_stream(name));
    match init {
        Init::Zeros => vec![0.0; n],
        Init::Ones => vec![1.0; n],
        Init::XavierUniform { fan_in, fan_out } => {
            let a = (6.0 / (fan_in + fan_out) as f64).sqrt();
            (0..n)
                .map(|i| ((2.0 * rng::uniform(key, i as u64) as f64 - 1.0) * a) as f32)
                .collect()
        }
        Init::TorchDefault { fan_in } => {
            let a = 1.0 / (fan_in as f64).sqrt();
            (0..n)
                .map(|i| ((2.0 * rng::uniform(key, i as u64) as f64 - 1.0) * a) as f32)
                .collect()
        }
        Init::DreamerNormal { fan_in, fan_out } => {
            let std = 1.136_846_7 * (2.0 / (fan_in + fan_out) as f64).sqrt();
            // Box–Muller on counter-based uniforms, redrawing values beyond 2σ.
            let mut out = Vec::with_capacity(n);
            let mut c: u64 = 0;
            while out.len() < n {
                let u1 = rng::uniform_open(key, c) as f64;
                let u2 = rng::uniform(key, c + 1) as f64;
                c += 2;
                let r = (-2.0 * u1.ln()).sqrt();
                for z in [
                    r * (std::f64::consts::TAU * u2).cos(),
                    r * (std::f64::consts::TAU * u2).sin(),
                ] {
                    if z.abs() <= 2.0 && out.len() < n {
                        out.push((z * std) as f32);
                    }
                }
            }
            out
        }
    }
}
