//! Masked categorical KL with unimix (spec emerald.md §2, §6): GPU vs CPU per-token KL over
//! awkward and large shapes, the one-sided gradients vs the CPU's full-Jacobian gradients and
//! finite differences, and the free-nats loss at each granularity.
//!
//! Tolerance: a K-term sum of p·(ln p − ln q) in f32, with p ≥ mix/K: 1e-5 absolute plus
//! 1e-4 relative (ln of probabilities near 3e-4 carries ~1e-7 relative error each, and the
//! sum cancels); gradients 1e-6 absolute plus 1e-4 relative.

mod common;
use common::*;
use emerald_wgpu::cpu::{self, CpuTensor};
use emerald_wgpu::engine::ops::{self, KlGrad};

fn mask_for(r: &mut rand::rngs::StdRng, n: usize) -> Vec<f32> {
    rand_vec(r, n, 0.0, 1.0)
        .into_iter()
        .map(|u| if u < 0.6 { 1.0 } else { 0.0 })
        .collect()
}

#[test]
fn per_token_kl_matches_cpu_with_and_without_mask() {
    let Some(g) = gpu() else { return };
    let mut r = rng(100);
    for s in [
        vec![1, 32],
        vec![3, 17],
        vec![17, 32],
        vec![257, 32],
        vec![2, 4, 4, 32, 32],
        vec![64, 16, 32, 32],
    ] {
        let (a, ac) = pair(&g, &mut r, &s, -4.0, 4.0);
        let (b, bc) = pair(&g, &mut r, &s, -4.0, 4.0);
        let tokens = &s[..s.len() - 1];
        let n: usize = tokens.iter().product();
        let mv = mask_for(&mut r, n);
        let m = g.upload("mask", tokens, &mv).expect("mask");
        let mc = CpuTensor::from_f32(tokens, &mv);
        let kl = ops::categorical_kl(&a, &b, None, 0.01, KlGrad::B).expect("kl");
        assert_close(
            &format!("kl {s:?}"),
            &read(&kl),
            &cpu::categorical_kl(&ac, &bc, None, 0.01),
            1e-5,
            1e-4,
        );
        let klm = ops::categorical_kl(&a, &b, Some(&m), 0.01, KlGrad::A).expect("kl");
        assert_close(
            &format!("masked kl {s:?}"),
            &read(&klm),
            &cpu::categorical_kl(&ac, &bc, Some(&mc), 0.01),
            1e-5,
            1e-4,
        );
    }
}

#[test]
fn one_sided_gradients_match_cpu_and_finite_differences() {
    let Some(g) = gpu() else { return };
    let mut r = rng(101);
    for s in [vec![1, 32], vec![3, 17], vec![17, 5], vec![4, 4, 32, 32]] {
        for side in [KlGrad::A, KlGrad::B] {
            for masked in [false, true] {
                let (a, ac) = param_pair(&g, &mut r, &s, -3.0, 3.0);
                let (b, bc) = param_pair(&g, &mut r, &s, -3.0, 3.0);
                let tokens = &s[..s.len() - 1];
                let n: usize = tokens.iter().product();
                let mv = mask_for(&mut r, n);
                let m = g.upload("mask", tokens, &mv).expect("mask");
                let mc = CpuTensor::from_f32(tokens, &mv);
                let (mg, mcpu) = if masked {
                    (Some(&m), Some(&mc))
                } else {
                    (None, None)
                };
                let w = cpu_rand(&mut r, tokens, -1.0, 1.0);
                let tape = g.tape().expect("tape");
                let kl = ops::categorical_kl(&a, &b, mg, 0.01, side).expect("kl");
                let wt = g.upload("w", tokens, &w.to_f32()).expect("w");
                tape.backward(&ops::sum_all(&kl.mul(&wt).expect("m")).expect("s"))
                    .expect("backward");
                let to_a = side == KlGrad::A;
                let want = cpu::categorical_kl_backward(&ac, &bc, mcpu, 0.01, &w, to_a);
                let (got, other) = if to_a {
                    (a.grad(), b.grad())
                } else {
                    (b.grad(), a.grad())
                };
                let what = format!("{s:?} {side:?} masked={masked}");
                assert_close(
                    &format!("grad {what}"),
                    &read(&got.expect("gradient")),
                    &want,
                    1e-6,
                    1e-4,
                );
                assert!(
                    other.is_none(),
                    "{what}: the stop-gradient side received a gradient"
                );
                if n <= 17 {
                    let x = if to_a { &ac } else { &bc };
                    check_fd(&what, x, &want, |x| {
                        let kl = if to_a {
                            cpu::categorical_kl(x, &bc, mcpu, 0.01)
                        } else {
                            cpu::categorical_kl(&ac, x, mcpu, 0.01)
                        };
                        dot(&kl, &w)
                    });
                }
            }
        }
    }
}

#[test]
fn free_nats_loss_at_each_granularity_matches_cpu() {
    let Some(g) = gpu() else { return };
    let mut r = rng(102);
    let s = [3, 4, 4, 32, 32];
    let (a, ac) = param_pair(&g, &mut r, &s, -2.0, 2.0);
    let (b, bc) = param_pair(&g, &mut r, &s, -2.0, 2.0);
    let per_token = cpu::categorical_kl(&ac, &bc, None, 0.01);
    for group in [1usize, 32, 512] {
        for free in [0.0f32, 1.0, 20.0] {
            let loss = ops::kl_loss(&a, &b, None, 0.01, KlGrad::B, free, group).expect("loss");
            let sums: Vec<f64> = per_token
                .data
                .chunks(group)
                .map(|c| c.iter().sum::<f64>().max(free as f64))
                .collect();
            let want = sums.iter().sum::<f64>() / sums.len() as f64;
            let got = loss.item().expect("item") as f64;
            assert!(
                (got - want).abs() <= 1e-4 * (1.0 + want.abs()),
                "group {group} free {free}: {got} vs {want}"
            );
        }
    }
    // Under the clip no gradient flows.
    let tape = g.tape().expect("tape");
    let loss = ops::kl_loss(&a, &b, None, 0.01, KlGrad::B, 1e6, 512).expect("loss");
    tape.backward(&loss).expect("backward");
    assert!(read(&b.grad().expect("grad")).iter().all(|&v| v == 0.0));
    assert!(
        ops::kl_loss(&a, &b, None, 0.01, KlGrad::B, 1.0, 7).is_err(),
        "1536 tokens do not split by 7"
    );
}
