//! Compositions for the heads and the MaskGIT predictor: bidirectional multi-head attention,
//! the Bernoulli NLL with logits, the symexp twohot prediction. GPU vs CPU, and the GPU
//! gradients (through the composed kernels) vs central finite differences of the CPU forward.
//! Tolerances: attention 1e-5 + 1e-4 relative (as the fused attention); the others are a few
//! f32 ops: 1e-5 + 1e-5 relative; gradients vs finite differences 1e-4 (f32 backward vs f64).

mod common;
use common::*;
use emerald_wgpu::cpu::{self, CpuTensor};
use emerald_wgpu::engine::ops::{self, BinaryOp, UnaryOp};

fn fd_close(what: &str, got: &[f32], x: &CpuTensor, f: impl Fn(&CpuTensor) -> f64) {
    let num = finite_diff(x, 1e-5, f);
    assert_close(what, got, &num, 1e-4, 1e-3);
}

#[test]
fn multi_head_attention_matches_cpu_and_finite_differences() {
    let Some(g) = gpu() else { return };
    let mut r = rng(150);
    for (b, t, s, heads, d) in [
        (1, 1, 1, 1, 1),
        (2, 3, 5, 2, 3),
        (3, 16, 16, 8, 4),
        (2, 16, 16, 8, 32),
    ] {
        let (q, qc) = param_pair(&g, &mut r, &[b, t, heads * d], -1.0, 1.0);
        let (k, kc) = param_pair(&g, &mut r, &[b, s, heads * d], -1.0, 1.0);
        let (v, vc) = param_pair(&g, &mut r, &[b, s, heads * d], -1.0, 1.0);
        let want = cpu::multi_head_attention(&qc, &kc, &vc, heads);
        let w = cpu_rand(&mut r, &want.shape, -1.0, 1.0);
        let tape = g.tape().expect("tape");
        let y = ops::multi_head_attention(&q, &k, &v, heads, 0.0, 0, 0).expect("mha");
        assert_close(
            &format!("mha {b} {t} {s} {heads} {d}"),
            &read(&y),
            &want,
            1e-5,
            1e-4,
        );
        let wt = g.upload("w", &w.shape, &w.to_f32()).expect("w");
        tape.backward(&ops::sum_all(&y.mul(&wt).expect("m")).expect("s"))
            .expect("backward");
        if qc.numel() <= 200 {
            fd_close("mha dq", &read(&q.grad().expect("dq")), &qc, |x| {
                dot(&cpu::multi_head_attention(x, &kc, &vc, heads), &w)
            });
            fd_close("mha dk", &read(&k.grad().expect("dk")), &kc, |x| {
                dot(&cpu::multi_head_attention(&qc, x, &vc, heads), &w)
            });
            fd_close("mha dv", &read(&v.grad().expect("dv")), &vc, |x| {
                dot(&cpu::multi_head_attention(&qc, &kc, x, heads), &w)
            });
        }
    }
}

/// Off the tape, with every matmul variant forced: on `shuffle` the per-head products read
/// and write (B, T, H·D) in place (no permutes), elsewhere the permuted path; both equal the
/// CPU. Awkward sizes: T ≠ S, odd head widths, 257 keys, the MaskGIT shape.
#[test]
fn multi_head_attention_off_the_tape_matches_cpu_for_every_variant() {
    let Some(g) = gpu() else { return };
    let mut r = rng(151);
    let variants: Vec<&str> = emerald_wgpu::engine::variants::family("matmul")
        .expect("matmul")
        .variants
        .iter()
        .map(|v| v.name)
        .collect();
    for v in variants {
        // The products' path (the `mha` family's `fused` is tested below).
        g.force_kernels(&format!("matmul={v},mha=matmul"))
            .expect("force");
        off_tape_matches_cpu(
            &g,
            &mut r,
            &format!("matmul={v}"),
            &[
                (1, 1, 1, 1, 1),
                (2, 3, 5, 2, 3),
                (3, 17, 16, 8, 4),
                (1, 5, 257, 3, 7),
                (65, 16, 16, 8, 32),
            ],
        );
    }
}

/// Off-tape attention at each (B, T, S, heads, head width) against the CPU, 1e-5 + 1e-4
/// relative (f32 sums of S and D terms against the f64 reference).
fn off_tape_matches_cpu(
    g: &emerald_wgpu::Gpu,
    r: &mut rand::rngs::StdRng,
    what: &str,
    shapes: &[(usize, usize, usize, usize, usize)],
) {
    for &(b, t, s, heads, d) in shapes {
        let (q, qc) = pair(g, r, &[b, t, heads * d], -1.0, 1.0);
        let (k, kc) = pair(g, r, &[b, s, heads * d], -1.0, 1.0);
        let (vv, vc) = pair(g, r, &[b, s, heads * d], -1.0, 1.0);
        let want = cpu::multi_head_attention(&qc, &kc, &vc, heads);
        let y = g
            .no_grad(|| ops::multi_head_attention(&q, &k, &vv, heads, 0.0, 0, 0))
            .expect("mha");
        assert_close(
            &format!("{what}: mha B{b} T{t} S{s} H{heads} D{d}"),
            &read(&y),
            &want,
            1e-5,
            1e-4,
        );
    }
}

