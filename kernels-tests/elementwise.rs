//! Unary, scalar, binary (broadcasting) and select ops: GPU vs CPU forward, GPU backward vs
//! CPU backward, CPU backward vs finite differences.
//!
//! Tolerances: inputs are exact f32 values, so the GPU's only error is f32 rounding of one
//! op: exact ops (add, relu, abs, …) within 1e-6 relative; transcendental functions
//! (exp, log, tanh, sigmoid, pow) within 2e-5 relative + 1e-6 absolute, which covers the few
//! ulp llvmpipe's and drivers' approximations differ by. Gradients add one more op.

mod common;
use common::*;
use emerald_wgpu::cpu::{self, CpuTensor};
use emerald_wgpu::engine::ops::{self, BinaryOp, UnaryOp};

const UNARY: [(UnaryOp, f32, f32); 17] = [
    (UnaryOp::Exp, -3.0, 3.0),
    (UnaryOp::Log, 0.1, 3.0),
    (UnaryOp::Tanh, -3.0, 3.0),
    (UnaryOp::Sigmoid, -6.0, 6.0),
    (UnaryOp::Relu, -3.0, 3.0),
    (UnaryOp::Silu, -4.0, 4.0),
    (UnaryOp::Square, -3.0, 3.0),
    (UnaryOp::Sqrt, 0.1, 3.0),
    (UnaryOp::Abs, -3.0, 3.0),
    (UnaryOp::Sign, -3.0, 3.0),
    (UnaryOp::Affine(-1.5, 0.25), -3.0, 3.0),
    (UnaryOp::Clamp(-0.5, 1.0), -3.0, 3.0),
    (UnaryOp::Powf(1.7), 0.1, 3.0),
    (UnaryOp::Recip, 0.2, 3.0),
    (UnaryOp::Softplus, -30.0, 30.0),
    (UnaryOp::Symlog, -50.0, 50.0),
    (UnaryOp::Symexp, -5.0, 5.0),
];

#[test]
fn unary_forward_matches_cpu_on_awkward_and_large_sizes() {
    let Some(g) = gpu() else { return };
    let mut r = rng(1);
    for (op, lo, hi) in UNARY {
        for n in AWKWARD.into_iter().chain([LARGE]) {
            let (x, xc) = pair(&g, &mut r, &[n], lo, hi);
            let y = ops::unary(&x, op).expect("unary");
            assert_close(
                &format!("{op:?} n={n}"),
                &read(&y),
                &cpu::unary(&xc, op),
                1e-6,
                2e-5,
            );
        }
    }
}

#[test]
fn unary_backward_matches_cpu_and_finite_differences() {
    let Some(g) = gpu() else { return };
    let mut r = rng(2);
    for (op, lo, hi) in UNARY {
        for shape in [vec![1], vec![3, 17], vec![257]] {
            let (x, xc) = param_pair(&g, &mut r, &shape, lo, hi);
            let w = cpu_rand(&mut r, &shape, -1.0, 1.0);
            let want = cpu::unary_backward(&xc, &w, op);
            let got = gpu_grad(&g, &x, &w, |x| ops::unary(x, op).expect("unary"));
            assert_close(&format!("d{op:?} {shape:?}"), &got, &want, 1e-6, 2e-5);
            check_fd(&format!("{op:?}"), &xc, &want, |x| {
                dot(&cpu::unary(x, op), &w)
            });
        }
    }
}

const BINARY: [BinaryOp; 6] = [
    BinaryOp::Add,
    BinaryOp::Sub,
    BinaryOp::Mul,
    BinaryOp::Div,
    BinaryOp::Maximum,
    BinaryOp::Minimum,
];

