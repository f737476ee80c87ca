//! Shared helpers of the kernel tests: the device, seeded data, comparisons, finite differences.
#![allow(dead_code)]

use emerald_wgpu::cpu::CpuTensor;
use emerald_wgpu::{Gpu, Tensor};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// Every variant of the kernel family `family` (engine/variants.rs), by name.
pub fn variant_names(family: &str) -> Vec<&'static str> {
    emerald_wgpu::engine::variants::family(family)
        .unwrap_or_else(|| panic!("no kernel family `{family}`"))
        .variants
        .iter()
        .map(|v| v.name)
        .collect()
}

/// The test device, or `None` with a printed reason. Under `CI=true` a missing device fails.
pub fn gpu() -> Option<Gpu> {
    match Gpu::from_arg(None) {
        Ok(g) => Some(g),
        Err(e) => {
            if std::env::var("CI").is_ok_and(|v| v == "true") {
                panic!("CI=true and no GPU adapter: {e}");
            }
            eprintln!("SKIPPED: no GPU adapter ({e})");
            None
        }
    }
}

pub fn rng(seed: u64) -> StdRng {
    StdRng::seed_from_u64(seed)
}

pub fn rand_vec(r: &mut StdRng, n: usize, lo: f32, hi: f32) -> Vec<f32> {
    (0..n).map(|_| r.random_range(lo..hi)).collect()
}

/// An f32 tensor on the GPU and its exact f64 twin on the CPU.
pub fn pair(g: &Gpu, r: &mut StdRng, shape: &[usize], lo: f32, hi: f32) -> (Tensor, CpuTensor) {
    let v = rand_vec(r, shape.iter().product(), lo, hi);
    (
        g.upload("input", shape, &v).expect("upload"),
        CpuTensor::from_f32(shape, &v),
    )
}

/// Same as `pair` but a parameter (gradient leaf).
pub fn param_pair(
    g: &Gpu,
    r: &mut StdRng,
    shape: &[usize],
    lo: f32,
    hi: f32,
) -> (Tensor, CpuTensor) {
    let v = rand_vec(r, shape.iter().product(), lo, hi);
    (
        g.param("param", shape, &v).expect("param"),
        CpuTensor::from_f32(shape, &v),
    )
}

/// |got − want| ≤ atol + rtol·|want| everywhere (llm.c's `tol + |ref|·eps`); NaN must match
/// NaN. The library's `engine::check::compare`, the one `emerald-wgpu selftest` uses.
pub fn assert_close(what: &str, got: &[f32], want: &CpuTensor, atol: f64, rtol: f64) {
    let c = emerald_wgpu::engine::check::compare(got, want, atol, rtol);
    if let Some(f) = c.failure {
        panic!("{what}{f}");
    }
}

pub fn read(t: &Tensor) -> Vec<f32> {
    t.to_vec().expect("readback")
}

/// Central finite differences of the scalar function `f` at `x` (f64, step h).
pub fn finite_diff(x: &CpuTensor, h: f64, f: impl Fn(&CpuTensor) -> f64) -> CpuTensor {
    let mut out = CpuTensor::zeros(&x.shape);
    for i in 0..x.numel() {
        let mut xp = x.clone();
        let mut xm = x.clone();
        xp.data[i] += h;
        xm.data[i] -= h;
        out.data[i] = (f(&xp) - f(&xm)) / (2.0 * h);
    }
    out
}

/// Σ w·y: turns an op output into a scalar with a random upstream gradient w.
pub fn dot(y: &CpuTensor, w: &CpuTensor) -> f64 {
    y.data.iter().zip(&w.data).map(|(a, b)| a * b).sum()
}

/// Asserts the analytic gradient `analytic` of f at x equals finite differences (f64).
pub fn check_fd(what: &str, x: &CpuTensor, analytic: &CpuTensor, f: impl Fn(&CpuTensor) -> f64) {
    let num = finite_diff(x, 1e-6, f);
    for i in 0..x.numel() {
        let (a, n) = (analytic.data[i], num.data[i]);
        assert!(
            (a - n).abs() <= 1e-6 + 1e-5 * n.abs(),
            "{what}: d/dx[{i}] analytic {a} vs finite difference {n}"
        );
    }
}

pub fn cpu_rand(r: &mut StdRng, shape: &[usize], lo: f32, hi: f32) -> CpuTensor {
    CpuTensor::from_f32(shape, &rand_vec(r, shape.iter().product(), lo, hi))
}

/// The gradient of Σ w·f(x) at parameter x, through the GPU tape (added to any gradient x
/// already holds: use a fresh parameter per call).
pub fn gpu_grad(g: &Gpu, x: &Tensor, w: &CpuTensor, f: impl Fn(&Tensor) -> Tensor) -> Vec<f32> {
    let tape = g.tape().expect("tape");
    let y = f(x);
    let wt = g.upload("w", &w.shape, &w.to_f32()).expect("upload w");
    let loss = emerald_wgpu::engine::ops::sum_all(&y.mul(&wt).expect("mul")).expect("sum");
    tape.backward(&loss).expect("backward");
    let grad = x.grad().expect("gradient reached x");
    read(&grad)
}

/// Sizes every elementwise family is tested on: 1, 3, 17, 257 (none a multiple of the
/// 64-wide workgroup) and one over 1 M elements (more than one grid row of workgroups).
pub const AWKWARD: [usize; 4] = [1, 3, 17, 257];
pub const LARGE: usize = (1 << 20) + 3;
