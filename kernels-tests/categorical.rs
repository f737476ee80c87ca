//! Categorical sampling (unimix, inverse CDF, straight-through), mode, entropy, log-prob:
//! GPU vs CPU, gradients vs the CPU's full Jacobian and finite differences, and sample
//! frequencies.
//!
//! Tolerances: entropy and log-prob are K-term sums of f32 logs: 1e-5 absolute + 1e-5
//! relative; gradients 1e-6 + 1e-4 relative. Samples are compared exactly except where the
//! row's uniform lies within 1e-5 of a CDF boundary (the GPU sums its CDF in f32).

mod common;
use common::*;
use emerald_wgpu::cpu::{self, CpuTensor};
use emerald_wgpu::engine::ops;
use emerald_wgpu::engine::rng;

#[test]
fn samples_match_the_cpu_inverse_cdf() {
    let Some(g) = gpu() else { return };
    let mut r = rng(110);
    for (rows, k) in [(1, 17), (3, 32), (17, 5), (257, 32), (4096, 17)] {
        let (l, lc) = pair(&g, &mut r, &[rows, k], -3.0, 3.0);
        let s = read(&ops::categorical_sample(&l, 0.01, 5, 9).expect("sample"));
        let want = cpu::categorical_sample(&lc, 0.01, 5, 9);
        let key = rng::stream_key(5, 9);
        for row in 0..rows {
            let got = &s[row * k..(row + 1) * k];
            assert_eq!(got.iter().sum::<f32>(), 1.0, "row {row} is one-hot");
            let gi = got.iter().position(|&v| v == 1.0).expect("one hot");
            let wi = want.data[row * k..(row + 1) * k]
                .iter()
                .position(|&v| v == 1.0)
                .expect("one hot");
            if gi != wi {
                // Only a uniform on a CDF boundary may land differently.
                let p = cpu::softmax(
                    &CpuTensor::new(&[k], lc.data[row * k..(row + 1) * k].to_vec()),
                    false,
                )
                .data;
                let cdf: f64 = p[..gi.min(wi) + 1]
                    .iter()
                    .map(|s| 0.99 * s + 0.01 / k as f64)
                    .sum();
                let u = rng::uniform(key, row as u64) as f64;
                assert!(
                    (u - cdf).abs() < 1e-5,
                    "row {row}: GPU {gi} vs CPU {wi}, u {u} cdf {cdf}"
                );
            }
        }
    }
}

#[test]
fn sample_frequencies_follow_the_unimixed_probabilities() {
    let Some(g) = gpu() else { return };
    let (rows, k) = (100_000, 5);
    let row = [2.0f32, 0.0, -1.0, 1.0, -30.0];
    let l = g
        .upload("logits", &[rows, k], &row.repeat(rows))
        .expect("l");
    let s = read(&ops::categorical_sample(&l, 0.01, 1, 2).expect("sample"));
    let p = cpu::softmax(&CpuTensor::from_f32(&[k], &row), false).data;
    for j in 0..k {
        let pj = 0.99 * p[j] + 0.01 / k as f64;
        let f = (0..rows).filter(|&i| s[i * k + j] == 1.0).count() as f64 / rows as f64;
        let se = (pj * (1.0 - pj) / rows as f64).sqrt();
        assert!(
            (f - pj).abs() < 5.0 * se,
            "class {j}: frequency {f} vs {pj}"
        );
    }
}

#[test]
fn straight_through_and_mode_gradients() {
    let Some(g) = gpu() else { return };
    let mut r = rng(111);
    for (rows, k) in [(1, 17), (3, 32), (17, 5)] {
        let (l, lc) = param_pair(&g, &mut r, &[rows, k], -2.0, 2.0);
        let w = cpu_rand(&mut r, &[rows, k], -1.0, 1.0);
        let got = gpu_grad(&g, &l, &w, |l| {
            ops::categorical_sample(l, 0.01, 3, 4).expect("sample")
        });
        let want = cpu::through_unimix(&lc, 0.01, |row, _| w.data[row * k..(row + 1) * k].to_vec());
        assert_close("straight-through", &got, &want, 1e-6, 1e-4);
        let (l2, lc2) = param_pair(&g, &mut r, &[rows, k], -2.0, 2.0);
        let m = ops::categorical_mode(&l2).expect("mode");
        let want_mode = cpu::one_hot(&cpu::argmax(&lc2), k);
        assert_close("mode", &read(&m), &want_mode, 0.0, 0.0);
        let got = gpu_grad(&g, &l2, &w, |l| ops::categorical_mode(l).expect("mode"));
        assert_eq!(
            got,
            w.to_f32(),
            "mode passes the gradient straight to the logits"
        );
    }
}

#[test]
fn entropy_and_log_prob_match_cpu_forward_and_backward() {
    let Some(g) = gpu() else { return };
    let mut r = rng(112);
    for (rows, k) in [(1, 17), (3, 32), (17, 5), (257, 17), (4096, 32)] {
        let (l, lc) = param_pair(&g, &mut r, &[rows, k], -4.0, 4.0);
        let h = ops::categorical_entropy(&l, 0.01).expect("entropy");
        assert_close(
            "entropy",
            &read(&h),
            &cpu::categorical_entropy(&lc, 0.01),
            1e-5,
            1e-5,
        );
        let idx: Vec<f32> = rand_vec(&mut r, rows, 0.0, k as f32)
            .into_iter()
            .map(|v| v.floor().min(k as f32 - 1.0))
            .collect();
        let ac = cpu::one_hot(&CpuTensor::from_f32(&[rows], &idx), k);
        let a = g.upload("action", &[rows, k], &ac.to_f32()).expect("a");
        let lp = ops::categorical_log_prob(&l, &a, 0.01).expect("log_prob");
        assert_close(
            "log_prob",
            &read(&lp),
            &cpu::categorical_log_prob(&lc, &ac, 0.01),
            1e-5,
            1e-5,
        );
        if rows > 257 {
            continue;
        }
        let w = cpu_rand(&mut r, &[rows], -1.0, 1.0);
        let got = gpu_grad(&g, &l, &w, |l| {
            ops::categorical_entropy(l, 0.01).expect("entropy")
        });
        let want = cpu::through_unimix(&lc, 0.01, |row, p| {
            p.iter().map(|pi| -w.data[row] * (pi.ln() + 1.0)).collect()
        });
        assert_close("entropy grad", &got, &want, 1e-6, 1e-4);
        if rows <= 3 {
            check_fd("entropy", &lc, &want, |x| {
                dot(&cpu::categorical_entropy(x, 0.01), &w)
            });
        }
        // A fresh leaf: gradients accumulate into a parameter across backward passes.
        let l = g.param("logits", &[rows, k], &lc.to_f32()).expect("l");
        let got = gpu_grad(&g, &l, &w, |l| {
            ops::categorical_log_prob(l, &a, 0.01).expect("lp")
        });
        let want = cpu::through_unimix(&lc, 0.01, |row, p| {
            p.iter()
                .enumerate()
                .map(|(j, pj)| w.data[row] * ac.data[row * k + j] / pj)
                .collect()
        });
        assert_close("log_prob grad", &got, &want, 1e-6, 1e-4);
        if rows <= 3 {
            check_fd("log_prob", &lc, &want, |x| {
                dot(&cpu::categorical_log_prob(x, &ac, 0.01), &w)
            });
        }
    }
}
