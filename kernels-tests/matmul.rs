//! Batched matmul with transposes: GPU vs CPU on awkward and aligned shapes, every variant
//! forced in turn (general, fast, shuffle, packed: the CPU adapter's; tiled, tiled_vec4: the
//! GPUs'),
//! backward vs CPU, CPU backward vs finite differences.
//!
//! Tolerance: a length-K f32 dot product of values in [−1, 1] has rounding error growing
//! like √K·ulp in practice and K·ulp at worst; 1e-5·(1 + K/64) absolute plus 1e-5 relative
//! covers K up to 1024 with margin.

mod common;
use common::*;
use emerald_wgpu::cpu::{self, CpuTensor};
use emerald_wgpu::engine::ops;

fn tol(k: usize) -> f64 {
    1e-5 * (1.0 + k as f64 / 64.0)
}

fn shape(batch: &[usize], r: usize, c: usize) -> Vec<usize> {
    let mut s = batch.to_vec();
    s.extend([r, c]);
    s
}

/// (batch of a, batch of b, m, k, n): odd sizes for the general kernel, aligned ones (k % 4,
/// n % 4, ≥ 32K MACs) for the fast kernel including partial 64×64 tiles, and shared weights.
/// (batch of a, batch of b, m, k, n)
type Case = (Vec<usize>, Vec<usize>, usize, usize, usize);

fn cases() -> Vec<Case> {
    vec![
        (vec![], vec![], 1, 1, 1),
        (vec![], vec![], 3, 17, 5),
        (vec![], vec![], 17, 3, 257),
        (vec![2], vec![2], 5, 7, 3),
        (vec![3], vec![], 17, 9, 33),
        (vec![], vec![2], 9, 5, 4),
        (vec![], vec![], 64, 64, 64),
        (vec![], vec![], 100, 68, 36),
        (vec![2, 3], vec![2, 3], 40, 20, 44),
        (vec![4], vec![], 33, 128, 68),
        (vec![], vec![], 257, 32, 260),
        // `packed`: partial row, column and K tiles, more than one group of 4 K tiles (added
        // into C), batched with a shared weight across K groups.
        (vec![], vec![], 130, 600, 131),
        (vec![2], vec![], 20, 520, 40),
        // K above one dispatch's 8192: split and summed.
        (vec![], vec![], 3, 8200, 5),
    ]
}

/// Every `matmul` variant, by name.
fn variants() -> Vec<&'static str> {
    emerald_wgpu::engine::variants::family("matmul")
        .expect("matmul family")
        .variants
        .iter()
        .map(|v| v.name)
        .collect()
}

#[test]
fn matmul_matches_cpu_for_every_variant_transpose_and_batch_layout() {
    let Some(g) = gpu() else { return };
    for v in variants() {
        g.force_kernels(&format!("matmul={v}")).expect("force");
        matmul_matches_cpu(&g, v);
    }
}

fn matmul_matches_cpu(g: &emerald_wgpu::Gpu, variant: &str) {
    let mut r = rng(10);
    for (ba, bb, m, k, n) in cases() {
        for (ta, tb) in [(false, false), (false, true), (true, false), (true, true)] {
            let sa = if ta {
                shape(&ba, k, m)
            } else {
                shape(&ba, m, k)
            };
            let sb = if tb {
                shape(&bb, n, k)
            } else {
                shape(&bb, k, n)
            };
            let (a, ac) = pair(g, &mut r, &sa, -1.0, 1.0);
            let (b, bc) = pair(g, &mut r, &sb, -1.0, 1.0);
            let c = ops::matmul(&a, &b, ta, tb).expect("matmul");
            let want = cpu::matmul(&ac, &bc, ta, tb);
            assert_eq!(c.shape(), want.shape.as_slice());
            assert_close(
                &format!("{variant}: {sa:?}{ta} · {sb:?}{tb}"),
                &read(&c),
                &want,
                tol(k),
                1e-5,
            );
        }
    }
}

