//! λ-returns, weights and the percentile return normalisation (spec §7.3) against the CPU
//! reference on random inputs, with continues of 0 in mid-trajectory.
//!
//! No backward: returns, weights and the scale are targets (stop-gradient) in both losses,
//! so there is no finite-difference check here.
//!
//! Tolerances: a return is a 15-step f32 recursion of values in [−2, 2]: 1e-5 absolute +
//! 1e-5 relative. Weights are products of ≤ 15 factors γ or 0: 1e-6 relative. Quantiles
//! are exact order statistics (a bisection over the f32 bit patterns) and one f32
//! interpolation: 1e-6 relative to the value range. The EMA state after several updates:
//! the same plus 1e-6 absolute.

mod common;
use common::*;
use emerald_wgpu::cpu::{self, CpuTensor};
use emerald_wgpu::engine::ops::{self, ReturnConfig};
use rand::Rng;

const GAMMA: f32 = 0.997;
const LAMBDA: f32 = 0.95;

#[test]
fn lambda_returns_match_cpu() {
    let Some(g) = gpu() else { return };
    let mut r = rng(140);
    for (n, h) in [(1, 1), (3, 15), (17, 4), (257, 15), (5000, 15), (70, 1)] {
        let (rew, rc) = pair(&g, &mut r, &[n, h + 1], -2.0, 2.0);
        let (val, vc) = pair(&g, &mut r, &[n, h + 1], -2.0, 2.0);
        // Continue logits in [−1, 3]: about a quarter of the steps end the trajectory.
        let (con, cc) = pair(&g, &mut r, &[n, h + 1], -1.0, 3.0);
        let c0: Vec<f32> = (0..n)
            .map(|_| if r.random::<f32>() < 0.2 { 0.0 } else { 1.0 })
            .collect();
        let c0t = g.upload("cont0", &[n], &c0).expect("cont0");
        let c0c = CpuTensor::from_f32(&[n], &c0);
        let cfg = ReturnConfig {
            gamma: GAMMA,
            lambda: LAMBDA,
        };
        let (ret, w) = ops::lambda_returns(&rew, &con, &c0t, &val, cfg).expect("returns");
        let (want_r, want_w) =
            cpu::lambda_returns(&rc, &cc, &c0c, &vc, GAMMA as f64, LAMBDA as f64);
        assert_eq!(ret.shape(), [n, h]);
        assert_close(
            &format!("returns N {n} H {h}"),
            &read(&ret),
            &want_r,
            1e-5,
            1e-5,
        );
        assert_close(
            &format!("weights N {n} H {h}"),
            &read(&w),
            &want_w,
            0.0,
            1e-6,
        );
        // The cases do contain terminations in mid-trajectory.
        if n * h > 100 {
            assert!(want_w.data.contains(&0.0) && want_w.data.iter().any(|&x| x > 0.9));
        }
    }
}

#[test]
fn returns_after_a_termination_are_the_reward() {
    // A hand case: c_2 = 0 cuts the bootstrap: R_1 = r_2, and R_0 uses only r_1, v_1, R_1.
    let Some(g) = gpu() else { return };
    let up = |v: &[f32], s: &[usize]| g.upload("x", s, v).expect("upload");
    let rew = up(&[0.0, 1.0, 2.0, 4.0], &[1, 4]);
    let con = up(&[1.0, 1.0, -1.0, 1.0], &[1, 4]);
    let val = up(&[0.0, 10.0, 20.0, 30.0], &[1, 4]);
    let c0 = up(&[1.0], &[1]);
    let cfg = ReturnConfig {
        gamma: 0.5,
        lambda: 0.5,
    };
    let (ret, w) = ops::lambda_returns(&rew, &con, &c0, &val, cfg).expect("returns");
    // R_2 = r_3 + γ c_3 ((1−λ) v_3 + λ v_3) = 4 + 0.5·30 = 19; R_1 = r_2 + 0 = 2;
    // R_0 = r_1 + γ c_1 ((1−λ) v_1 + λ R_1) = 1 + 0.5·(5 + 1) = 4.
    assert_eq!(read(&ret), vec![4.0, 2.0, 19.0]);
    // w = [c0, γ c0 c1, γ² c0 c1 c2] = [1, 0.5, 0].
    assert_eq!(read(&w), vec![1.0, 0.5, 0.0]);
}

#[test]
fn return_quantiles_and_their_ema_match_cpu() {
    let Some(g) = gpu() else { return };
    let mut r = rng(141);
    for len in [1, 3, 17, 257, 15 * 1024, ops::RETURN_NORM_MAX] {
        for ties in [false, true] {
            let mut v = rand_vec(&mut r, len, -5.0, 50.0);
            if ties {
                // Few distinct values, negative zero among them.
                for x in &mut v {
                    *x = (*x / 10.0).round() * 2.5;
                }
                v[0] = -0.0;
            }
            let x = g.upload("returns", &[len], &v).expect("x");
            let xc = CpuTensor::from_f32(&[len], &v);
            let state = g.zeros(&[5]).expect("state");
            let mut want = [0.0f64; 5];
            for _ in 0..3 {
                ops::return_norm(&x, &state, (0.05, 0.95), 0.01, 1.0).expect("norm");
                want = cpu::return_norm(&xc, want, (0.05, 0.95), 0.01, 1.0);
            }
            let got = read(&state);
            let range = 55.0;
            for (i, (a, b)) in got.iter().zip(want).enumerate() {
                assert!(
                    (*a as f64 - b).abs() <= 1e-6 + 1e-6 * range,
                    "len {len} ties {ties}: state[{i}] = {a}, want {b}"
                );
            }
        }
    }
}

#[test]
fn return_norm_rejects_too_many_returns() {
    let Some(g) = gpu() else { return };
    let x = g.zeros(&[ops::RETURN_NORM_MAX + 1]).expect("x");
    let s = g.zeros(&[5]).expect("s");
    let e = ops::return_norm(&x, &s, (0.05, 0.95), 0.01, 1.0).expect_err("too long");
    assert!(e.to_string().contains("fewer starts"), "{e}");
    let bad = g.zeros(&[3, 4]).expect("bad");
    let e = ops::lambda_returns(
        &bad,
        &bad,
        &s,
        &bad,
        ReturnConfig {
            gamma: 0.9,
            lambda: 0.9,
        },
    )
    .expect_err("cont0 shape");
    assert!(e.to_string().contains("(N, H + 1)"), "{e}");
}
