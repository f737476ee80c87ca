//! Affine layer norm, eps 1e-3 and 1e-6 (the model's two). Tolerance: mean, variance and
//! rsqrt over a row in f32 of values of scale ~2: 2e-5 absolute + 1e-5 relative; gradients
//! sum over rows too, so up to 1e-4 absolute for dγ/dβ. dx scales with rstd: rows of very
//! small variance (likely among thousands of 3-column rows) amplify rounding, so the case
//! with more rows than one loop chunk uses 16 columns.
//!
//! `layer_norm_silu` against the composition of the two CPU references (same tolerances:
//! SiLU and its derivative are within 1.1 in slope, so they add no error of their own), and
//! bit for bit against the two GPU ops it fuses.

mod common;
use common::*;
use emerald_wgpu::cpu;
use emerald_wgpu::engine::ops::{self, UnaryOp};

#[test]
fn layer_norm_matches_cpu_forward_and_backward() {
    let Some(g) = gpu() else { return };
    let mut r = rng(40);
    for (rows, cols) in [
        (1, 1),
        (1, 3),
        (17, 3),
        (3, 257),
        (5, 17),
        (1024, 96),
        (16500, 16),
    ] {
        for eps in [1e-3f32, 1e-6] {
            let s = [rows, cols];
            let (x, xc) = param_pair(&g, &mut r, &s, -2.0, 2.0);
            let (gm, gc) = param_pair(&g, &mut r, &[cols], 0.5, 1.5);
            let (bt, bc) = param_pair(&g, &mut r, &[cols], -0.5, 0.5);
            let w = cpu_rand(&mut r, &s, -1.0, 1.0);
            let tape = g.tape().expect("tape");
            let y = ops::layer_norm(&x, &gm, &bt, eps).expect("ln");
            let want = cpu::layer_norm(&xc, &gc, &bc, eps as f64);
            assert_close(&format!("ln {s:?} eps {eps}"), &read(&y), &want, 2e-5, 1e-5);
            let wt = g.upload("w", &s, &w.to_f32()).expect("w");
            tape.backward(&ops::sum_all(&y.mul(&wt).expect("m")).expect("s"))
                .expect("backward");
            let (dx, dg, db) = cpu::layer_norm_backward(&xc, &gc, &w, eps as f64);
            let big = 1e-5 * (1.0 + rows as f64 / 16.0);
            if cols > 1 {
                // With one column x̂ is 0/√eps: the gradient is ill-conditioned by design.
                assert_close("ln dx", &read(&x.grad().expect("dx")), &dx, 1e-4, 1e-4);
            }
            assert_close("ln dgamma", &read(&gm.grad().expect("dg")), &dg, big, 1e-5);
            assert_close("ln dbeta", &read(&bt.grad().expect("db")), &db, big, 1e-5);
            if rows * cols <= 64 && cols > 1 {
                check_fd("ln x", &xc, &dx, |x| {
                    dot(&cpu::layer_norm(x, &gc, &bc, eps as f64), &w)
                });
                check_fd("ln gamma", &gc, &dg, |p| {
                    dot(&cpu::layer_norm(&xc, p, &bc, eps as f64), &w)
                });
                check_fd("ln beta", &bc, &db, |p| {
                    dot(&cpu::layer_norm(&xc, &gc, p, eps as f64), &w)
                });
            }
        }
    }
}

#[test]
fn layer_norm_silu_matches_cpu_and_the_unfused_pair_bit_for_bit() {
    let Some(g) = gpu() else { return };
    let mut r = rng(41);
    for (rows, cols) in [
        (1, 1),
        (1, 3),
        (17, 3),
        (3, 257),
        (5, 17),
        (1024, 96),
        (16500, 16),
    ] {
        let eps = 1e-3f32;
        let s = [rows, cols];
        let xc = cpu_rand(&mut r, &s, -2.0, 2.0);
        let gc = cpu_rand(&mut r, &[cols], 0.5, 1.5);
        let bc = cpu_rand(&mut r, &[cols], -0.5, 0.5);
        let w = cpu_rand(&mut r, &s, -1.0, 1.0);
        let wt = g.upload("w", &s, &w.to_f32()).expect("w");
        // Fresh parameters per run: gradients accumulate into a leaf's.
        let run = |fused: bool| {
            let [x, gm, bt] = [("x", &xc), ("gamma", &gc), ("beta", &bc)]
                .map(|(n, c)| g.param(n, &c.shape, &c.to_f32()).expect("param"));
            let tape = g.tape().expect("tape");
            let y = if fused {
                ops::layer_norm_silu(&x, &gm, &bt, eps).expect("ln silu")
            } else {
                ops::layer_norm(&x, &gm, &bt, eps)
                    .expect("ln")
                    .silu()
                    .expect("silu")
            };
            tape.backward(&ops::sum_all(&y.mul(&wt).expect("m")).expect("s"))
                .expect("backward");
            let grads = [&x, &gm, &bt].map(|t| read(&t.grad().expect("grad")));
            (read(&y), grads)
        };
        let (y, [dx, dg, db]) = run(true);
        let (y2, [dx2, dg2, db2]) = run(false);
        let what = format!("ln silu {s:?}");
        assert_eq!(y, y2, "{what}: forward differs from layer_norm + silu");
        assert_eq!(dx, dx2, "{what}: dx differs from the pair's");
        assert_eq!(dg, dg2, "{what}: dgamma differs from the pair's");
        assert_eq!(db, db2, "{what}: dbeta differs from the pair's");
        let f = |x: &cpu::CpuTensor, gm: &cpu::CpuTensor, bt: &cpu::CpuTensor| {
            cpu::unary(&cpu::layer_norm(x, gm, bt, eps as f64), UnaryOp::Silu)
        };
        assert_close(&what, &y, &f(&xc, &gc, &bc), 2e-5, 1e-5);
        let pre = cpu::layer_norm(&xc, &gc, &bc, eps as f64);
        let dpre = cpu::unary_backward(&pre, &w, UnaryOp::Silu);
        let (cdx, cdg, cdb) = cpu::layer_norm_backward(&xc, &gc, &dpre, eps as f64);
        let big = 1e-5 * (1.0 + rows as f64 / 16.0);
        if cols > 1 {
            assert_close("ln silu dx", &dx, &cdx, 1e-4, 1e-4);
        }
        assert_close("ln silu dgamma", &dg, &cdg, big, 1e-5);
        assert_close("ln silu dbeta", &db, &cdb, big, 1e-5);
        if rows * cols <= 64 && cols > 1 {
            check_fd("ln silu x", &xc, &cdx, |x| dot(&f(x, &gc, &bc), &w));
            check_fd("ln silu gamma", &gc, &cdg, |p| dot(&f(&xc, p, &bc), &w));
            check_fd("ln silu beta", &bc, &cdb, |p| dot(&f(&xc, &gc, p), &w));
        }
    }
}