#[test]
fn matmul_large_matches_cpu_for_every_variant() {
    let Some(g) = gpu() else { return };
    let mut r = rng(11);
    let (m, k, n) = (512, 1024, 516);
    let (a, ac) = pair(&g, &mut r, &[m, k], -1.0, 1.0);
    let (b, bc) = pair(&g, &mut r, &[k, n], -1.0, 1.0);
    let want = cpu::matmul(&ac, &bc, false, false);
    for v in variants() {
        g.force_kernels(&format!("matmul={v}")).expect("force");
        let c = ops::matmul(&a, &b, false, false).expect("matmul");
        assert_close(
            &format!("{v}: 512×1024·1024×516"),
            &read(&c),
            &want,
            tol(k),
            1e-5,
        );
    }
}

#[test]
fn matmul_backward_matches_cpu_and_finite_differences_for_every_variant() {
    let Some(g) = gpu() else { return };
    for v in variants() {
        g.force_kernels(&format!("matmul={v}")).expect("force");
        matmul_backward(&g, v);
    }
}

fn matmul_backward(g: &emerald_wgpu::Gpu, variant: &str) {
    let mut r = rng(12);
    for (ba, bb, m, k, n) in cases() {
        for (ta, tb) in [(false, false), (false, true), (true, false), (true, true)] {
            let sa = if ta {
                shape(&ba, k, m)
            } else {
                shape(&ba, m, k)
            };
            let sb = if tb {
                shape(&bb, n, k)
            } else {
                shape(&bb, k, n)
            };
            let (a, ac) = param_pair(g, &mut r, &sa, -1.0, 1.0);
            let (b, bc) = param_pair(g, &mut r, &sb, -1.0, 1.0);
            let out = cpu::matmul(&ac, &bc, ta, tb).shape;
            let w = cpu_rand(&mut r, &out, -1.0, 1.0);
            let (da, db) = cpu::matmul_backward(&ac, &bc, ta, tb, &w);
            let tape = g.tape().expect("tape");
            let c = ops::matmul(&a, &b, ta, tb).expect("matmul");
            let wt = g.upload("w", &out, &w.to_f32()).expect("w");
            tape.backward(&ops::sum_all(&c.mul(&wt).expect("mul")).expect("sum"))
                .expect("backward");
            let what = format!("{variant}: {sa:?}{ta} · {sb:?}{tb}");
            let big = m.max(n).max(k) as f64;
            assert_close(
                &format!("da {what}"),
                &read(&a.grad().expect("da")),
                &da,
                tol(big as usize),
                1e-5,
            );
            assert_close(
                &format!("db {what}"),
                &read(&b.grad().expect("db")),
                &db,
                tol(big as usize),
                1e-5,
            );
            if m * k * n <= 2000 && variant == "general" {
                check_fd(&format!("a {what}"), &ac, &da, |x| {
                    dot(&cpu::matmul(x, &bc, ta, tb), &w)
                });
                check_fd(&format!("b {what}"), &bc, &db, |x| {
                    dot(&cpu::matmul(&ac, x, ta, tb), &w)
                });
            }
        }
    }
}

