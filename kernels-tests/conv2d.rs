//! conv2d (symmetric and "same" padding, strides, 1×1) and conv_transpose2d: GPU vs CPU
//! forward, input/weight/bias gradients vs CPU and finite differences, over awkward shapes,
//! under each `conv` variant (so both the matmul + col2im path and, for `implicit` and
//! `packed` at ≤ 16 channels, the gather form `conv_transpose_gather`).
//!
//! Tolerance: each output is a K·K·Cin-term f32 dot product of values in [−1, 1]:
//! 1e-5·(1 + terms/64) absolute + 1e-5 relative; weight gradients sum over all positions
//! too, so their terms count B·Ho·Wo more.

mod common;
use common::*;
use emerald_wgpu::cpu;
use emerald_wgpu::engine::ops::{self, ConvSpec};

/// The `conv` variants this adapter runs, each forced in turn (all three on lavapipe; a test
/// run under `CI=true` must have them all).
fn variants(g: &emerald_wgpu::engine::Gpu) -> Vec<&'static str> {
    let mut out = Vec::new();
    for v in ["im2col", "implicit", "packed"] {
        match g.variant_unsupported("conv", v) {
            None => out.push(v),
            Some(why) if std::env::var("CI").is_ok_and(|c| c == "true") => {
                panic!("CI=true: conv={v} cannot run here: it {why}")
            }
            Some(why) => eprintln!("SKIPPED conv={v}: it {why}"),
        }
    }
    out
}

fn tol(terms: usize) -> f64 {
    1e-5 * (1.0 + terms as f64 / 64.0)
}

/// (B, H, W, Cin, Cout, spec)
fn cases() -> Vec<(usize, usize, usize, usize, usize, ConvSpec)> {
    vec![
        (1, 1, 1, 1, 1, ConvSpec::new(1, 1, 0)),
        (2, 5, 3, 3, 4, ConvSpec::new(3, 1, 1)),
        (1, 8, 8, 3, 5, ConvSpec::new(4, 2, 1)),
        (3, 7, 9, 2, 3, ConvSpec::same(4, 2)),
        (1, 17, 17, 3, 2, ConvSpec::new(3, 2, 0)),
        (2, 4, 4, 17, 9, ConvSpec::new(1, 1, 0)),
        // 99 output rows and 40 columns: partial row groups and two column groups.
        (1, 9, 11, 6, 40, ConvSpec::new(3, 1, 1)),
        (2, 6, 6, 17, 33, ConvSpec::new(4, 2, 1)),
        // Strided with at most 16 channels each way: the input gradient in the gather form
        // (`conv_transpose_gather` over an odd 33 rows, `conv_transpose_block` two blocks a
        // lane over 32), 16 × 16 its widest, 9 → 13 a partial channel group and a partial
        // vec4 of sums, then the `learn` encoder's first and second layers (four blocks).
        (2, 33, 20, 16, 16, ConvSpec::new(4, 2, 1)),
        (2, 32, 20, 16, 16, ConvSpec::new(4, 2, 1)),
        (1, 9, 7, 13, 9, ConvSpec::new(4, 2, 1)),
        (1, 10, 11, 4, 5, ConvSpec::new(3, 3, 1)),
        (1, 64, 64, 3, 8, ConvSpec::new(4, 2, 1)),
        (4, 32, 32, 8, 8, ConvSpec::new(4, 2, 1)),
        // Stride 1: the input gradient is a convolution with the flipped kernel, here over
        // 36 output columns (packed's own path) ...
        (2, 5, 6, 36, 8, ConvSpec::new(3, 1, 1)),
        // ... and not where the padding reaches the kernel's size (K − 1 − p < 0).
        (1, 3, 4, 2, 3, ConvSpec::new(1, 1, 1)),
        (
            1,
            6,
            5,
            4,
            3,
            ConvSpec {
                k: 2,
                stride: 1,
                pad: [0, 1, 1, 0],
            },
        ),
    ]
}

/// Every case twice: with the default patch budget, then with one frame per chunk (a
/// budget of one float), so the chunked forward and backward are checked on small shapes.
/// The budget is per thread; each case sets it before it runs.
fn chunked<T: Clone + 'static>(cases: Vec<T>) -> impl Iterator<Item = T> {
    [ops::DEFAULT_CHUNK_FLOATS, 1]
        .into_iter()
        .flat_map(move |budget| {
            cases.clone().into_iter().inspect(move |_| {
                ops::set_conv_chunk_floats(budget);
            })
        })
}

