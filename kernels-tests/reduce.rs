//! Sum, mean, max along an axis: GPU vs CPU, backward vs CPU, finite differences.
//! Tolerance: a sum of L values in [−1, 1] in f32: 1e-6·(1 + L/16) absolute; max is exact.

mod common;
use common::*;
use emerald_wgpu::cpu;
use emerald_wgpu::engine::ops::{self, ReduceOp};

const OPS: [ReduceOp; 3] = [ReduceOp::Sum, ReduceOp::Mean, ReduceOp::Max];

fn shapes() -> Vec<Vec<usize>> {
    vec![
        vec![1],
        vec![3],
        vec![17, 3],
        vec![3, 257],
        vec![2, 17, 3],
        vec![5, 1, 7, 2],
    ]
}

#[test]
fn reduce_forward_matches_cpu_on_every_axis() {
    let Some(g) = gpu() else { return };
    let mut r = rng(20);
    let mut all = shapes();
    all.push(vec![1 << 20]);
    all.push(vec![1024, 1025]);
    for s in all {
        for axis in 0..s.len() {
            for op in OPS {
                for keepdim in [false, true] {
                    let (x, xc) = pair(&g, &mut r, &s, -1.0, 1.0);
                    let y = ops::reduce(&x, axis, op, keepdim).expect("reduce");
                    let want = cpu::reduce(&xc, axis, op, keepdim);
                    assert_eq!(y.shape(), want.shape.as_slice());
                    let tol = 1e-6 * (1.0 + s[axis] as f64 / 16.0);
                    assert_close(
                        &format!("{op:?} {s:?} axis {axis}"),
                        &read(&y),
                        &want,
                        tol,
                        1e-6,
                    );
                }
            }
        }
    }
}

#[test]
fn reduce_backward_matches_cpu_and_finite_differences() {
    let Some(g) = gpu() else { return };
    let mut r = rng(21);
    for s in shapes() {
        for axis in 0..s.len() {
            for op in OPS {
                let (x, xc) = param_pair(&g, &mut r, &s, -1.0, 1.0);
                let want_shape = cpu::reduce(&xc, axis, op, false).shape;
                let w = cpu_rand(&mut r, &want_shape, -1.0, 1.0);
                let want = cpu::reduce_backward(&xc, axis, op, &w);
                let got = gpu_grad(&g, &x, &w, |x| {
                    ops::reduce(x, axis, op, false).expect("reduce")
                });
                assert_close(
                    &format!("d{op:?} {s:?} axis {axis}"),
                    &got,
                    &want,
                    1e-6,
                    1e-6,
                );
                check_fd(&format!("{op:?} {s:?}"), &xc, &want, |x| {
                    dot(&cpu::reduce(x, axis, op, false), &w)
                });
            }
        }
    }
}

#[test]
fn bad_axis_is_an_error() {
    let Some(g) = gpu() else { return };
    let x = g.zeros(&[2, 3]).expect("x");
    let e = x.sum(2, false).expect_err("axis 2 of rank 2");
    assert!(e.to_string().contains("axis 2 is out of range"), "{e}");
}