/// `ops::linear` (bias fused into the store where the variant can) against the CPU's
/// matmul + bias, forward and every gradient, for every variant, on batched inputs with a
/// shared weight and awkward widths; `ops::linear_relu` the same through a ReLU (the
/// gradient's mask taken from the GPU's own output, so that a pre-activation within
/// rounding of 0 cannot flip it), and bit for bit against `linear` then `relu`.
#[test]
fn linear_with_bias_matches_cpu_for_every_variant() {
    let Some(g) = gpu() else { return };
    let mut r = rng(14);
    for (v, relu) in variants().into_iter().flat_map(|v| [(v, false), (v, true)]) {
        g.force_kernels(&format!("matmul={v}")).expect("force");
        for (lead, inp, out) in [
            (vec![1], 1, 1),
            (vec![3], 17, 5),
            (vec![2, 9], 33, 68),
            (vec![257], 64, 130),
            (vec![4, 16], 48, 32),
        ] {
            let mut sx = lead.clone();
            sx.push(inp);
            let (x, xc) = param_pair(&g, &mut r, &sx, -1.0, 1.0);
            let (w, wc) = param_pair(&g, &mut r, &[inp, out], -1.0, 1.0);
            let (b, bc) = param_pair(&g, &mut r, &[out], -1.0, 1.0);
            let rows: usize = lead.iter().product();
            let x2 = CpuTensor::new(&[rows, inp], xc.data.clone());
            let mut want = cpu::matmul(&x2, &wc, false, false);
            for i in 0..rows {
                for j in 0..out {
                    want.data[i * out + j] += bc.data[j];
                }
            }
            let what = format!("{v}: linear {sx:?} · [{inp}, {out}] + b, relu {relu}");
            let tape = g.tape().expect("tape");
            let y = if relu {
                ops::linear_relu(&x, &w, &b).expect("linear relu")
            } else {
                ops::linear(&x, &w, Some(&b)).expect("linear")
            };
            let mut sy = lead.clone();
            sy.push(out);
            assert_eq!(y.shape(), sy.as_slice());
            let yv = read(&y);
            if relu {
                let pair = g
                    .no_grad(|| ops::linear(&x, &w, Some(&b))?.relu())
                    .expect("pair");
                assert_eq!(yv, read(&pair), "{what}: differs from linear then relu");
                for v in &mut want.data {
                    *v = v.max(0.0);
                }
            }
            assert_close(&what, &yv, &want, tol(inp), 1e-5);
            let mut gw = cpu_rand(&mut r, &[rows, out], -1.0, 1.0);
            let upstream = gw.clone();
            if relu {
                for (gv, y) in gw.data.iter_mut().zip(&yv) {
                    if *y <= 0.0 {
                        *gv = 0.0;
                    }
                }
            }
            let (dx, dw) = cpu::matmul_backward(&x2, &wc, false, false, &gw);
            let mut dbias = vec![0f64; out];
            for row in gw.data.chunks(out) {
                for (d, x) in dbias.iter_mut().zip(row) {
                    *d += x;
                }
            }
            let wt = g.upload("w", &sy, &upstream.to_f32()).expect("w");
            tape.backward(&ops::sum_all(&y.mul(&wt).expect("mul")).expect("sum"))
                .expect("backward");
            let t = tol(inp.max(rows).max(out));
            assert_close(
                &format!("dx {what}"),
                &read(&x.grad().expect("dx")),
                &dx,
                t,
                1e-5,
            );
            assert_close(
                &format!("dw {what}"),
                &read(&w.grad().expect("dw")),
                &dw,
                t,
                1e-5,
            );
            let db = CpuTensor::new(&[out], dbias);
            assert_close(
                &format!("db {what}"),
                &read(&b.grad().expect("db")),
                &db,
                t,
                1e-5,
            );
        }
    }
}

/// `ops::linear_stack`: layers laid out one after the other in a parameter group (as a
/// block's query, key and value) in one dispatch, bit for bit each `linear`; refused (None)
/// when their layout is uneven, and under a gradient.
#[test]
fn linear_stack_is_each_linear_bit_for_bit_in_one_dispatch() {
    use emerald_wgpu::engine::optim::{ParamGroup, ParamInit};
    let Some(g) = gpu() else { return };
    let mut r = rng(15);
    for (rows, inp, out) in [(1, 3, 5), (17, 33, 68), (64, 512, 512), (257, 64, 130)] {
        let shapes = [vec![inp, out], vec![out]];
        let mut inits = Vec::new();
        let names = ["q.w", "q.b", "k.w", "k.b", "v.w", "v.b", "odd"];
        for (i, name) in names.iter().enumerate() {
            let shape: &[usize] = if i == 6 { &[3] } else { &shapes[i % 2] };
            let n: usize = shape.iter().product();
            inits.push(ParamInit {
                name,
                shape,
                values: rand_vec(&mut r, n, -1.0, 1.0),
            });
        }
        // The same layers with a 3-value parameter between the second and the third.
        let mut uneven: Vec<ParamInit> = inits[..4].to_vec();
        uneven.push(ParamInit {
            name: "gap",
            shape: &[3],
            values: vec![0.5; 3],
        });
        uneven.extend(inits[4..6].iter().cloned());
        let group = ParamGroup::new(&g, "stack", inits).expect("group");
        let gap = ParamGroup::new(&g, "uneven", uneven).expect("group");
        let x = g
            .upload("x", &[rows, inp], &rand_vec(&mut r, rows * inp, -1.0, 1.0))
            .expect("x");
        let ps = group.params();
        let layers = [(&ps[0], &ps[1]), (&ps[2], &ps[3]), (&ps[4], &ps[5])];
        let before = g.exec_stats().dispatches;
        let stacked = g
            .no_grad(|| ops::linear_stack(&x, &layers))
            .expect("stack")
            .expect("an even layout on shuffle is stacked");
        assert_eq!(g.exec_stats().dispatches - before, 1, "one dispatch");
        for (i, &(w, b)) in layers.iter().enumerate() {
            let one = g.no_grad(|| ops::linear(&x, w, Some(b))).expect("linear");
            assert_eq!(
                read(&stacked[i]),
                read(&one),
                "layer {i} of {rows}×{inp}·{inp}×{out}"
            );
        }
        let qs = gap.params();
        let uneven = [(&qs[0], &qs[1]), (&qs[2], &qs[3]), (&qs[5], &qs[6])];
        assert!(
            g.no_grad(|| ops::linear_stack(&x, &uneven))
                .expect("uneven")
                .is_none()
        );
        // Parameters that want a gradient: the caller runs each layer on the tape.
        let tape = g.tape().expect("tape");
        assert!(ops::linear_stack(&x, &layers).expect("taped").is_none());
        drop(tape);
    }
}