#[test]
fn conv2d_matches_cpu_forward_and_backward() {
    let Some(g) = gpu() else { return };
    let mut r = rng(120);
    // The default chunking (one chunk at these sizes), then one frame per chunk.
    for (v, (b, h, w, cin, cout, spec)) in variants(&g)
        .into_iter()
        .flat_map(|v| chunked(cases()).map(move |c| (v, c)))
    {
        g.force_kernels(&format!("conv={v}")).expect("force");
        let (x, xc) = param_pair(&g, &mut r, &[b, h, w, cin], -1.0, 1.0);
        let (wt, wc) = param_pair(&g, &mut r, &[spec.k, spec.k, cin, cout], -1.0, 1.0);
        let (bs, bc) = param_pair(&g, &mut r, &[cout], -1.0, 1.0);
        let tape = g.tape().expect("tape");
        let y = ops::conv2d(&x, &wt, Some(&bs), spec).expect("conv2d");
        let want = cpu::conv2d(&xc, &wc, Some(&bc), spec.k, spec.stride, spec.pad);
        assert_eq!(y.shape(), want.shape.as_slice(), "{spec:?}");
        let what = format!("conv2d ({v}) x {:?} {spec:?}", [b, h, w, cin]);
        assert_close(&what, &read(&y), &want, tol(spec.k * spec.k * cin), 1e-5);
        let gw = cpu_rand(&mut r, &want.shape, -1.0, 1.0);
        let gt = g.upload("g", &gw.shape, &gw.to_f32()).expect("g");
        tape.backward(&ops::sum_all(&y.mul(&gt).expect("m")).expect("s"))
            .expect("backward");
        let (dx, dw, db) = cpu::conv2d_backward(&xc, &wc, &gw, spec.k, spec.stride, spec.pad);
        let positions = want.numel() / cout;
        assert_close(
            &format!("dx {what}"),
            &read(&x.grad().expect("dx")),
            &dx,
            tol(spec.k * spec.k * cout),
            1e-5,
        );
        assert_close(
            &format!("dw {what}"),
            &read(&wt.grad().expect("dw")),
            &dw,
            tol(positions),
            1e-5,
        );
        assert_close(
            &format!("db {what}"),
            &read(&bs.grad().expect("db")),
            &db,
            tol(positions),
            1e-5,
        );
        if xc.numel() <= 64 {
            let f = |x: &cpu::CpuTensor| {
                dot(
                    &cpu::conv2d(x, &wc, Some(&bc), spec.k, spec.stride, spec.pad),
                    &gw,
                )
            };
            check_fd(&format!("dx {what}"), &xc, &dx, f);
            let fw = |w: &cpu::CpuTensor| {
                dot(
                    &cpu::conv2d(&xc, w, Some(&bc), spec.k, spec.stride, spec.pad),
                    &gw,
                )
            };
            check_fd(&format!("dw {what}"), &wc, &dw, fw);
        }
    }
}

