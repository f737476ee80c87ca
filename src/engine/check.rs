//! GPU-vs-CPU comparison, shared by `emerald-wgpu selftest` and `kernels-tests/`: one
//! definition of "close", seeded inputs, and gradients through the tape.

use crate::cpu::CpuTensor;
use crate::engine::{Gpu, Tensor, ops};
use crate::error::Result;

/// The result of comparing a GPU output with its CPU reference, element by element:
/// |got − want| ≤ atol + rtol·|want| (llm.c's `tol + |ref|·eps`); NaN must match NaN.
#[derive(Debug, Clone, PartialEq)]
pub struct Comparison {
    /// The worst element by error / tolerance.
    pub worst_index: usize,
    pub worst_error: f64,
    pub worst_tolerance: f64,
    /// The first element out of tolerance (or a length or NaN mismatch), described.
    pub failure: Option<String>,
}

impl Comparison {
    /// Worst error as a fraction of its tolerance (≤ 1 passes).
    pub fn ratio(&self) -> f64 {
        if self.failure.is_some() && self.worst_error.is_nan() {
            return f64::INFINITY;
        }
        self.worst_error / self.worst_tolerance
    }
    pub fn ok(&self) -> bool {
        self.failure.is_none()
    }
}

/// Compares `got` with `want` (see [`Comparison`]).
pub fn compare(got: &[f32], want: &CpuTensor, atol: f64, rtol: f64) -> Comparison {
    let mut c = Comparison {
        worst_index: 0,
        worst_error: 0.0,
        worst_tolerance: atol,
        failure: None,
    };
    if got.len() != want.data.len() {
        c.failure = Some(format!(
            ": {} values, want {} (shape {:?})",
            got.len(),
            want.data.len(),
            want.shape
        ));
        c.worst_error = f64::NAN;
        return c;
    }
    let mut worst_ratio = 0.0;
    for (i, (&g, &w)) in got.iter().zip(&want.data).enumerate() {
        if w.is_nan() || g.is_nan() {
            if !(w.is_nan() && g.is_nan()) && c.failure.is_none() {
                c.failure = Some(format!("[{i}] (shape {:?}): got {g}, want {w}", want.shape));
                c.worst_index = i;
                c.worst_error = f64::NAN;
            }
            continue;
        }
        let err = (g as f64 - w).abs();
        let tol = atol + rtol * w.abs();
        if err > tol && c.failure.is_none() {
            c.failure = Some(format!(
                "[{i}] (shape {:?}): got {g}, want {w}, error {err:.3e} > tolerance {tol:.3e}",
                want.shape
            ));
        }
        if err / tol > worst_ratio && !c.worst_error.is_nan() {
            worst_ratio = err / tol;
            (c.worst_index, c.worst_error, c.worst_tolerance) = (i, err, tol);
        }
    }
    c
}

/// A seeded SplitMix64 stream of test inputs (the library's own: no `rand` outside tests).
#[derive(Debug, Clone)]
pub struct Seeded(u64);

impl Seeded {
    pub fn new(seed: u64) -> Seeded {
        Seeded(seed)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    /// Uniform in [lo, hi).
    pub fn uniform(&mut self, lo: f32, hi: f32) -> f32 {
        let u = (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32;
        lo + (hi - lo) * u
    }
    pub fn vec(&mut self, n: usize, lo: f32, hi: f32) -> Vec<f32> {
        (0..n).map(|_| self.uniform(lo, hi)).collect()
    }
    /// Random values as a GPU tensor (a parameter when `param`) and its exact CPU twin.
    pub fn pair(
        &mut self,
        g: &Gpu,
        shape: &[usize],
        lo: f32,
        hi: f32,
        param: bool,
    ) -> Result<(Tensor, CpuTensor)> {
        let v = self.vec(shape.iter().product(), lo, hi);
        let t = if param {
            g.param("input", shape, &v)?
        } else {
            g.upload("input", shape, &v)?
        };
        Ok((t, CpuTensor::from_f32(shape, &v)))
    }
    pub fn cpu(&mut self, shape: &[usize], lo: f32, hi: f32) -> CpuTensor {
        CpuTensor::from_f32(shape, &self.vec(shape.iter().product(), lo, hi))
    }
}

/// Runs `f` under a tape and back-propagates Σ w·f(…) (w uploaded from the CPU tensor):
/// afterwards every parameter `f` used holds its gradient (added to what it held).
pub fn backprop(g: &Gpu, w: &CpuTensor, f: impl FnOnce() -> Result<Tensor>) -> Result<()> {
    let tape = g.tape()?;
    let y = f()?;
    let wt = g.upload("w", &w.shape, &w.to_f32())?;
    let loss = ops::sum_all(&y.mul(&wt)?)?;
    tape.backward(&loss)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn compare_finds_the_worst_element_and_the_first_failure() {
        let want = CpuTensor::new(&[3], vec![1.0, 2.0, f64::NAN]);
        let c = compare(&[1.0, 2.0, f32::NAN], &want, 1e-6, 0.0);
        assert!(c.ok() && c.ratio() == 0.0, "{c:?}");
        let c = compare(&[1.0, 2.5, f32::NAN], &want, 0.1, 0.0);
        assert!(!c.ok() && c.worst_index == 1, "{c:?}");
        assert!((c.ratio() - 5.0).abs() < 1e-9, "{c:?}");
        let c = compare(&[1.0, 2.0, 3.0], &want, 0.1, 0.0);
        assert!(c.failure.expect("NaN").contains("want NaN"));
        assert!(!compare(&[1.0], &want, 1.0, 1.0).ok());
    }
}