#[test]
fn matmul_shape_errors_name_the_operands() {
    let Some(g) = gpu() else { return };
    let a = g.zeros(&[3, 4]).expect("a");
    let b = g.zeros(&[5, 6]).expect("b");
    let e = ops::matmul(&a, &b, false, false).expect_err("inner mismatch");
    assert!(e.to_string().contains("inner dimensions 4 and 5"), "{e}");
    let v = g.zeros(&[4]).expect("v");
    let e = ops::matmul(&a, &v, false, false).expect_err("rank 1");
    assert!(e.to_string().contains("rank ≥ 2"), "{e}");
    let x = g.zeros(&[2, 3, 4]).expect("x");
    let y = g.zeros(&[3, 4, 5]).expect("y");
    let e = ops::matmul(&x, &y, false, false).expect_err("batch mismatch");
    assert!(e.to_string().contains("batch"), "{e}");
}

/// `tiled_f16` inside a half-precision scope: f16 operands, f32 accumulation.
///
/// Tolerances: against `cpu::matmul_f16` (operands rounded to nearest even, as LLVM's
/// fptrunc on lavapipe does) only f32 accumulation differs: `tol(k)`. Against the exact f32
/// product, rounding each of a, b ∈ [−1, 1] to f16 moves a product by at most
/// (2u + u²)·|a||b| with u = 2⁻¹¹ (half an f16 ulp), so a K-term sum by at most K·(2u + u²)
/// on top of `tol(k)`; and on K ≥ 64 the f16 path must be visibly not f32 (some element off
/// by more than `tol(k)`), so the test cannot pass on the f32 kernels.
#[test]
fn tiled_f16_in_a_half_precision_scope_matches_the_f16_reference() {
    let Some(g) = gpu() else { return };
    if let Some(why) = g.variant_unsupported("matmul", "tiled_f16") {
        assert!(
            std::env::var("CI").map_or(true, |c| c != "true"),
            "CI=true: matmul=tiled_f16 cannot run here: it {why}"
        );
        eprintln!("SKIPPED tiled_f16: it {why}");
        return;
    }
    g.force_kernels("matmul=tiled_f16").expect("force");
    let mut r = rng(13);
    let u = 2f64.powi(-11);
    let mut visibly_f16 = false;
    for (ba, bb, m, k, n) in cases() {
        for (ta, tb) in [(false, false), (false, true), (true, false), (true, true)] {
            let sa = if ta {
                shape(&ba, k, m)
            } else {
                shape(&ba, m, k)
            };
            let sb = if tb {
                shape(&bb, n, k)
            } else {
                shape(&bb, k, n)
            };
            let (a, ac) = pair(&g, &mut r, &sa, -1.0, 1.0);
            // B a parameter (the weights' case, cached) or not, alternately.
            let (b, bc) = if (m + n) % 2 == 0 {
                param_pair(&g, &mut r, &sb, -1.0, 1.0)
            } else {
                pair(&g, &mut r, &sb, -1.0, 1.0)
            };
            let c = g
                .half_precision(|| g.no_grad(|| ops::matmul(&a, &b, ta, tb)))
                .expect("matmul");
            let got = read(&c);
            let what = format!("tiled_f16: {sa:?}{ta} · {sb:?}{tb}");
            assert_close(
                &what,
                &got,
                &cpu::matmul_f16(&ac, &bc, ta, tb),
                tol(k),
                1e-5,
            );
            let exact = cpu::matmul(&ac, &bc, ta, tb);
            let bound = tol(k) + k as f64 * (2.0 * u + u * u);
            assert_close(&format!("{what} vs f32"), &got, &exact, bound, 0.0);
            if k >= 64 {
                visibly_f16 |= got
                    .iter()
                    .zip(&exact.data)
                    .any(|(x, y)| (f64::from(*x) - y).abs() > tol(k) + 1e-5 * y.abs());
            }
        }
    }
    assert!(
        visibly_f16,
        "no product differed from f32: the f16 path did not run"
    );
}

