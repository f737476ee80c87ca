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
