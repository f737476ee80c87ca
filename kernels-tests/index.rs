//! Embedding gather and its scatter-add backward, one-hot, argmax. Gathers are exact; the
//! embedding gradient sums up to N values: 1e-6·(1 + N/1000) absolute.

mod common;
use common::*;
use emerald_wgpu::cpu::{self, CpuTensor};
use emerald_wgpu::engine::ops;
use rand::Rng;

fn indices(r: &mut rand::rngs::StdRng, n: usize, v: usize) -> Vec<f32> {
    (0..n).map(|_| r.random_range(0..v) as f32).collect()
}

#[test]
fn embedding_matches_cpu_forward_and_backward() {
    let Some(g) = gpu() else { return };
    let mut r = rng(60);
    for (v, d, idx_shape) in [
        (1, 1, vec![1]),
        (3, 17, vec![5]),
        (17, 3, vec![4, 3]),
        (32, 257, vec![7]),
        (17, 4, vec![20000]),
    ] {
        let (t, tc) = param_pair(&g, &mut r, &[v, d], -1.0, 1.0);
        let n: usize = idx_shape.iter().product();
        let iv = indices(&mut r, n, v);
        let i = g.upload("idx", &idx_shape, &iv).expect("idx");
        let ic = CpuTensor::from_f32(&idx_shape, &iv);
        let want = cpu::embedding(&tc, &ic);
        assert_close(
            "embedding",
            &read(&ops::embedding(&t, &i).expect("e")),
            &want,
            0.0,
            0.0,
        );
        let w = cpu_rand(&mut r, &want.shape, -1.0, 1.0);
        let got = gpu_grad(&g, &t, &w, |t| ops::embedding(t, &i).expect("e"));
        let want_g = cpu::embedding_backward(&[v, d], &ic, &w);
        assert_close(
            &format!("embedding grad v={v} n={n}"),
            &got,
            &want_g,
            1e-6 * (1.0 + n as f64 / 1000.0),
            1e-6,
        );
        if v * d <= 64 && n <= 16 {
            check_fd("embedding", &tc, &want_g, |t| {
                dot(&cpu::embedding(t, &ic), &w)
            });
        }
    }
}

#[test]
fn out_of_range_indices_give_nan_rows_and_zero_one_hots() {
    let Some(g) = gpu() else { return };
    let t = g
        .upload("table", &[2, 2], &[1.0, 2.0, 3.0, 4.0])
        .expect("t");
    let i = g.upload("idx", &[4], &[1.0, 2.0, -1.0, 0.5]).expect("i");
    let y = read(&ops::embedding(&t, &i).expect("e"));
    assert_eq!(&y[..2], &[3.0, 4.0]);
    assert!(y[2..].iter().all(|v| v.is_nan()), "{y:?}");
    let h = read(&ops::one_hot(&i, 2).expect("h"));
    assert_eq!(h, vec![0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
}

#[test]
fn one_hot_and_argmax_match_cpu() {
    let Some(g) = gpu() else { return };
    let mut r = rng(61);
    for (n, c) in [(1, 1), (3, 17), (17, 3), (257, 32), (4096, 17)] {
        let iv = indices(&mut r, n, c);
        let i = g.upload("idx", &[n], &iv).expect("i");
        let ic = CpuTensor::from_f32(&[n], &iv);
        let h = ops::one_hot(&i, c).expect("h");
        assert_close("one_hot", &read(&h), &cpu::one_hot(&ic, c), 0.0, 0.0);
        let (x, xc) = pair(&g, &mut r, &[n, c], -1.0, 1.0);
        assert_close(
            "argmax",
            &read(&ops::argmax(&x).expect("a")),
            &cpu::argmax(&xc),
            0.0,
            0.0,
        );
        // argmax of a one-hot recovers the index
        assert_eq!(read(&ops::argmax(&h).expect("a")), iv);
    }
}

/// `embedding_sum` (no gradient: imagination's MaskGIT input layer) against the CPU: sums of
/// G rows in f32 against f64, 1e-5·(1 + G/8) absolute; G = 1, 3, 17, 32 (the model's, the
/// last that unrolls) and 33; out-of-range indices give NaN; refused on the tape.
#[test]
fn embedding_sum_matches_cpu_and_refuses_the_tape() {
    let Some(g) = gpu() else { return };
    let mut r = rng(61);
    for (groups, v, d, lead) in [
        (1, 1, 1, vec![1]),
        (3, 5, 17, vec![2, 3]),
        (17, 3, 4, vec![257]),
        (32, 33, 256, vec![4, 16]),
        (33, 4, 3, vec![5]),
    ] {
        let (t, tc) = pair(&g, &mut r, &[groups, v, d], -1.0, 1.0);
        let rows: usize = lead.iter().product();
        let mut is = lead.clone();
        is.push(groups);
        let mut bs = lead.clone();
        bs.push(d);
        let iv = indices(&mut r, rows * groups, v);
        let i = g.upload("idx", &is, &iv).expect("idx");
        let (b, bc) = pair(&g, &mut r, &bs, -1.0, 1.0);
        let want = cpu::embedding_sum(&tc, &CpuTensor::from_f32(&is, &iv), &bc);
        let got = ops::embedding_sum(&t, &i, &b).expect("embedding_sum");
        assert_eq!(got.shape(), bs.as_slice());
        let what = format!("embedding_sum G{groups} V{v} D{d} {lead:?}");
        assert_close(
            &what,
            &read(&got),
            &want,
            1e-5 * (1.0 + groups as f64 / 8.0),
            1e-6,
        );
    }
    let t = g.zeros(&[2, 3, 4]).expect("t");
    let b = g.zeros(&[1, 4]).expect("b");
    let i = g.upload("idx", &[1, 2], &[1.0, 3.0]).expect("idx");
    let y = read(&ops::embedding_sum(&t, &i, &b).expect("sum"));
    assert!(y.iter().all(|x| x.is_nan()), "index 3 of 3 rows: {y:?}");
    let bad = g.upload("idx", &[1, 3], &[0.0, 0.0, 0.0]).expect("idx");
    let e = ops::embedding_sum(&t, &bad, &b).expect_err("3 indices for 2 groups");
    assert!(e.to_string().contains("(G, V, D)"), "{e}");
    let (tp, _) = param_pair(&g, &mut r, &[2, 3, 4], -1.0, 1.0);
    let _tape = g.tape().expect("tape");
    let e = ops::embedding_sum(&tp, &i, &b).expect_err("on the tape");
    assert!(e.to_string().contains("no backward"), "{e}");
}