#[test]
fn tiled_f16_keeps_training_f32_and_never_reads_a_stale_weight_copy() {
    let Some(g) = gpu() else { return };
    if let Some(why) = g.variant_unsupported("matmul", "tiled_f16") {
        assert!(
            std::env::var("CI").map_or(true, |c| c != "true"),
            "CI=true: matmul=tiled_f16 cannot run here: it {why}"
        );
        eprintln!("SKIPPED tiled_f16: it {why}");
        return;
    }
    let mut r = rng(14);
    let (x, xc) = pair(&g, &mut r, &[70, 96], -1.0, 1.0);
    let (w, wc) = param_pair(&g, &mut r, &[96, 68], -1.0, 1.0);
    g.force_kernels("matmul=tiled_vec4").expect("force");
    let f32_result = read(&ops::matmul(&x, &w, false, false).expect("f32"));
    g.force_kernels("matmul=tiled_f16").expect("force");
    // Outside a scope, and recorded on a tape inside one: tiled_vec4's f32 values exactly.
    assert_eq!(
        read(&ops::matmul(&x, &w, false, false).expect("out")),
        f32_result
    );
    let tape = g.tape().expect("tape");
    let y = g
        .half_precision(|| ops::matmul(&x, &w, false, false))
        .expect("recorded");
    assert_eq!(
        read(&y),
        f32_result,
        "a recorded product inside a scope is f32"
    );
    tape.backward(&ops::sum_all(&y).expect("sum"))
        .expect("backward");
    // Inside a scope: one copy of the weight serves both products, dropped at the end.
    let (c1, c2, copies) = g.half_precision(|| {
        g.no_grad(|| {
            let c1 = read(&ops::matmul(&x, &w, false, false).expect("c1"));
            let c2 = read(&ops::matmul(&x, &w, false, false).expect("c2"));
            (c1, c2, g.half_copies())
        })
    });
    assert_eq!(copies, 1, "one f16 copy of the weight");
    assert_eq!(c1, c2);
    assert_close(
        "f16",
        &c1,
        &cpu::matmul_f16(&xc, &wc, false, false),
        tol(96),
        1e-5,
    );
    assert_eq!(g.half_copies(), 0, "copies dropped with the scope");
    // The weight changes between scopes (an update): the next scope reads the new values.
    let w2c = cpu_rand(&mut r, &[96, 68], -1.0, 1.0);
    w.overwrite(&w2c.to_f32()).expect("overwrite");
    let c3 =
        g.half_precision(|| g.no_grad(|| read(&ops::matmul(&x, &w, false, false).expect("c3"))));
    assert_close(
        "f16 after an update",
        &c3,
        &cpu::matmul_f16(&xc, &w2c, false, false),
        tol(96),
        1e-5,
    );
    // Beyond f16's range: clamped to ±65504, never infinite.
    let big = g.upload("big", &[1, 1], &[1.0e6]).expect("big");
    let one = g.param("one", &[1, 1], &[1.0]).expect("one");
    let v = g.half_precision(|| {
        g.no_grad(|| read(&ops::matmul(&big, &one, false, false).expect("big")))
    });
    assert_eq!(v, vec![65504.0]);
}
