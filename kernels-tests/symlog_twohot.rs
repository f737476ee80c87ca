//! Symlog twohot cross-entropy (spec emerald.md §6.1): GPU vs CPU loss and gradient, the CPU
//! gradient vs finite differences, the encoding's edge cases.
//!
//! Tolerance: the bin weights come from y = symlog(target) in f32; its rounding (≈ 2e-6 at
//! |y| ≈ 20, the log of a rounded 1 + |x|) divided by the bin width 40/254 moves a weight by
//! up to ≈ 2e-5. The gradient softmax − twohot inherits that: 3e-5 absolute. The loss moves
//! by the weight error times the difference of two log-probabilities (≲ 10 here): 3e-4
//! absolute, plus 1e-5 relative for the f32 log-sum-exp over 255 logits.

mod common;
use common::*;
use emerald_wgpu::cpu::{self, CpuTensor};
use emerald_wgpu::engine::ops;

#[test]
fn twohot_encoding_edges() {
    // Exactly on a bin: weight 1 there; outside the range: all weight on the end bins.
    let t = cpu::twohot(0.0);
    assert_eq!(t[127], 1.0);
    assert_eq!(t.iter().sum::<f64>(), 1.0);
    let t = cpu::twohot(1e30);
    assert_eq!(t[254], 1.0);
    let t = cpu::twohot(-1e30);
    assert_eq!(t[0], 1.0);
    // Between two bins the weights interpolate and the expectation recovers symlog(x).
    let x = 3.7;
    let t = cpu::twohot(x);
    let e: f64 = (0..255)
        .map(|i| t[i] * (-20.0 + i as f64 * 40.0 / 254.0))
        .sum();
    assert!((e - cpu::symlog(x)).abs() < 1e-12);
}

#[test]
fn symlog_twohot_matches_cpu_forward_and_backward() {
    let Some(g) = gpu() else { return };
    let mut r = rng(90);
    for n in [1usize, 3, 17, 257, 4096] {
        let (l, lc) = param_pair(&g, &mut r, &[n, 255], -3.0, 3.0);
        // Targets over many scales, symmetric, some far outside the bins' range.
        let tv: Vec<f32> = rand_vec(&mut r, n, -1.0, 1.0)
            .into_iter()
            .map(|u| u.signum() * (u.abs() * 30.0).exp_m1() * if n == 3 { 1e6 } else { 1.0 })
            .collect();
        let t = g.upload("target", &[n], &tv).expect("t");
        let tc = CpuTensor::from_f32(&[n], &tv);
        let tape = g.tape().expect("tape");
        let loss = ops::symlog_twohot_loss(&l, &t).expect("loss");
        assert_close(
            &format!("loss n={n}"),
            &read(&loss),
            &cpu::symlog_twohot_loss(&lc, &tc),
            3e-4,
            1e-5,
        );
        let w = cpu_rand(&mut r, &[n], -1.0, 1.0);
        let wt = g.upload("w", &[n], &w.to_f32()).expect("w");
        tape.backward(&ops::sum_all(&loss.mul(&wt).expect("m")).expect("s"))
            .expect("b");
        let want = cpu::symlog_twohot_backward(&lc, &tc, &w);
        assert_close(
            &format!("dlogits n={n}"),
            &read(&l.grad().expect("grad")),
            &want,
            3e-5,
            1e-5,
        );
        if n <= 3 {
            check_fd("twohot", &lc, &want, |x| {
                dot(&cpu::symlog_twohot_loss(x, &tc), &w)
            });
        }
    }
}

#[test]
fn mismatched_shapes_are_refused() {
    let Some(g) = gpu() else { return };
    let l = g.zeros(&[4, 254]).expect("l");
    let t = g.zeros(&[4]).expect("t");
    let e = ops::symlog_twohot_loss(&l, &t).expect_err("254 bins");
    assert!(e.to_string().contains("255"), "{e}");
}
