//! Counter-based random numbers: the GPU's bits equal the CPU's (Threefry is integer-only),
//! so uniforms are compared exactly; dropout is the same mask on both sides. Gumbel
//! −log(L), L = −log u, is ill-conditioned as u → 1: an absolute error δ ≈ a few ulp(1) in
//! log u (implementations differ by that) moves it by δ/L = δ·e^g, so the tolerance is
//! 1e-5 + 4·ulp(1)·e^g.

mod common;
use common::*;
use emerald_wgpu::cpu;
use emerald_wgpu::engine::ops;

#[test]
fn uniform_bits_are_identical_to_the_cpu_generator() {
    let Some(g) = gpu() else { return };
    for (n, seed, stream) in [
        (1, 0, 0),
        (3, 1, 2),
        (257, 42, 7),
        ((1 << 20) + 5, 7, 1 << 40),
    ] {
        let u = ops::uniform(&g, &[n], seed, stream).expect("u");
        assert_close(
            "uniform",
            &read(&u),
            &cpu::uniform(&[n], seed, stream),
            0.0,
            0.0,
        );
    }
}

#[test]
fn uniform_statistics_and_stream_independence() {
    let Some(g) = gpu() else { return };
    let n = 1 << 20;
    let a = read(&ops::uniform(&g, &[n], 3, 0).expect("a"));
    let b = read(&ops::uniform(&g, &[n], 3, 1).expect("b"));
    let c = read(&ops::uniform(&g, &[n], 4, 0).expect("c"));
    let mean = a.iter().map(|&x| x as f64).sum::<f64>() / n as f64;
    let var = a.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / n as f64;
    // Standard error of the mean: √(1/12 / n) ≈ 2.8e-4; 5 of them.
    assert!((mean - 0.5).abs() < 1.5e-3, "mean {mean}");
    assert!((var - 1.0 / 12.0).abs() < 1e-3, "variance {var}");
    assert!(a.iter().all(|&x| (0.0..1.0).contains(&x)));
    let same_ab = a.iter().zip(&b).filter(|(x, y)| x == y).count();
    let same_ac = a.iter().zip(&c).filter(|(x, y)| x == y).count();
    // Two independent 24-bit streams agree on about n / 2^24 positions.
    assert!(same_ab < 20 && same_ac < 20, "{same_ab} {same_ac}");
    // One seed and stream: the same numbers again.
    assert_eq!(a, read(&ops::uniform(&g, &[n], 3, 0).expect("again")));
}

#[test]
fn gumbel_matches_cpu() {
    let Some(g) = gpu() else { return };
    for n in [1, 17, 257, 100_003] {
        let x = read(&ops::gumbel(&g, &[n], 9, 3).expect("g"));
        let want = cpu::gumbel(&[n], 9, 3);
        for (i, (&got, &w)) in x.iter().zip(&want.data).enumerate() {
            let tol = 1e-5 + 4.0 * f32::EPSILON as f64 * w.exp();
            assert!(
                (got as f64 - w).abs() <= tol,
                "gumbel[{i}]: {got} vs {w} (tolerance {tol:.2e})"
            );
        }
    }
}

#[test]
fn dropout_matches_cpu_forward_and_backward() {
    let Some(g) = gpu() else { return };
    let mut r = rng(70);
    for (n, p) in [(1, 0.5), (17, 0.0), (257, 0.1), (100_000, 0.3)] {
        let (x, xc) = param_pair(&g, &mut r, &[n], -1.0, 1.0);
        let want = cpu::dropout(&xc, p as f64, 5, 11);
        let y = ops::dropout(&x, p, 5, 11).expect("d");
        assert_close("dropout", &read(&y), &want, 1e-7, 1e-6);
        let w = cpu_rand(&mut r, &[n], -1.0, 1.0);
        let got = gpu_grad(&g, &x, &w, |x| ops::dropout(x, p, 5, 11).expect("d"));
        assert_close(
            "dropout grad",
            &got,
            &cpu::dropout(&w, p as f64, 5, 11),
            1e-7,
            1e-6,
        );
    }
    let x = g.zeros(&[3]).expect("x");
    assert!(ops::dropout(&x, 1.0, 0, 0).is_err());
}
