//! Reshape, permute, slice, split, concat, broadcast: exact copies, so tolerance 0.

mod common;
use common::*;
use emerald_wgpu::cpu::{self, CpuTensor};
use emerald_wgpu::engine::ops;

#[test]
fn permute_matches_cpu_forward_and_backward() {
    let Some(g) = gpu() else { return };
    let mut r = rng(50);
    for (s, perm) in [
        (vec![1], vec![0]),
        (vec![3, 17], vec![1, 0]),
        (vec![2, 3, 5], vec![2, 0, 1]),
        (vec![4, 1, 3, 257], vec![3, 1, 0, 2]),
        (vec![1024, 1025], vec![1, 0]),
    ] {
        let (x, xc) = param_pair(&g, &mut r, &s, -1.0, 1.0);
        let want = cpu::permute(&xc, &perm);
        assert_close(
            &format!("permute {s:?} {perm:?}"),
            &read(&ops::permute(&x, &perm).expect("p")),
            &want,
            0.0,
            0.0,
        );
        let w = cpu_rand(&mut r, &want.shape, -1.0, 1.0);
        let mut inv = vec![0; perm.len()];
        for (d, &p) in perm.iter().enumerate() {
            inv[p] = d;
        }
        let got = gpu_grad(&g, &x, &w, |x| ops::permute(x, &perm).expect("p"));
        assert_close("permute grad", &got, &cpu::permute(&w, &inv), 0.0, 0.0);
    }
    let x = g.zeros(&[2, 3]).expect("x");
    assert!(ops::permute(&x, &[0, 0]).is_err());
}

#[test]
fn slice_split_and_concat_match_cpu_forward_and_backward() {
    let Some(g) = gpu() else { return };
    let mut r = rng(51);
    for (s, axis, start, len) in [
        (vec![5], 0, 1, 3),
        (vec![17, 3], 0, 16, 1),
        (vec![17, 3], 1, 1, 2),
        (vec![3, 257, 2], 1, 100, 157),
        (vec![1, 4, 5], 2, 0, 5),
    ] {
        let (x, xc) = param_pair(&g, &mut r, &s, -1.0, 1.0);
        let want = cpu::slice(&xc, axis, start, len);
        let w = cpu_rand(&mut r, &want.shape, -1.0, 1.0);
        let y = ops::slice(&x, axis, start, len).expect("slice");
        assert_close(
            &format!("slice {s:?} {axis} {start} {len}"),
            &read(&y),
            &want,
            0.0,
            0.0,
        );
        let got = gpu_grad(&g, &x, &w, |x| {
            ops::slice(x, axis, start, len).expect("slice")
        });
        assert_close(
            "slice grad",
            &got,
            &cpu::slice_backward(&s, axis, start, &w),
            0.0,
            0.0,
        );
    }
    for (shapes, axis) in [
        (vec![vec![1], vec![3]], 0),
        (vec![vec![17, 3], vec![17, 1], vec![17, 5]], 1),
        (vec![vec![2, 3, 4], vec![5, 3, 4]], 0),
        (vec![vec![2, 257, 3], vec![2, 1, 3]], 1),
    ] {
        let pairs: Vec<_> = shapes
            .iter()
            .map(|s| param_pair(&g, &mut r, s, -1.0, 1.0))
            .collect();
        let ts: Vec<&emerald_wgpu::Tensor> = pairs.iter().map(|p| &p.0).collect();
        let cs: Vec<&CpuTensor> = pairs.iter().map(|p| &p.1).collect();
        let want = cpu::concat(&cs, axis);
        let tape = g.tape().expect("tape");
        let y = ops::concat(&ts, axis).expect("concat");
        assert_close(&format!("concat {shapes:?}"), &read(&y), &want, 0.0, 0.0);
        let w = cpu_rand(&mut r, &want.shape, -1.0, 1.0);
        let wt = g.upload("w", &w.shape, &w.to_f32()).expect("w");
        tape.backward(&ops::sum_all(&y.mul(&wt).expect("m")).expect("s"))
            .expect("b");
        let mut start = 0;
        for (t, c) in &pairs {
            let want_g = cpu::slice(&w, axis, start, c.shape[axis]);
            assert_close(
                "concat grad",
                &read(&t.grad().expect("grad")),
                &want_g,
                0.0,
                0.0,
            );
            start += c.shape[axis];
        }
        // split undoes concat
        let sizes: Vec<usize> = shapes.iter().map(|s| s[axis]).collect();
        let parts = ops::split(&y, axis, &sizes).expect("split");
        for (p, c) in parts.iter().zip(&cs) {
            assert_close("split", &read(p), c, 0.0, 0.0);
        }
    }
    let x = g.zeros(&[4, 3]).expect("x");
    assert!(
        ops::slice(&x, 0, 3, 2)
            .unwrap_err()
            .to_string()
            .contains("outside axis 0")
    );
    assert!(
        ops::split(&x, 1, &[1, 1])
            .unwrap_err()
            .to_string()
            .contains("do not add up")
    );
    let y = g.zeros(&[4, 2]).expect("y");
    assert!(ops::concat(&[&x, &y], 0).is_err());
}

#[test]
fn reshape_is_a_view_with_gradient_and_checks_sizes() {
    let Some(g) = gpu() else { return };
    let mut r = rng(52);
    let (x, xc) = param_pair(&g, &mut r, &[3, 4], -1.0, 1.0);
    let y = x.reshape(&[2, 6]).expect("reshape");
    assert_eq!(read(&y), xc.to_f32());
    let w = cpu_rand(&mut r, &[2, 6], -1.0, 1.0);
    let got = gpu_grad(&g, &x, &w, |x| x.reshape(&[2, 6]).expect("r"));
    assert_eq!(got, w.to_f32());
    let e = x.reshape(&[5]).expect_err("size mismatch");
    assert!(e.to_string().contains("12 elements"), "{e}");
}

#[test]
fn broadcast_to_matches_cpu_and_sums_its_gradient_back() {
    let Some(g) = gpu() else { return };
    let mut r = rng(53);
    let (x, xc) = param_pair(&g, &mut r, &[3, 1], -1.0, 1.0);
    let zeros = CpuTensor::zeros(&[2, 3, 5]);
    let want = cpu::binary(&zeros, &xc, ops::BinaryOp::Add);
    let y = ops::broadcast_to(&x, &[2, 3, 5]).expect("b");
    assert_close("broadcast_to", &read(&y), &want, 0.0, 0.0);
    let w = cpu_rand(&mut r, &[2, 3, 5], -1.0, 1.0);
    let got = gpu_grad(&g, &x, &w, |x| ops::broadcast_to(x, &[2, 3, 5]).expect("b"));
    let (_, want_g) = cpu::binary_backward(&zeros, &xc, &w, ops::BinaryOp::Add);
    assert_close("broadcast_to grad", &got, &want_g, 1e-6, 1e-6);
}