/// (a, b) shape pairs: equal, scalar-like, row/column broadcast, leading-dimension broadcast.
fn binary_shapes() -> Vec<(Vec<usize>, Vec<usize>)> {
    vec![
        (vec![1], vec![1]),
        (vec![3], vec![3]),
        (vec![17, 3], vec![1]),
        (vec![17, 3], vec![3]),
        (vec![3, 1, 5], vec![1, 17, 5]),
        (vec![257], vec![2, 3, 257]),
        (vec![2, 1, 3, 1, 2, 1, 3], vec![1, 2, 1, 3, 1, 2, 1]),
        // Rank 8 with nothing to merge: every dimension of the index split is used.
        (vec![2, 1, 2, 1, 2, 1, 2, 1], vec![1, 3, 1, 3, 1, 3, 1, 3]),
    ]
}

#[test]
fn binary_forward_matches_cpu_with_broadcasting() {
    let Some(g) = gpu() else { return };
    let mut r = rng(3);
    for op in BINARY {
        let mut shapes = binary_shapes();
        shapes.push((vec![LARGE], vec![LARGE]));
        shapes.push((vec![1024, 1025], vec![1025]));
        for (sa, sb) in shapes {
            let (a, ac) = pair(&g, &mut r, &sa, -2.0, 2.0);
            // Divisors kept away from 0.
            let (b, bc) = pair(&g, &mut r, &sb, 0.5, 2.0);
            let y = ops::binary(&a, &b, op).expect("binary");
            let want = cpu::binary(&ac, &bc, op);
            assert_eq!(y.shape(), want.shape.as_slice());
            assert_close(
                &format!("{op:?} {sa:?} {sb:?}"),
                &read(&y),
                &want,
                1e-6,
                1e-6,
            );
        }
    }
}

#[test]
fn binary_backward_reduces_broadcast_dimensions_like_cpu() {
    let Some(g) = gpu() else { return };
    let mut r = rng(4);
    for op in BINARY {
        for (sa, sb) in binary_shapes() {
            let (a, ac) = param_pair(&g, &mut r, &sa, -2.0, 2.0);
            let (b, bc) = param_pair(&g, &mut r, &sb, 0.5, 2.0);
            let out = cpu::broadcast_shape(&sa, &sb);
            let w = cpu_rand(&mut r, &out, -1.0, 1.0);
            let (da, db) = cpu::binary_backward(&ac, &bc, &w, op);
            let tape = g.tape().expect("tape");
            let y = ops::binary(&a, &b, op).expect("binary");
            let wt = g.upload("w", &out, &w.to_f32()).expect("w");
            let loss = ops::sum_all(&y.mul(&wt).expect("mul")).expect("sum");
            tape.backward(&loss).expect("backward");
            let what = format!("{op:?} {sa:?} {sb:?}");
            assert_close(
                &format!("da {what}"),
                &read(&a.grad().expect("da")),
                &da,
                1e-5,
                1e-5,
            );
            assert_close(
                &format!("db {what}"),
                &read(&b.grad().expect("db")),
                &db,
                1e-5,
                1e-5,
            );
            if sa.iter().product::<usize>() <= 64
                && op != BinaryOp::Maximum
                && op != BinaryOp::Minimum
            {
                check_fd(&format!("{what} a"), &ac, &da, |x| {
                    dot(&cpu::binary(x, &bc, op), &w)
                });
                check_fd(&format!("{what} b"), &bc, &db, |x| {
                    dot(&cpu::binary(&ac, x, op), &w)
                });
            }
        }
    }
}

#[test]
fn maximum_and_minimum_backward_match_finite_differences_away_from_ties() {
    let mut r = rng(5);
    for op in [BinaryOp::Maximum, BinaryOp::Minimum] {
        let ac = cpu_rand(&mut r, &[3, 17], -2.0, 2.0);
        let bc = cpu_rand(&mut r, &[17], -2.0, 2.0);
        let w = cpu_rand(&mut r, &[3, 17], -1.0, 1.0);
        let (da, db) = cpu::binary_backward(&ac, &bc, &w, op);
        check_fd("max a", &ac, &da, |x| dot(&cpu::binary(x, &bc, op), &w));
        check_fd("max b", &bc, &db, |x| dot(&cpu::binary(&ac, x, op), &w));
    }
}