#[test]
fn add_layer_norm_matches_cpu_and_the_unfused_pair_bit_for_bit() {
    let Some(g) = gpu() else { return };
    let mut r = rng(42);
    for (rows, cols) in [
        (1, 1),
        (1, 3),
        (17, 3),
        (3, 257),
        (5, 17),
        (1024, 96),
        (16500, 16),
    ] {
        let eps = 1e-6f32;
        let s = [rows, cols];
        let xc = cpu_rand(&mut r, &s, -1.0, 1.0);
        let rc = cpu_rand(&mut r, &s, -1.0, 1.0);
        let gc = cpu_rand(&mut r, &[cols], 0.5, 1.5);
        let bc = cpu_rand(&mut r, &[cols], -0.5, 0.5);
        let w = cpu_rand(&mut r, &s, -1.0, 1.0);
        let wt = g.upload("w", &s, &w.to_f32()).expect("w");
        let run = |fused: bool| {
            let [x, res, gm, bt] = [("x", &xc), ("r", &rc), ("gamma", &gc), ("beta", &bc)]
                .map(|(n, c)| g.param(n, &c.shape, &c.to_f32()).expect("param"));
            let tape = g.tape().expect("tape");
            let y = if fused {
                ops::add_layer_norm(&x, &res, &gm, &bt, eps).expect("add ln")
            } else {
                ops::layer_norm(&x.add(&res).expect("add"), &gm, &bt, eps).expect("ln")
            };
            tape.backward(&ops::sum_all(&y.mul(&wt).expect("m")).expect("s"))
                .expect("backward");
            let grads = [&x, &res, &gm, &bt].map(|t| read(&t.grad().expect("grad")));
            (read(&y), grads)
        };
        let (y, grads) = run(true);
        let (y2, grads2) = run(false);
        let what = format!("add ln {s:?}");
        assert_eq!(y, y2, "{what}: forward differs from add + layer_norm");
        for (i, name) in ["dx", "dr", "dgamma", "dbeta"].iter().enumerate() {
            assert_eq!(
                grads[i], grads2[i],
                "{what}: {name} differs from the pair's"
            );
        }
        let sum = cpu::binary(&xc, &rc, ops::BinaryOp::Add);
        let f = |x: &cpu::CpuTensor, res: &cpu::CpuTensor| {
            cpu::layer_norm(
                &cpu::binary(x, res, ops::BinaryOp::Add),
                &gc,
                &bc,
                eps as f64,
            )
        };
        assert_close(&what, &y, &f(&xc, &rc), 2e-5, 1e-5);
        let (cdx, cdg, cdb) = cpu::layer_norm_backward(&sum, &gc, &w, eps as f64);
        let big = 1e-5 * (1.0 + rows as f64 / 16.0);
        if cols > 1 {
            assert_close("add ln dx", &grads[0], &cdx, 1e-4, 1e-4);
            assert_close("add ln dr", &grads[1], &cdx, 1e-4, 1e-4);
        }
        assert_close("add ln dgamma", &grads[2], &cdg, big, 1e-5);
        assert_close("add ln dbeta", &grads[3], &cdb, big, 1e-5);
        if rows * cols <= 64 && cols > 1 {
            check_fd("add ln x", &xc, &cdx, |x| dot(&f(x, &rc), &w));
            check_fd("add ln r", &rc, &cdx, |res| dot(&f(&xc, res), &w));
        }
    }
}

#[test]
fn layer_norm_rejects_mismatched_parameters() {
    let Some(g) = gpu() else { return };
    let x = g.zeros(&[4, 8]).expect("x");
    let gm = g.zeros(&[7]).expect("g");
    let e = ops::layer_norm(&x, &gm, &gm, 1e-3).expect_err("mismatch");
    assert!(e.to_string().contains("shape [8]"), "{e}");
    let e = ops::add_layer_norm(&x, &gm, &gm, &gm, 1e-3).expect_err("residual");
    assert!(e.to_string().contains("one shape"), "{e}");
}