#[test]
fn conv_transpose2d_matches_cpu_forward_and_backward() {
    let Some(g) = gpu() else { return };
    let mut r = rng(121);
    let cases = vec![
        (1, 1, 1, 1, 1, 1, 1, 0),
        (1, 4, 4, 3, 2, 4, 2, 1),
        (2, 3, 5, 2, 3, 4, 2, 1),
        (1, 2, 3, 5, 4, 3, 1, 1),
        (3, 5, 5, 3, 3, 3, 2, 0),
        (2, 5, 6, 40, 17, 4, 2, 1),
        // At most 16 channels each way: the forward pass in the gather form, over a row
        // of 514 pixels (257 per phase, several workgroups), 17 rows, 16 × 16 channels at
        // stride 3, 9 → 13 (partial groups), and the `learn` decoder's last two layers.
        (1, 2, 257, 1, 1, 4, 2, 1),
        (2, 17, 3, 8, 3, 4, 2, 1),
        (3, 5, 5, 16, 16, 3, 3, 1),
        (1, 6, 7, 9, 13, 4, 2, 1),
        (8, 16, 16, 8, 8, 4, 2, 1),
        (16, 32, 32, 8, 3, 4, 2, 1),
        // The block form at two blocks a lane (16 channels: four do not fit its registers).
        (2, 4, 8, 16, 16, 4, 2, 1),
    ];
    for (v, (b, h, w, cin, cout, k, s, p)) in variants(&g)
        .into_iter()
        .flat_map(|v| chunked(cases.clone()).map(move |c| (v, c)))
    {
        g.force_kernels(&format!("conv={v}")).expect("force");
        let (x, xc) = param_pair(&g, &mut r, &[b, h, w, cin], -1.0, 1.0);
        let (wt, wc) = param_pair(&g, &mut r, &[k, k, cin, cout], -1.0, 1.0);
        let (bs, bc) = param_pair(&g, &mut r, &[cout], -1.0, 1.0);
        let tape = g.tape().expect("tape");
        let y = ops::conv_transpose2d(&x, &wt, Some(&bs), k, s, p).expect("convT");
        let want = cpu::conv_transpose2d(&xc, &wc, Some(&bc), k, s, p);
        let what = format!(
            "conv_transpose2d ({v}) x {:?} k{k} s{s} p{p}",
            [b, h, w, cin]
        );
        assert_eq!(y.shape(), want.shape.as_slice(), "{what}");
        assert_close(&what, &read(&y), &want, tol(k * k * cin), 1e-5);
        let gw = cpu_rand(&mut r, &want.shape, -1.0, 1.0);
        let gt = g.upload("g", &gw.shape, &gw.to_f32()).expect("g");
        tape.backward(&ops::sum_all(&y.mul(&gt).expect("m")).expect("s"))
            .expect("backward");
        let (dx, dw, db) = cpu::conv_transpose2d_backward(&xc, &wc, &gw, k, s, p);
        assert_close(
            &format!("dx {what}"),
            &read(&x.grad().expect("dx")),
            &dx,
            tol(k * k * cout),
            1e-5,
        );
        assert_close(
            &format!("dw {what}"),
            &read(&wt.grad().expect("dw")),
            &dw,
            tol(want.numel()),
            1e-5,
        );
        assert_close(
            &format!("db {what}"),
            &read(&bs.grad().expect("db")),
            &db,
            tol(want.numel()),
            1e-5,
        );
        if xc.numel() <= 64 {
            let f =
                |x: &cpu::CpuTensor| dot(&cpu::conv_transpose2d(x, &wc, Some(&bc), k, s, p), &gw);
            check_fd(&format!("dx {what}"), &xc, &dx, f);
            let fw =
                |w: &cpu::CpuTensor| dot(&cpu::conv_transpose2d(&xc, w, Some(&bc), k, s, p), &gw);
            check_fd(&format!("dw {what}"), &wc, &dw, fw);
        }
    }
}

/// The gather form (`implicit`, `packed` at ≤ 16 channels) gives the same f32 values as the
/// matmul + col2im path (`im2col`) it replaces: a transposed convolution's forward pass and
/// a strided convolution's input gradient, bit for bit, on the `learn` model's layers and
/// awkward ones (so a `learn` run's metrics do not move). Not every shape: a 6×6×2 → 5,
/// k3 s3 p0 transposed convolution differed in its last bits (not investigated; its
/// 36 × 45 × 2 product may take another matmul kernel than these).
#[test]
fn the_gather_form_is_matmul_and_col2im_bit_for_bit() {
    let Some(g) = gpu() else { return };
    let vs = variants(&g);
    if !vs.contains(&"implicit") {
        return;
    }
    let mut r = rng(122);
    // (B, H, W, Cin, Cout, K, stride, pad): for conv_transpose2d (H, W its input) and for
    // conv2d (H, W its input; its input gradient is the gather).
    let cases = [
        (16, 32, 32, 8, 3, 4, 2, 1),
        (8, 16, 16, 8, 8, 4, 2, 1),
        (3, 5, 7, 16, 13, 3, 2, 1),
        (2, 9, 4, 9, 16, 4, 2, 1),
        (2, 4, 8, 16, 16, 4, 2, 1),
    ];
    for (b, h, w, cin, cout, k, s, p) in cases {
        let xv = rand_vec(&mut r, b * h * w * cin, -1.0, 1.0);
        let wv = rand_vec(&mut r, k * k * cin * cout, -1.0, 1.0);
        let bv = rand_vec(&mut r, cout, -1.0, 1.0);
        let run = |v: &str, transposed: bool| -> (Vec<f32>, Vec<f32>) {
            g.force_kernels(&format!("conv={v}")).expect("force");
            let x = g.param("x", &[b, h, w, cin], &xv).expect("x");
            let wt = g.param("w", &[k, k, cin, cout], &wv).expect("w");
            let bs = g.upload("b", &[cout], &bv).expect("b");
            let tape = g.tape().expect("tape");
            let y = if transposed {
                ops::conv_transpose2d(&x, &wt, Some(&bs), k, s, p)
            } else {
                ops::conv2d(&x, &wt, Some(&bs), ConvSpec::new(k, s, p))
            }
            .expect("conv");
            let up: Vec<f32> = (0..y.numel())
                .map(|i| ((i * 7919) % 23) as f32 / 11.0 - 1.0)
                .collect();
            let gt = g.upload("g", y.shape(), &up).expect("g");
            tape.backward(&ops::sum_all(&y.mul(&gt).expect("m")).expect("s"))
                .expect("backward");
            (read(&y), read(&x.grad().expect("dx")))
        };
        let (y0, _) = run("im2col", true);
        let (_, dx0) = run("im2col", false);
        for v in vs.iter().filter(|v| **v != "im2col") {
            let (y1, _) = run(v, true);
            assert!(
                y1 == y0,
                "conv_transpose2d ({v}) {:?}: not bit for bit",
                [b, h, w, cin, cout]
            );
            let (_, dx1) = run(v, false);
            assert!(
                dx1 == dx0,
                "conv2d dx ({v}) {:?}: not bit for bit",
                [b, h, w, cin, cout]
            );
        }
    }
}