/// Off the tape, with every `mha` variant forced (`fused`: one dispatch, keys shared by
/// shuffles in groups of 8, online softmax): the CPU's values at awkward sizes — T and S
/// not multiples of 8, one key, 257 keys, heads of 1, 7 and 32 (the widest `fused` takes)
/// and 33 (past it: the products) — and the MaskGIT shapes of the learn and paper presets.
/// Tolerance as above: f32 sums of S and D terms against the f64 reference.
#[test]
fn multi_head_attention_off_the_tape_matches_cpu_for_every_mha_variant() {
    let Some(g) = gpu() else { return };
    let mut r = rng(152);
    for v in variant_names("mha") {
        if g.variant_unsupported("mha", v).is_some() {
            eprintln!("mha={v}: not on this adapter");
            continue;
        }
        g.force_kernels(&format!("mha={v}")).expect("force");
        off_tape_matches_cpu(
            &g,
            &mut r,
            &format!("mha={v}"),
            &[
                (1, 1, 1, 1, 1),
                (2, 3, 5, 2, 3),
                (3, 17, 9, 1, 7),
                (1, 5, 257, 3, 7),
                (64, 16, 16, 2, 4),
                (9, 16, 16, 8, 32),
                (2, 9, 17, 2, 33),
            ],
        );
    }
}

#[test]
fn bernoulli_nll_matches_cpu_and_its_gradient_is_sigmoid_minus_target() {
    let Some(g) = gpu() else { return };
    let mut r = rng(151);
    for n in [1usize, 3, 17, 257, 1 << 20] {
        let (l, lc) = param_pair(&g, &mut r, &[n], -20.0, 20.0);
        let cv: Vec<f32> = rand_vec(&mut r, n, 0.0, 1.0)
            .into_iter()
            .map(|u| if u < 0.5 { 0.0 } else { 1.0 })
            .collect();
        let c = g.upload("c", &[n], &cv).expect("c");
        let cc = CpuTensor::from_f32(&[n], &cv);
        let want = cpu::binary(
            &cpu::unary(&lc, UnaryOp::Softplus),
            &cpu::binary(&lc, &cc, BinaryOp::Mul),
            BinaryOp::Sub,
        );
        let y = ops::bernoulli_nll(&l, &c).expect("nll");
        assert_close("bernoulli nll", &read(&y), &want, 1e-5, 1e-5);
        if n <= 257 {
            let ones = CpuTensor::new(&[n], vec![1.0; n]);
            let got = gpu_grad(&g, &l, &ones, |l| ops::bernoulli_nll(l, &c).expect("nll"));
            let sig = cpu::unary(&lc, UnaryOp::Sigmoid);
            assert_close(
                "d nll",
                &got,
                &cpu::binary(&sig, &cc, BinaryOp::Sub),
                1e-6,
                1e-5,
            );
        }
    }
}

#[test]
fn twohot_mean_is_symexp_of_the_expected_bin() {
    let Some(g) = gpu() else { return };
    let mut r = rng(152);
    for rows in [1usize, 3, 17, 1024] {
        let (l, lc) = pair(&g, &mut r, &[rows, 255], -2.0, 2.0);
        let got = read(&ops::twohot_mean(&l).expect("mean"));
        let p = cpu::softmax(&lc, false);
        for (i, &gv) in got.iter().enumerate() {
            let e: f64 = (0..255)
                .map(|k| {
                    p.data[i * 255 + k]
                        * if k == 254 {
                            20.0
                        } else {
                            -20.0 + k as f64 * 40.0 / 254.0
                        }
                })
                .sum();
            let want = if e == 0.0 {
                0.0
            } else {
                e.signum() * (e.abs().exp() - 1.0)
            };
            assert!(
                (gv as f64 - want).abs() <= 1e-4 * (1.0 + want.abs()),
                "row {i}: {gv} vs {want}"
            );
        }
    }
    // Zero logits predict ≈ 0 (up to the rounding of the plain sum).
    let z = g.zeros(&[2, 255]).expect("z");
    assert!(
        read(&ops::twohot_mean(&z).expect("mean"))
            .iter()
            .all(|v| v.abs() < 1e-4)
    );
}
