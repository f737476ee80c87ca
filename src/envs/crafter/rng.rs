//! The random numbers of Crafter, bit for bit (spec crafter.md §2.2): numpy's legacy
//! `RandomState` (MT19937 with `uniform` and `randint` semantics) and CPython's tuple hash,
//! which turns (seed, episode) into the episode's world seed.

/// MT19937 as numpy's `RandomState(seed)` for a seed below 2^32 (`init_genrand`).
#[derive(Clone)]
pub struct Mt19937 {
    mt: [u32; 624],
    idx: usize,
}

impl Mt19937 {
    pub fn new(seed: u32) -> Mt19937 {
        let mut mt = [0u32; 624];
        mt[0] = seed;
        for i in 1..624 {
            mt[i] = 1_812_433_253u32
                .wrapping_mul(mt[i - 1] ^ (mt[i - 1] >> 30))
                .wrapping_add(i as u32);
        }
        Mt19937 { mt, idx: 624 }
    }

    fn twist(&mut self) {
        const UPPER: u32 = 0x8000_0000;
        const LOWER: u32 = 0x7fff_ffff;
        for i in 0..624 {
            let y = (self.mt[i] & UPPER) | (self.mt[(i + 1) % 624] & LOWER);
            let mut v = self.mt[(i + 397) % 624] ^ (y >> 1);
            if y & 1 != 0 {
                v ^= 0x9908_b0df;
            }
            self.mt[i] = v;
        }
        self.idx = 0;
    }

    pub fn next_u32(&mut self) -> u32 {
        if self.idx >= 624 {
            self.twist();
        }
        let mut y = self.mt[self.idx];
        self.idx += 1;
        y ^= y >> 11;
        y ^= (y << 7) & 0x9d2c_5680;
        y ^= (y << 15) & 0xefc6_0000;
        y ^= y >> 18;
        y
    }

    /// `random_sample()`: 53 random bits from two outputs, as CPython's `random()`.
    pub fn random_sample(&mut self) -> f64 {
        let a = (self.next_u32() >> 5) as f64;
        let b = (self.next_u32() >> 6) as f64;
        (a * 67_108_864.0 + b) / 9_007_199_254_740_992.0
    }

    /// `uniform()` in [0, 1).
    pub fn uniform01(&mut self) -> f64 {
        // numpy: low + (high − low)·u with low 0, high 1, which is u exactly.
        self.random_sample()
    }

    /// `uniform(low, high)` = low + (high − low)·u.
    pub fn uniform(&mut self, low: f64, high: f64) -> f64 {
        low + (high - low) * self.random_sample()
    }

    /// `randint(0, n)` for n ≥ 1: masked rejection on 32-bit outputs; n = 1 draws nothing.
    pub fn randint(&mut self, n: u64) -> u64 {
        debug_assert!((1..=1 << 32).contains(&n));
        let r = n - 1;
        if r == 0 {
            return 0;
        }
        let mut mask = r;
        mask |= mask >> 1;
        mask |= mask >> 2;
        mask |= mask >> 4;
        mask |= mask >> 8;
        mask |= mask >> 16;
        loop {
            let v = self.next_u32() as u64 & mask;
            if v <= r {
                return v;
            }
        }
    }
}

/// CPython 3.8+ `hash((a, b))` of two small non-negative ints on a 64-bit build.
pub fn py_hash_pair(a: u64, b: u64) -> i64 {
    const P1: u64 = 11_400_714_785_074_694_791;
    const P2: u64 = 14_029_467_366_897_019_727;
    const P5: u64 = 2_870_177_450_012_600_261;
    let mut acc = P5;
    for lane in [a, b] {
        acc = acc.wrapping_add(lane.wrapping_mul(P2));
        acc = acc.rotate_left(31);
        acc = acc.wrapping_mul(P1);
    }
    acc = acc.wrapping_add(2 ^ (P5 ^ 3_527_539));
    if acc == u64::MAX {
        return 1_546_275_796;
    }
    acc as i64
}

/// The world seed of episode `episode` (1, 2, …) of an env seeded `seed`:
/// `hash((seed, episode)) % (2^31 − 1)` with Python's non-negative modulo.
pub fn episode_seed(seed: u64, episode: u64) -> u32 {
    py_hash_pair(seed, episode).rem_euclid((1i64 << 31) - 1) as u32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mt19937_matches_the_reference_first_output() {
        assert_eq!(Mt19937::new(5489).next_u32(), 3_499_211_612);
    }

    #[test]
    fn tuple_hash_matches_cpython() {
        // spec crafter.md §1.5 test vectors.
        assert_eq!(episode_seed(0, 1), 1_256_191_933);
        assert_eq!(episode_seed(1, 1), 535_231_920);
        assert_eq!(episode_seed(123, 1), 1_192_916_699);
        assert_eq!(episode_seed(123, 2), 1_794_521_679);
    }

    #[test]
    fn simplex_seed_is_the_first_world_draw() {
        // §1.5: OpenSimplex seeds 487388145 and 1754490873 for env seeds 0 and 1.
        let mut r = Mt19937::new(episode_seed(0, 1));
        assert_eq!(r.randint((1 << 31) - 1), 487_388_145);
        let mut r = Mt19937::new(episode_seed(1, 1));
        assert_eq!(r.randint((1 << 31) - 1), 1_754_490_873);
    }
}