#[test]
fn select_forward_and_backward_match_cpu() {
    let Some(g) = gpu() else { return };
    let mut r = rng(6);
    for (sc, sa, sb) in [
        (vec![1], vec![1], vec![1]),
        (vec![17, 3], vec![17, 3], vec![17, 3]),
        (vec![17, 1], vec![3], vec![17, 3]),
        (vec![257], vec![2, 257], vec![1]),
        (
            vec![2, 1, 3, 1, 2, 1],
            vec![1, 2, 1, 3, 1, 2],
            vec![2, 2, 3, 3, 2, 2],
        ),
    ] {
        let cv: Vec<f32> = rand_vec(&mut r, sc.iter().product(), 0.0, 1.0)
            .into_iter()
            .map(|u| if u < 0.5 { 0.0 } else { 1.0 })
            .collect();
        let c = g.upload("cond", &sc, &cv).expect("cond");
        let cc = CpuTensor::from_f32(&sc, &cv);
        let (a, ac) = param_pair(&g, &mut r, &sa, -2.0, 2.0);
        let (b, bc) = param_pair(&g, &mut r, &sb, -2.0, 2.0);
        let want = cpu::where_select(&cc, &ac, &bc);
        let tape = g.tape().expect("tape");
        let y = ops::where_select(&c, &a, &b).expect("where");
        assert_close("where", &read(&y), &want, 0.0, 0.0);
        let w = cpu_rand(&mut r, &want.shape, -1.0, 1.0);
        let wt = g.upload("w", &w.shape, &w.to_f32()).expect("w");
        let loss = ops::sum_all(&y.mul(&wt).expect("mul")).expect("sum");
        tape.backward(&loss).expect("backward");
        let (da, db) = cpu::where_backward(&cc, &sa, &sb, &w);
        assert_close("where da", &read(&a.grad().expect("da")), &da, 1e-6, 1e-6);
        assert_close("where db", &read(&b.grad().expect("db")), &db, 1e-6, 1e-6);
        check_fd("where a", &ac, &da, |x| {
            dot(&cpu::where_select(&cc, x, &bc), &w)
        });
    }
}

/// `accumulate_into` (the tape's in-place gradient sum where a gradient lies in its
/// accumulator's buffer): dst += src over awkward sizes, then x += x, one buffer bound once
/// as the source (copied first) and once as the destination. Exact f32 additions.
#[test]
fn accumulate_into_adds_in_place_even_into_its_own_buffer() {
    let Some(g) = gpu() else { return };
    let mut r = rng(7);
    for n in AWKWARD.into_iter().chain([LARGE]) {
        let (dst, dc) = pair(&g, &mut r, &[n], -2.0, 2.0);
        let (src, sc) = pair(&g, &mut r, &[n], -2.0, 2.0);
        ops::accumulate_into(&dst, &src).expect("accumulate");
        let want = cpu::binary(&dc, &sc, BinaryOp::Add);
        assert_close(&format!("dst += src, n={n}"), &read(&dst), &want, 0.0, 1e-7);
        let again = dst.reshape(&[n]).expect("view");
        ops::accumulate_into(&dst, &again).expect("accumulate itself");
        let twice = cpu::binary(&want, &want, BinaryOp::Add);
        assert_close(&format!("x += x, n={n}"), &read(&dst), &twice, 0.0, 1e-7);
    }
}

#[test]
fn shape_errors_are_clear_not_panics() {
    let Some(g) = gpu() else { return };
    let a = g.zeros(&[2, 3]).expect("a");
    let b = g.zeros(&[4]).expect("b");
    let e = ops::add(&a, &b).expect_err("mismatched shapes must fail");
    let msg = e.to_string();
    assert!(
        msg.contains("[2, 3]") && msg.contains("[4]") && msg.contains("broadcast"),
        "{msg}"
    );
    let e = g
        .upload("x", &[2, 2], &[1.0; 3])
        .expect_err("wrong length must fail");
    assert!(e.to_string().contains("holds 4 values but 3"), "{e}");
    let e = ops::unary(&a, UnaryOp::Clamp(1.0, 0.0)).expect_err("bad clamp");
    assert!(e.to_string().contains("lower bound"), "{e}");
}