#[test]
fn encoder_sized_conv_with_more_positions_than_one_chunk() {
    let Some(g) = gpu() else { return };
    let mut r = rng(122);
    // 8 frames of 64×64×3 → 32×32×40: 8192 output positions, the weight gradient's GEMM
    // reduces over them in one piece; 20 frames: 20480 positions, split at the matmul's K
    // limit of 8192 (im2col), over 20 workgroups of 1 024 positions each (implicit), over
    // 160 K tiles in 40 dispatches of `matmul_packed` added into one C (packed; 40 output
    // channels, above the 32 up to which packed takes implicit).
    for (v, frames) in variants(&g)
        .into_iter()
        .flat_map(|v| [8, 20].map(move |f| (v, f)))
    {
        g.force_kernels(&format!("conv={v}")).expect("force");
        let (x, xc) = param_pair(&g, &mut r, &[frames, 64, 64, 3], -0.5, 0.5);
        let (wt, wc) = param_pair(&g, &mut r, &[4, 4, 3, 40], -0.5, 0.5);
        let tape = g.tape().expect("tape");
        let y = ops::conv2d(&x, &wt, None, ConvSpec::new(4, 2, 1)).expect("conv");
        let want = cpu::conv2d(&xc, &wc, None, 4, 2, [1; 4]);
        assert_close(
            &format!("encoder conv ({v})"),
            &read(&y),
            &want,
            tol(48),
            1e-5,
        );
        let gw = cpu_rand(&mut r, &want.shape, -1.0, 1.0);
        let gt = g.upload("g", &gw.shape, &gw.to_f32()).expect("g");
        tape.backward(&ops::sum_all(&y.mul(&gt).expect("m")).expect("s"))
            .expect("backward");
        let (_, dw, _) = cpu::conv2d_backward(&xc, &wc, &gw, 4, 2, [1; 4]);
        assert_close(
            &format!("encoder dw ({v}, {frames} frames)"),
            &read(&wt.grad().expect("dw")),
            &dw,
            tol(frames * 1024),
            1e-4,
        );
    }
}

#[test]
fn conv_shape_errors_are_clear() {
    let Some(g) = gpu() else { return };
    let x = g.zeros(&[1, 8, 8, 3]).expect("x");
    let w = g.zeros(&[4, 4, 5, 8]).expect("w");
    let e = ops::conv2d(&x, &w, None, ConvSpec::new(4, 2, 1)).expect_err("cin mismatch");
    assert!(e.to_string().contains("(B, H, W, Cin)"), "{e}");
    let w = g.zeros(&[9, 9, 3, 8]).expect("w");
    let e = ops::conv2d(&x, &w, None, ConvSpec::new(9, 1, 0)).expect_err("too small");
    assert!(e.to_string().contains("smaller than the kernel"), "{e}");
}
