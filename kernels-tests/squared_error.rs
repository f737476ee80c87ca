//! Scaled sum of squared errors (the reconstruction loss): GPU vs CPU loss and both
//! gradients on awkward sizes (1, 3, 17, 257, a non-multiple of the 256-element chunk, and
//! the `learn` batch's 64 × 64 × 64 × 3 image values), the CPU gradient vs finite
//! differences, shape errors.
//!
//! Tolerance: the loss sums chunks of 16 384 squares in f32, then the chunks' partials: a
//! relative error of at most (16 384 + n/16 384)·2⁻²⁴ for positive terms, bounded far
//! below by random rounding in practice (~√16 384·2⁻²⁴ ≈ 8e-6): 1e-4 relative. The gradient
//! is one f32 product of three factors per element: 1e-6 relative, 1e-7 absolute. Against
//! the chain it replaces (sub, square, sum, scale, and their backward) it is bit for bit.

mod common;
use common::*;
use emerald_wgpu::cpu;
use emerald_wgpu::engine::ops;

#[test]
fn squared_error_matches_cpu_forward_and_backward() {
    let Some(g) = gpu() else { return };
    let mut r = rng(43);
    for n in [1usize, 3, 17, 257, 1000, 64 * 64 * 64 * 3] {
        let (a, ac) = param_pair(&g, &mut r, &[n], -0.5, 0.5);
        let (b, bc) = param_pair(&g, &mut r, &[n], -0.5, 0.5);
        let scale = 1.0 / 64.0;
        let tape = g.tape().expect("tape");
        let loss = ops::squared_error(&a, &b, scale).expect("loss");
        assert_eq!(loss.shape(), [1]);
        let want = cpu::squared_error(&ac, &bc, f64::from(scale));
        assert_close(
            &format!("loss n={n}"),
            &read(&loss),
            &cpu::CpuTensor::new(&[1], vec![want]),
            1e-7,
            1e-4,
        );
        // An upstream gradient other than 1, through a multiply the tape records.
        let up = 0.75;
        tape.backward(&loss.mul_scalar(up).expect("m")).expect("b");
        let da = cpu::squared_error_backward(&ac, &bc, f64::from(scale), f64::from(up));
        assert_close(
            &format!("da n={n}"),
            &read(&a.grad().expect("da")),
            &da,
            1e-7,
            1e-6,
        );
        let mut db = da.clone();
        db.data.iter_mut().for_each(|v| *v = -*v);
        assert_close(
            &format!("db n={n}"),
            &read(&b.grad().expect("db")),
            &db,
            1e-7,
            1e-6,
        );
        if n <= 17 {
            let f =
                |x: &cpu::CpuTensor| f64::from(up) * cpu::squared_error(x, &bc, f64::from(scale));
            check_fd("squared_error", &ac, &da, f);
        }
    }
}

/// The same f32 values as `sum_all(square(a − b))·scale` and that chain's gradients, bit
/// for bit: a run's metrics do not move when the world model takes the fused op.
#[test]
fn squared_error_is_the_chain_it_replaces_bit_for_bit() {
    let Some(g) = gpu() else { return };
    let mut r = rng(45);
    for n in [1usize, 257, 16384 + 3, 64 * 64 * 64 * 3] {
        let (va, vb) = (
            rand_vec(&mut r, n, -0.5, 0.5),
            rand_vec(&mut r, n, -0.5, 0.5),
        );
        let scale = 1.0 / 64.0;
        let run = |fused: bool| {
            let a = g.param("a", &[n], &va).expect("a");
            let b = g.param("b", &[n], &vb).expect("b");
            let tape = g.tape().expect("tape");
            let loss = if fused {
                ops::squared_error(&a, &b, scale).expect("fused")
            } else {
                let d = a.sub(&b).expect("sub");
                ops::sum_all(&d.square().expect("square"))
                    .expect("sum")
                    .mul_scalar(scale)
                    .expect("scale")
            };
            tape.backward(&loss.mul_scalar(0.75).expect("m"))
                .expect("b");
            (
                read(&loss),
                read(&a.grad().expect("da")),
                read(&b.grad().expect("db")),
            )
        };
        let (fused, chain) = (run(true), run(false));
        assert_eq!(fused.0, chain.0, "loss n={n}");
        assert!(fused.1 == chain.1, "da n={n}: not bit for bit");
        assert!(fused.2 == chain.2, "db n={n}: not bit for bit");
    }
}

#[test]
fn squared_error_of_a_batch_of_images_without_a_tape() {
    // The reconstruction loss's shape, (frames, 64, 64, 3), and no gradient recorded.
    let Some(g) = gpu() else { return };
    let mut r = rng(44);
    let (a, ac) = pair(&g, &mut r, &[5, 64, 64, 3], -1.0, 1.0);
    let (b, bc) = pair(&g, &mut r, &[5, 64, 64, 3], -1.0, 1.0);
    let loss = ops::squared_error(&a, &b, 0.2).expect("loss");
    assert!(!loss.requires_grad());
    let want = cpu::squared_error(&ac, &bc, 0.2);
    assert_close(
        "loss",
        &read(&loss),
        &cpu::CpuTensor::new(&[1], vec![want]),
        1e-7,
        1e-4,
    );
}

#[test]
fn squared_error_shape_errors_are_clear() {
    let Some(g) = gpu() else { return };
    let a = g.zeros(&[4, 3]).expect("a");
    let b = g.zeros(&[3, 4]).expect("b");
    let e = ops::squared_error(&a, &b, 1.0).expect_err("shapes differ");
    assert!(
        e.to_string().contains("must have one non-empty shape"),
        "{e}"
    );
    let z = g.zeros(&[0]).expect("z");
    assert!(ops::squared_error(&z, &z, 1.0).is_err());
}
