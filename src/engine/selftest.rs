//! `emerald-wgpu selftest`: every op family's GPU-vs-CPU comparison, forward and backward,
//! on seeded inputs at a few awkward shapes, on this adapter — whether this driver computes
//! what the CPU reference computes. Variant families (`matmul`, `attention`) are checked
//! for every variant the adapter can run, each as its own line.
//!
//! Tolerances are the kernel tests' (each stated where it is used): f32 against the f64
//! reference, so a few ulp for elementwise and row ops and √K-growing error for dot products.

use super::check::{Comparison, Seeded, backprop, compare};
use super::variants;
use super::{Gpu, ops};
use crate::cpu::{self, CpuTensor};
use crate::error::Result;
use std::time::Instant;

/// One family's outcome.
#[derive(Debug, Clone)]
pub struct FamilyResult {
    /// `matmul:tiled`, `softmax`, …
    pub family: String,
    pub comparisons: usize,
    /// The worst comparison: what it was and its error against its tolerance.
    pub worst_what: String,
    pub worst_error: f64,
    pub worst_tolerance: f64,
    /// The first failure: a comparison out of tolerance, or an error from the device.
    pub failure: Option<String>,
    pub seconds: f64,
}

impl FamilyResult {
    pub fn ok(&self) -> bool {
        self.failure.is_none()
    }
}

/// Collects one family's comparisons.
struct Acc {
    n: usize,
    worst: Option<(String, Comparison)>,
    failure: Option<String>,
}

impl Acc {
    fn check(&mut self, what: &str, got: &[f32], want: &CpuTensor, atol: f64, rtol: f64) {
        let c = compare(got, want, atol, rtol);
        self.n += 1;
        if let Some(f) = &c.failure
            && self.failure.is_none()
        {
            self.failure = Some(format!("{what}{f}"));
        }
        if self
            .worst
            .as_ref()
            .is_none_or(|(_, w)| c.ratio() > w.ratio())
        {
            self.worst = Some((what.to_string(), c));
        }
    }
}

type Check = fn(&Gpu, &mut Acc) -> Result<()>;

/// The families in the order they run: (name, variant family it is checked per, check).
const FAMILIES: &[(&str, Option<&str>, Check)] = &[
    ("elementwise", None, elementwise),
    ("shape", None, shape),
    ("reduce", None, reduce),
    ("softmax", None, softmax),
    ("layer_norm", None, layer_norm),
    ("matmul", Some("matmul"), matmul),
    ("conv2d", Some("conv"), conv2d),
    ("attention", Some("attention"), attention),
    ("mha", Some("mha"), mha),
    ("categorical_kl", None, categorical_kl),
    ("symlog_twohot", None, symlog_twohot),
    ("squared_error", None, squared_error),
    ("maskgit", Some("maskgit"), maskgit),
    ("embedding", None, embedding),
    ("random", None, random),
];

/// Names `selftest --only` takes.
pub fn family_names() -> Vec<&'static str> {
    FAMILIES.iter().map(|f| f.0).collect()
}

/// Runs every family (or those named in `only`), reporting each as it ends. Device errors
/// are failures of the family they happen in, not of the run. The kernel selection of `g`
/// is restored afterwards for families checked per variant.
pub fn run(
    g: &Gpu,
    only: &[String],
    mut report: impl FnMut(&FamilyResult),
) -> Result<Vec<FamilyResult>> {
    for o in only {
        if !FAMILIES.iter().any(|f| f.0 == o) {
            return Err(crate::Error::Invalid(format!(
                "selftest --only {o}: no such family; families: {}",
                family_names().join(", ")
            )));
        }
    }
    let mut out = Vec::new();
    for &(name, per_variant, check) in FAMILIES {
        if !only.is_empty() && !only.iter().any(|o| o == name) {
            continue;
        }
        let runs: Vec<(String, Option<String>)> = match per_variant {
            None => vec![(name.to_string(), None)],
            Some(fam) => variants::family(fam)
                .map(|f| f.variants)
                .unwrap_or(&[])
                .iter()
                .filter(|v| g.variant_unsupported(fam, v.name).is_none())
                .map(|v| {
                    (
                        format!("{name}:{}", v.name),
                        Some(format!("{fam}={}", v.name)),
                    )
                })
                .collect(),
        };
        let before = g.kernel_choices_raw();
        for (label, force) in runs {
            let t0 = Instant::now();
            let mut acc = Acc {
                n: 0,
                worst: None,
                failure: None,
            };
            let res = force
                .as_deref()
                .map_or(Ok(()), |f| g.force_kernels(f))
                .and_then(|()| check(g, &mut acc))
                .and_then(|()| g.finish());
            if let Err(e) = res {
                // The device must be usable for the next family: drop what the error left.
                let _ = g.finish();
                acc.failure.get_or_insert(format!("device error: {e}"));
            }
            let (worst_what, worst_error, worst_tolerance) = match &acc.worst {
                Some((w, c)) => (w.clone(), c.worst_error, c.worst_tolerance),
                None => (String::new(), 0.0, 0.0),
            };
            let r = FamilyResult {
                family: label,
                comparisons: acc.n,
                worst_what,
                worst_error,
                worst_tolerance,
                failure: acc.failure,
                seconds: t0.elapsed().as_secs_f64(),
            };
            report(&r);
            out.push(r);
        }
        g.restore_kernel_choices(before);
    }
    Ok(out)
}

fn read(t: &super::Tensor) -> Result<Vec<f32>> {
    t.to_vec()
}

fn grad(t: &super::Tensor) -> Result<Vec<f32>> {
    match t.grad() {
        Some(gr) => gr.to_vec(),
        None => Err(crate::Error::Invalid(format!(
            "no gradient reached `{}`",
            t.name()
        ))),
    }
}

/// Unary maps (a few ulp of f32 transcendentals: 1e-5 absolute and relative) and broadcast
/// binaries, forward and backward, at sizes 1, 17, 257.
fn elementwise(g: &Gpu, acc: &mut Acc) -> Result<()> {
    use ops::{BinaryOp, UnaryOp};
    let mut r = Seeded::new(1);
    // The last is large: more than one grid row of workgroups.
    for n in [1, 17, 257, (1 << 20) + 3] {
        for op in [
            UnaryOp::Tanh,
            UnaryOp::Exp,
            UnaryOp::Sigmoid,
            UnaryOp::Silu,
            UnaryOp::Softplus,
            UnaryOp::Symlog,
        ] {
            let (x, xc) = r.pair(g, &[n], -2.0, 2.0, true)?;
            let w = r.cpu(&[n], -1.0, 1.0);
            backprop(g, &w, || ops::unary(&x, op))?;
            let y = g.no_grad(|| ops::unary(&x, op))?;
            let what = format!("{op:?} ({n})");
            acc.check(&what, &read(&y)?, &cpu::unary(&xc, op), 1e-5, 1e-5);
            acc.check(
                &format!("d {what}"),
                &grad(&x)?,
                &cpu::unary_backward(&xc, &w, op),
                1e-5,
                1e-5,
            );
        }
    }
    for (sa, sb) in [(vec![17, 3], vec![3]), (vec![3, 1, 5], vec![1, 17, 5])] {
        for op in [BinaryOp::Add, BinaryOp::Mul, BinaryOp::Div] {
            let (a, ac) = r.pair(g, &sa, 0.5, 2.0, true)?;
            let (b, bc) = r.pair(g, &sb, 0.5, 2.0, true)?;
            let want = cpu::binary(&ac, &bc, op);
            let w = r.cpu(&want.shape, -1.0, 1.0);
            backprop(g, &w, || ops::binary(&a, &b, op))?;
            let y = g.no_grad(|| ops::binary(&a, &b, op))?;
            let (da, db) = cpu::binary_backward(&ac, &bc, &w, op);
            let what = format!("{op:?} {sa:?}·{sb:?}");
            acc.check(&what, &read(&y)?, &want, 1e-6, 1e-6);
            // Broadcast gradients are sums over up to 17 terms.
            acc.check(&format!("da {what}"), &grad(&a)?, &da, 1e-5, 1e-5);
            acc.check(&format!("db {what}"), &grad(&b)?, &db, 1e-5, 1e-5);
        }
    }
    Ok(())
}

/// Permute, slice and concat (1, 3, 7 and 13 parts: across the six a concat dispatch takes,
/// one large), forward and backward, and four slices written in place (across the three a
/// dispatch takes): exact copies, tolerance 0.
fn shape(g: &Gpu, acc: &mut Acc) -> Result<()> {
    let mut r = Seeded::new(12);
    for (s, perm) in [(vec![3, 17], vec![1, 0]), (vec![2, 3, 257], vec![2, 0, 1])] {
        let (x, xc) = r.pair(g, &s, -1.0, 1.0, true)?;
        let want = cpu::permute(&xc, &perm);
        let w = r.cpu(&want.shape, -1.0, 1.0);
        backprop(g, &w, || ops::permute(&x, &perm))?;
        let what = format!("permute {s:?} {perm:?}");
        acc.check(
            &what,
            &read(&g.no_grad(|| ops::permute(&x, &perm))?)?,
            &want,
            0.0,
            0.0,
        );
        let mut inv = vec![0; perm.len()];
        for (d, &p) in perm.iter().enumerate() {
            inv[p] = d;
        }
        acc.check(
            &format!("d {what}"),
            &grad(&x)?,
            &cpu::permute(&w, &inv),
            0.0,
            0.0,
        );
    }
    for (s, axis, start, len) in [(vec![17, 3], 0, 16, 1), (vec![3, 257, 2], 1, 100, 157)] {
        let (x, xc) = r.pair(g, &s, -1.0, 1.0, true)?;
        let want = cpu::slice(&xc, axis, start, len);
        let w = r.cpu(&want.shape, -1.0, 1.0);
        backprop(g, &w, || ops::slice(&x, axis, start, len))?;
        let what = format!("slice {s:?} axis {axis} {start}..{}", start + len);
        let y = g.no_grad(|| ops::slice(&x, axis, start, len))?;
        acc.check(&what, &read(&y)?, &want, 0.0, 0.0);
        let dw = cpu::slice_backward(&s, axis, start, &w);
        acc.check(&format!("d {what}"), &grad(&x)?, &dw, 0.0, 0.0);
    }
    for (parts, rows, cols, axis) in [
        (1, 3, 2, 1),
        (3, 17, 1, 1),
        (7, 1, 3, 0),
        (13, 2, 5, 1),
        (2, 64, 4099, 1),
    ] {
        let mut xs = Vec::new();
        for i in 0..parts {
            let shape = if axis == 0 {
                [cols + i % 3, rows]
            } else {
                [rows, cols + i % 3]
            };
            xs.push(r.pair(g, &shape, -1.0, 1.0, true)?);
        }
        let ts: Vec<&super::Tensor> = xs.iter().map(|x| &x.0).collect();
        let cs: Vec<&CpuTensor> = xs.iter().map(|x| &x.1).collect();
        let want = cpu::concat(&cs, axis);
        let w = r.cpu(&want.shape, -1.0, 1.0);
        backprop(g, &w, || ops::concat(&ts, axis))?;
        let what = format!("concat of {parts} along {axis} into {:?}", want.shape);
        acc.check(
            &what,
            &read(&g.no_grad(|| ops::concat(&ts, axis))?)?,
            &want,
            0.0,
            0.0,
        );
        let mut start = 0;
        for (t, c) in &xs {
            let dw = cpu::slice(&w, axis, start, c.shape[axis]);
            acc.check(&format!("d {what}, from {start}"), &grad(t)?, &dw, 0.0, 0.0);
            start += c.shape[axis];
        }
    }
    // Slices written in place, three a dispatch (the ring cache's step): each destination
    // against its CPU concat of the rows before, the slice and the rows after.
    let mut dsts = Vec::new();
    let mut wants = Vec::new();
    let mut srcs = Vec::new();
    for (rows, len, cols, at) in [(4, 9, 8, 3), (2, 17, 1, 16), (3, 5, 257, 0), (1, 3, 2, 1)] {
        let (d, dc) = r.pair(g, &[rows, len, cols], -1.0, 1.0, false)?;
        let (s, sc) = r.pair(g, &[rows, 1, cols], -1.0, 1.0, false)?;
        let before = cpu::slice(&dc, 1, 0, at);
        let after = cpu::slice(&dc, 1, at + 1, len - at - 1);
        wants.push(cpu::concat(&[&before, &sc, &after], 1));
        dsts.push(d);
        srcs.push(s);
    }
    let writes: Vec<_> = (0..dsts.len())
        .map(|i| (&dsts[i], 1, [3, 16, 0, 1][i], &srcs[i]))
        .collect();
    ops::write_slices(&writes)?;
    for (i, (d, want)) in dsts.iter().zip(&wants).enumerate() {
        acc.check(
            &format!("write_slices, destination {i}"),
            &read(d)?,
            want,
            0.0,
            0.0,
        );
    }
    Ok(())
}

/// Sum, mean and max over each axis of (3, 17, 5) and a 257-long row; sums of ≤ 257 terms.
fn reduce(g: &Gpu, acc: &mut Acc) -> Result<()> {
    use ops::ReduceOp;
    let mut r = Seeded::new(2);
    for shape in [vec![3, 17, 5], vec![2, 257]] {
        for axis in 0..shape.len() {
            for op in [ReduceOp::Sum, ReduceOp::Mean, ReduceOp::Max] {
                let (x, xc) = r.pair(g, &shape, -1.0, 1.0, true)?;
                let want = cpu::reduce(&xc, axis, op, false);
                let w = r.cpu(&want.shape, -1.0, 1.0);
                backprop(g, &w, || ops::reduce(&x, axis, op, false))?;
                let y = g.no_grad(|| ops::reduce(&x, axis, op, false))?;
                let what = format!("{op:?} axis {axis} of {shape:?}");
                acc.check(&what, &read(&y)?, &want, 1e-5, 1e-5);
                acc.check(
                    &format!("d {what}"),
                    &grad(&x)?,
                    &cpu::reduce_backward(&xc, axis, op, &w),
                    1e-6,
                    1e-5,
                );
            }
        }
    }
    Ok(())
}

/// Softmax and log-softmax over rows of 1, 17 and 257.
fn softmax(g: &Gpu, acc: &mut Acc) -> Result<()> {
    let mut r = Seeded::new(3);
    for shape in [vec![3, 1], vec![5, 17], vec![2, 257]] {
        for log in [false, true] {
            let (x, xc) = r.pair(g, &shape, -4.0, 4.0, true)?;
            let w = r.cpu(&shape, -1.0, 1.0);
            let f = || {
                if log {
                    ops::log_softmax(&x)
                } else {
                    ops::softmax(&x)
                }
            };
            backprop(g, &w, f)?;
            let y = g.no_grad(f)?;
            let what = format!("softmax log={log} {shape:?}");
            acc.check(&what, &read(&y)?, &cpu::softmax(&xc, log), 1e-6, 1e-5);
            acc.check(
                &format!("d {what}"),
                &grad(&x)?,
                &cpu::softmax_backward(&xc, &w, log),
                1e-6,
                1e-5,
            );
        }
    }
    Ok(())
}

/// Layer norm over rows of 3, 17 and 257 (the kernel tests' tolerances).
fn layer_norm(g: &Gpu, acc: &mut Acc) -> Result<()> {
    let mut r = Seeded::new(4);
    for shape in [vec![4, 3], vec![3, 17], vec![2, 257]] {
        let c = shape[1];
        let (x, xc) = r.pair(g, &shape, -2.0, 2.0, true)?;
        let (gm, gc) = r.pair(g, &[c], 0.5, 1.5, true)?;
        let (bt, bc) = r.pair(g, &[c], -0.5, 0.5, true)?;
        let w = r.cpu(&shape, -1.0, 1.0);
        backprop(g, &w, || ops::layer_norm(&x, &gm, &bt, 1e-5))?;
        let y = g.no_grad(|| ops::layer_norm(&x, &gm, &bt, 1e-5))?;
        let what = format!("layer_norm {shape:?}");
        acc.check(
            &what,
            &read(&y)?,
            &cpu::layer_norm(&xc, &gc, &bc, 1e-5),
            2e-5,
            1e-5,
        );
        let (dx, dg, db) = cpu::layer_norm_backward(&xc, &gc, &w, 1e-5);
        acc.check(&format!("dx {what}"), &grad(&x)?, &dx, 1e-4, 1e-4);
        acc.check(&format!("dgamma {what}"), &grad(&gm)?, &dg, 1e-4, 1e-5);
        acc.check(&format!("dbeta {what}"), &grad(&bt)?, &db, 1e-4, 1e-5);
    }
    // Fused with the SiLU that follows it in the model: against the two references composed.
    let shape = [5, 33];
    let (x, xc) = r.pair(g, &shape, -2.0, 2.0, true)?;
    let (gm, gc) = r.pair(g, &[33], 0.5, 1.5, true)?;
    let (bt, bc) = r.pair(g, &[33], -0.5, 0.5, true)?;
    let w = r.cpu(&shape, -1.0, 1.0);
    backprop(g, &w, || ops::layer_norm_silu(&x, &gm, &bt, 1e-3))?;
    let y = g.no_grad(|| ops::layer_norm_silu(&x, &gm, &bt, 1e-3))?;
    let pre = cpu::layer_norm(&xc, &gc, &bc, 1e-3);
    let what = format!("layer_norm_silu {shape:?}");
    let want = cpu::unary(&pre, ops::UnaryOp::Silu);
    acc.check(&what, &read(&y)?, &want, 2e-5, 1e-5);
    let dpre = cpu::unary_backward(&pre, &w, ops::UnaryOp::Silu);
    let (dx, dg, db) = cpu::layer_norm_backward(&xc, &gc, &dpre, 1e-3);
    acc.check(&format!("dx {what}"), &grad(&x)?, &dx, 1e-4, 1e-4);
    acc.check(&format!("dgamma {what}"), &grad(&gm)?, &dg, 1e-4, 1e-5);
    acc.check(&format!("dbeta {what}"), &grad(&bt)?, &db, 1e-4, 1e-5);
    Ok(())
}

/// Batched products with every transpose on awkward shapes, through the variant forced by
/// `run`; error grows like √K·ulp: 1e-5·(1 + K/64) absolute plus 1e-5 relative.
fn matmul(g: &Gpu, acc: &mut Acc) -> Result<()> {
    let mut r = Seeded::new(5);
    let tol = |k: usize| 1e-5 * (1.0 + k as f64 / 64.0);
    let shape = |batch: &[usize], a: usize, b: usize| {
        let mut s = batch.to_vec();
        s.extend([a, b]);
        s
    };
    // The last is large: many 64×64 tiles, partial at both edges.
    let cases: [(&[usize], usize, usize, usize); 6] = [
        (&[], 1, 1, 1),
        (&[], 17, 3, 257),
        (&[2], 33, 17, 65),
        (&[], 100, 68, 36),
        (&[], 130, 260, 72),
        (&[], 257, 1024, 300),
    ];
    for (batch, m, k, n) in cases {
        let layouts: &[(bool, bool)] = if m > 200 {
            &[(false, true)]
        } else {
            &[(false, false), (false, true), (true, false), (true, true)]
        };
        for &(ta, tb) in layouts {
            let sa = if ta {
                shape(batch, k, m)
            } else {
                shape(batch, m, k)
            };
            let sb = if tb {
                shape(batch, n, k)
            } else {
                shape(batch, k, n)
            };
            let (a, ac) = r.pair(g, &sa, -1.0, 1.0, true)?;
            let (b, bc) = r.pair(g, &sb, -1.0, 1.0, true)?;
            let want = cpu::matmul(&ac, &bc, ta, tb);
            let w = r.cpu(&want.shape, -1.0, 1.0);
            backprop(g, &w, || ops::matmul(&a, &b, ta, tb))?;
            let y = g.no_grad(|| ops::matmul(&a, &b, ta, tb))?;
            let (da, db) = cpu::matmul_backward(&ac, &bc, ta, tb, &w);
            let what = format!(
                "{sa:?}{} · {sb:?}{}",
                if ta { "ᵀ" } else { "" },
                if tb { "ᵀ" } else { "" }
            );
            let big = m.max(n).max(k);
            acc.check(&what, &read(&y)?, &want, tol(k), 1e-5);
            acc.check(&format!("da {what}"), &grad(&a)?, &da, tol(big), 1e-5);
            acc.check(&format!("db {what}"), &grad(&b)?, &db, tol(big), 1e-5);
            // In a half-precision scope (imagination): `tiled_f16` rounds its operands to
            // f16, every other variant is unchanged; against the reference with the same
            // rounding, only f32 accumulation differs (the kernel tests' tolerance).
            let yh = g.half_precision(|| g.no_grad(|| ops::matmul(&a, &b, ta, tb)))?;
            let half_ref = match g.variant(
                "matmul",
                ops::matmul_shape_class(batch.iter().product(), m, k, n),
            )? {
                "tiled_f16" => cpu::matmul_f16(&ac, &bc, ta, tb),
                _ => want,
            };
            acc.check(
                &format!("half-precision scope {what}"),
                &read(&yh)?,
                &half_ref,
                tol(k),
                1e-5,
            );
        }
    }
    fused_mlp(g, acc, &mut r)
}

/// Under `shuffle`, the fused narrow MLP (`ops::fused_mlp`) too: the `learn` actor head
/// (a latent projection and h, a hidden layer of 128, 3 outputs) and an awkward one (17
/// rows, widths that are not multiples of 8). 1e-4 + 1e-4 relative (the kernel tests':
/// layer norms renormalising f32 sums of up to ~260 terms).
fn fused_mlp(g: &Gpu, acc: &mut Acc, r: &mut Seeded) -> Result<()> {
    // (rows, (P, C, Q, E) of the projection, the row's width, hidden, outputs)
    for (n, (pos, c, q, e), row, hid, outs) in [
        (64, (16, 16, 4, 32), 32, 128, 3),
        (17, (3, 5, 3, 17), 9, 17, 5),
    ] {
        let shapes = [
            vec![1, 1, c, q],
            vec![q],
            vec![q],
            vec![q],
            vec![pos * q, e],
            vec![e],
            vec![e + row, hid],
            vec![hid],
            vec![hid],
            vec![hid, outs],
            vec![outs],
        ];
        // One buffer, as a parameter group holds them; views of it.
        let cw: Vec<CpuTensor> = shapes.iter().map(|sh| r.cpu(sh, -0.5, 0.5)).collect();
        let flat: Vec<f32> = cw.iter().flat_map(|t| t.to_f32()).collect();
        let all = g.upload("mlp weights", &[flat.len()], &flat)?;
        let mut v = Vec::with_capacity(shapes.len());
        let mut off = 0;
        for sh in &shapes {
            let len: usize = sh.iter().product();
            v.push(ops::slice(&all, 0, off, len)?.reshape(sh)?);
            off += len;
        }
        let (z, zc) = r.pair(g, &[n, pos, c], 0.0, 1.0, false)?;
        let (h, hc) = r.pair(g, &[n, row], -1.0, 1.0, false)?;
        let parts = [
            ops::MlpPart::Latent(
                &z,
                ops::Projection {
                    conv: (&v[0], &v[1]),
                    norm: (&v[2], &v[3]),
                    eps: 1e-3,
                    linear: (&v[4], &v[5]),
                },
            ),
            ops::MlpPart::Row(&h),
        ];
        let layers = [
            ops::MlpLayer {
                weight: &v[6],
                bias: None,
                norm: Some(((&v[7], &v[8]), 1e-3)),
                silu: true,
            },
            ops::MlpLayer {
                weight: &v[9],
                bias: Some(&v[10]),
                norm: None,
                silu: false,
            },
        ];
        let Some(y) = g.no_grad(|| ops::fused_mlp(&parts, &layers))? else {
            // Not `shuffle`: the chain runs, checked op by op.
            continue;
        };
        let cparts = [
            cpu::CpuMlpPart::Latent(Box::new(cpu::CpuLatent {
                z: zc,
                conv: (cw[0].clone(), cw[1].clone()),
                norm: (cw[2].clone(), cw[3].clone()),
                eps: 1e-3,
                linear: (cw[4].clone(), cw[5].clone()),
            })),
            cpu::CpuMlpPart::Row(hc),
        ];
        let clayers = [
            cpu::CpuMlpLayer {
                weight: cw[6].clone(),
                bias: None,
                norm: Some(((cw[7].clone(), cw[8].clone()), 1e-3)),
                silu: true,
            },
            cpu::CpuMlpLayer {
                weight: cw[9].clone(),
                bias: Some(cw[10].clone()),
                norm: None,
                silu: false,
            },
        ];
        acc.check(
            &format!("fused mlp N{n} P{pos} C{c} Q{q} E{e} + {row} → {hid} → {outs}"),
            &read(&y)?,
            &cpu::fused_mlp(&cparts, &clayers),
            1e-4,
            1e-4,
        );
    }
    Ok(())
}

/// Convolutions (k4 s2 and k3 s1) and a transposed one, forward and backward; dot products
/// of K²·Cin terms.
fn conv2d(g: &Gpu, acc: &mut Acc) -> Result<()> {
    let mut r = Seeded::new(6);
    let tol = |k: usize| 1e-5 * (1.0 + k as f64 / 64.0);
    // The third has 40 output channels: `conv=packed` runs its own path above 32.
    for (b, h, cin, cout, k, s, p) in [
        (2, 9, 3, 5, 4, 2, 1),
        (1, 7, 4, 3, 3, 1, 1),
        (1, 6, 5, 40, 3, 1, 1),
    ] {
        let (x, xc) = r.pair(g, &[b, h, h, cin], -1.0, 1.0, true)?;
        let (wt, wc) = r.pair(g, &[k, k, cin, cout], -1.0, 1.0, true)?;
        let spec = ops::ConvSpec::new(k, s, p);
        let want = cpu::conv2d(&xc, &wc, None, k, s, [p; 4]);
        let up = r.cpu(&want.shape, -1.0, 1.0);
        backprop(g, &up, || ops::conv2d(&x, &wt, None, spec))?;
        let y = g.no_grad(|| ops::conv2d(&x, &wt, None, spec))?;
        let (dx, dw, _) = cpu::conv2d_backward(&xc, &wc, &up, k, s, [p; 4]);
        let what = format!("conv2d x{:?} k{k} s{s}", xc.shape);
        acc.check(&what, &read(&y)?, &want, tol(k * k * cin), 1e-5);
        acc.check(
            &format!("dx {what}"),
            &grad(&x)?,
            &dx,
            tol(k * k * cout),
            1e-5,
        );
        acc.check(
            &format!("dw {what}"),
            &grad(&wt)?,
            &dw,
            tol(b * h * h),
            1e-5,
        );
    }
    // 36 input channels: the input gradient's product has 36 columns (`packed`'s own path);
    // 8 → 3, the `learn` decoder's last layer: the forward pass in the gather form
    // (`implicit`, `packed`).
    for (b, h, cin, cout, k, s, p) in [(2, 5, 36, 3, 4, 2, 1), (2, 7, 8, 3, 4, 2, 1)] {
        conv_transpose2d(g, acc, &mut r, [b, h, cin, cout, k, s, p])?;
    }
    Ok(())
}

/// One `conv_transpose2d` case of the `conv2d` family: (B, H, Cin, Cout, K, stride, pad).
fn conv_transpose2d(
    g: &Gpu,
    acc: &mut Acc,
    r: &mut Seeded,
    [b, h, cin, cout, k, s, p]: [usize; 7],
) -> Result<()> {
    let tol = |k: usize| 1e-5 * (1.0 + k as f64 / 64.0);
    let (x, xc) = r.pair(g, &[b, h, h, cin], -1.0, 1.0, true)?;
    let (wt, wc) = r.pair(g, &[k, k, cin, cout], -1.0, 1.0, true)?;
    let want = cpu::conv_transpose2d(&xc, &wc, None, k, s, p);
    let up = r.cpu(&want.shape, -1.0, 1.0);
    backprop(g, &up, || ops::conv_transpose2d(&x, &wt, None, k, s, p))?;
    let y = g.no_grad(|| ops::conv_transpose2d(&x, &wt, None, k, s, p))?;
    let (dx, dw, _) = cpu::conv_transpose2d_backward(&xc, &wc, &up, k, s, p);
    let what = &format!("conv_transpose2d x{:?} k{k} s{s}", xc.shape);
    acc.check(what, &read(&y)?, &want, tol(k * k * cin), 1e-5);
    acc.check(
        &format!("dx {what}"),
        &grad(&x)?,
        &dx,
        tol(k * k * cout),
        1e-5,
    );
    acc.check(
        &format!("dw {what}"),
        &grad(&wt)?,
        &dw,
        tol(b * 4 * h * h),
        1e-5,
    );
    Ok(())
}

/// Relative-position attention with cached keys, flags and dropout, all six gradients,
/// through the variant forced by `run` (the kernel tests' tolerances).
fn attention(g: &Gpu, acc: &mut Acc) -> Result<()> {
    let mut r = Seeded::new(7);
    // (B, T, Th, heads, D, context, shifted, dropout)
    for (b, t, th, heads, d, ctx, shifted, drop) in [
        (2, 3, 0, 2, 3, 2, false, 0.0),
        (1, 5, 4, 1, 4, 3, true, 0.0),
        (2, 9, 5, 3, 2, 4, false, 0.3),
        (3, 1, 17, 2, 4, 8, true, 0.0),
    ] {
        let (s, hd) = (th + t, heads * d);
        let shapes = [
            vec![b, t, hd],
            vec![b, s, hd],
            vec![b, s, hd],
            vec![s, hd],
            vec![hd],
            vec![hd],
        ];
        let ts = shapes
            .iter()
            .map(|sh| r.pair(g, sh, -1.0, 1.0, true))
            .collect::<Result<Vec<_>>>()?;
        let fv: Vec<f32> = r
            .vec(b * s, 0.0, 1.0)
            .into_iter()
            .map(|x| if x < 0.1 { 1.0 } else { 0.0 })
            .collect();
        let fl = g.upload("flags", &[b, s], &fv)?;
        let flc = CpuTensor::from_f32(&[b, s], &fv);
        let cfg = ops::RelAttention {
            heads,
            context: ctx,
            shifted,
            dropout: drop,
            seed: 4,
            stream: 2,
        };
        let key = super::rng::stream_key(4, 2);
        let f = || {
            ops::rel_pos_attention(
                &ts[0].0, &ts[1].0, &ts[2].0, &ts[3].0, &ts[4].0, &ts[5].0, &fl, &cfg,
            )
        };
        let (want, _) = cpu::rel_pos_attention(
            &ts[0].1,
            &ts[1].1,
            &ts[2].1,
            &ts[3].1,
            &ts[4].1,
            &ts[5].1,
            &flc,
            heads,
            ctx,
            shifted,
            drop as f64,
            key,
        );
        let w = r.cpu(&want.shape, -1.0, 1.0);
        backprop(g, &w, f)?;
        let y = g.no_grad(f)?;
        let what = format!("B{b} T{t} Th{th} H{heads} D{d} C{ctx} shifted={shifted} drop={drop}");
        acc.check(&what, &read(&y)?, &want, 1e-5, 1e-4);
        let grads = cpu::rel_pos_attention_backward(
            &ts[0].1,
            &ts[1].1,
            &ts[2].1,
            &ts[3].1,
            &ts[4].1,
            &ts[5].1,
            &flc,
            heads,
            ctx,
            shifted,
            drop as f64,
            key,
            &w,
        );
        for (i, name) in ["dq", "dk", "dv", "dpos", "du", "dvb"].iter().enumerate() {
            acc.check(
                &format!("{name} {what}"),
                &grad(&ts[i].0)?,
                &grads[i],
                1e-4,
                1e-4,
            );
        }
    }
    Ok(())
}

/// KL between unimixed categoricals (rows of 1, 17, 32 classes), both gradient sides.
fn categorical_kl(g: &Gpu, acc: &mut Acc) -> Result<()> {
    let mut r = Seeded::new(8);
    for shape in [vec![3, 1], vec![2, 3, 17], vec![17, 32]] {
        for (side, kg) in [(true, ops::KlGrad::A), (false, ops::KlGrad::B)] {
            let (la, ac) = r.pair(g, &shape, -3.0, 3.0, true)?;
            let (lb, bc) = r.pair(g, &shape, -3.0, 3.0, true)?;
            let want = cpu::categorical_kl(&ac, &bc, None, 0.01);
            let w = r.cpu(&want.shape, -1.0, 1.0);
            backprop(g, &w, || ops::categorical_kl(&la, &lb, None, 0.01, kg))?;
            let y = g.no_grad(|| ops::categorical_kl(&la, &lb, None, 0.01, kg))?;
            let what = format!("KL {shape:?} grad to {}", if side { "a" } else { "b" });
            acc.check(&what, &read(&y)?, &want, 1e-5, 1e-4);
            let d = cpu::categorical_kl_backward(&ac, &bc, None, 0.01, &w, side);
            let got = grad(if side { &la } else { &lb })?;
            acc.check(&format!("d {what}"), &got, &d, 1e-5, 1e-4);
        }
    }
    Ok(())
}

/// Symlog two-hot cross-entropy over 255 bins, targets across the bins' range.
fn symlog_twohot(g: &Gpu, acc: &mut Acc) -> Result<()> {
    let mut r = Seeded::new(9);
    for rows in [1, 17] {
        let (l, lc) = r.pair(g, &[rows, ops::TWOHOT_BINS], -2.0, 2.0, true)?;
        let tv: Vec<f32> = r
            .vec(rows, -1.0, 1.0)
            .into_iter()
            .map(|x| x * x.abs() * 400.0)
            .collect();
        let t = g.upload("target", &[rows], &tv)?;
        let tc = CpuTensor::from_f32(&[rows], &tv);
        let want = cpu::symlog_twohot_loss(&lc, &tc);
        let w = r.cpu(&want.shape, -1.0, 1.0);
        backprop(g, &w, || ops::symlog_twohot_loss(&l, &t))?;
        let y = g.no_grad(|| ops::symlog_twohot_loss(&l, &t))?;
        // The kernel tests' tolerances: the target's symlog and its two bin weights are
        // f32 on the GPU (~1e-6 relative), times log-probabilities of a few units.
        let what = format!("twohot {rows}×255");
        acc.check(&what, &read(&y)?, &want, 3e-4, 1e-5);
        acc.check(
            &format!("d {what}"),
            &grad(&l)?,
            &cpu::symlog_twohot_backward(&lc, &tc, &w),
            3e-5,
            1e-5,
        );
    }
    Ok(())
}

/// The reconstruction loss, scale · Σ (a − b)², and both gradients over 1, 257 and
/// 5·64·64 + 5 values (past one 16 384-value chunk, not a multiple of it).
fn squared_error(g: &Gpu, acc: &mut Acc) -> Result<()> {
    let mut r = Seeded::new(43);
    for n in [1, 257, 5 * 64 * 64 + 5] {
        let (a, ac) = r.pair(g, &[n], -0.5, 0.5, true)?;
        let (b, bc) = r.pair(g, &[n], -0.5, 0.5, true)?;
        let scale = 0.125;
        let want = CpuTensor::new(&[1], vec![cpu::squared_error(&ac, &bc, scale)]);
        let w = r.cpu(&[1], -1.0, 1.0);
        backprop(g, &w, || ops::squared_error(&a, &b, scale as f32))?;
        let y = g.no_grad(|| ops::squared_error(&a, &b, scale as f32))?;
        // The kernel test's tolerances: f32 sums of 16 384 squares, then of the partials.
        let what = format!("squared_error {n}");
        acc.check(&what, &read(&y)?, &want, 1e-7, 1e-4);
        let da = cpu::squared_error_backward(&ac, &bc, scale, w.data[0]);
        acc.check(&format!("da {what}"), &grad(&a)?, &da, 1e-7, 1e-6);
        let mut db = da;
        db.data.iter_mut().for_each(|v| *v = -*v);
        acc.check(&format!("db {what}"), &grad(&b)?, &db, 1e-7, 1e-6);
    }
    Ok(())
}

/// MaskGIT's lowest-n selection (exact: a 0/1 mask) over rows of 1, 17 and 257 tokens.
fn maskgit(g: &Gpu, acc: &mut Acc) -> Result<()> {
    let mut r = Seeded::new(10);
    // Both classes: rows of at most 128 tokens and longer ones.
    for (samples, len) in [(1, 1), (3, 17), (5, 64), (2, 257)] {
        let (c, cc) = r.pair(g, &[samples, len], -1.0, 1.0, false)?;
        let counts: Vec<usize> = (0..samples)
            .map(|i| (i * 7 + len / 2) % (len + 1))
            .collect();
        let ct = g.upload(
            "counts",
            &[samples],
            &counts.iter().map(|&x| x as f32).collect::<Vec<_>>(),
        )?;
        let m = ops::maskgit_select(&c, ops::Count::PerSample(&ct))?;
        acc.check(
            &format!("select {samples}×{len}"),
            &read(&m)?,
            &cpu::maskgit_select(&cc, &counts),
            0.0,
            0.0,
        );
    }
    // A decoding pass's fused steps (exact): tokens = where(mask, K, argmax(stoch)), and the
    // merge's kept rows (its sampled rows are the categorical family's draw).
    for (n, l, k) in [(1, 1, 1), (3, 17, 5), (2, 257, 32)] {
        let (st, sc) = r.pair(g, &[n, l, k], 0.0, 1.0, false)?;
        let (pred, _) = r.pair(g, &[n, l, k], -2.0, 2.0, false)?;
        let (lg, lc) = r.pair(g, &[n, l, k], -2.0, 2.0, false)?;
        let mv: Vec<f32> = r
            .vec(n * l, 0.0, 1.0)
            .into_iter()
            .map(|u| if u < 0.5 { 1.0 } else { 0.0 })
            .collect();
        let mask = g.upload("mask", &[n, l], &mv)?;
        let mc = CpuTensor::from_f32(&[n, l], &mv);
        let kt = CpuTensor::from_f32(&[1, 1], &[k as f32]);
        let want = cpu::where_select(&mc, &kt, &cpu::argmax(&sc));
        let what = format!("tokens ({n}, {l}, {k})");
        acc.check(
            &what,
            &read(&ops::maskgit_tokens(&mask, &st, k)?)?,
            &want,
            0.0,
            0.0,
        );
        let (ml, ms) = ops::maskgit_merge(&mask, &pred, &lg, &st, 0.01, 5, 6)?;
        let (ml, ms) = (read(&ml)?, read(&ms)?);
        let kept: Vec<usize> = (0..n * l).filter(|&t| mv[t] == 0.0).collect();
        let pick = |v: &[f32]| -> Vec<f32> {
            kept.iter()
                .flat_map(|&t| v[t * k..(t + 1) * k].to_vec())
                .collect()
        };
        let pick_c = |c: &CpuTensor| -> CpuTensor {
            let d = kept
                .iter()
                .flat_map(|&t| c.data[t * k..(t + 1) * k].to_vec())
                .collect();
            CpuTensor::new(&[kept.len() * k], d)
        };
        let what = format!("merge ({n}, {l}, {k}), kept rows");
        acc.check(
            &format!("{what}: logits"),
            &pick(&ml),
            &pick_c(&lc),
            0.0,
            0.0,
        );
        acc.check(
            &format!("{what}: stoch"),
            &pick(&ms),
            &pick_c(&sc),
            0.0,
            0.0,
        );
        // Under `count`, the step between two passes: its next mask is the CPU's selection of
        // the merged rows' confidences, its tokens where(mask, K, argmax) (both exact).
        let Some(step) = ops::maskgit_step(&pred, Some(&mask), &lg, &st, 0.01, 5, (6, 7), 1, k)?
        else {
            continue;
        };
        let conf = ops::maskgit_confidence(&step.logits, &step.stoch, Some(&mask), 5, 7)?;
        let cc = CpuTensor::from_f32(&[n, l], &read(&conf)?);
        let want_m = cpu::maskgit_select(&cc, &vec![1; n]);
        let classes = cpu::argmax(&CpuTensor::from_f32(&[n, l, k], &read(&step.stoch)?));
        let what = format!("step ({n}, {l}, {k})");
        acc.check(
            &format!("{what}: mask"),
            &read(&step.mask)?,
            &want_m,
            0.0,
            0.0,
        );
        acc.check(
            &format!("{what}: tokens"),
            &read(&step.tokens)?,
            &cpu::where_select(&want_m, &kt, &classes),
            0.0,
            0.0,
        );
        acc.check(
            &format!("{what}: kept logits"),
            &pick(&read(&step.logits)?),
            &pick_c(&lc),
            0.0,
            0.0,
        );
    }
    Ok(())
}

/// Bidirectional multi-head attention off the tape (MaskGIT's), per `mha` variant: awkward
/// sizes (keys not a multiple of the 8 a SIMD group shares, T not of the 8 queries) and the
/// learn preset's shape. f32 softmax products of S terms: 1e-5 + 1e-4 relative (the kernel
/// tests').
fn mha(g: &Gpu, acc: &mut Acc) -> Result<()> {
    let mut r = Seeded::new(12);
    for (b, t, s, heads, d) in [(1, 1, 1, 1, 1), (3, 17, 13, 2, 3), (64, 16, 16, 2, 4)] {
        let (q, qc) = r.pair(g, &[b, t, heads * d], -1.0, 1.0, false)?;
        let (k, kc) = r.pair(g, &[b, s, heads * d], -1.0, 1.0, false)?;
        let (v, vc) = r.pair(g, &[b, s, heads * d], -1.0, 1.0, false)?;
        let y = g.no_grad(|| ops::multi_head_attention(&q, &k, &v, heads, 0.0, 0, 0))?;
        acc.check(
            &format!("mha B{b} T{t} S{s} H{heads} D{d}"),
            &read(&y)?,
            &cpu::multi_head_attention(&qc, &kc, &vc, heads),
            1e-5,
            1e-4,
        );
    }
    // Under `fused`, the whole MaskGIT pass of a narrow predictor too: the `learn` shape and
    // an awkward one (17 positions, 3 heads, two blocks). 1e-4 + 1e-4 relative (the kernel
    // tests': two layer norms a block over some 30 chained f32 ops).
    for (n, pos, groups, k, w, heads, f, o, nb) in [
        (64, 16, 4, 4, 8, 2, 16, 16, 1),
        (3, 17, 3, 5, 12, 3, 7, 17, 2),
    ] {
        let mut shapes: Vec<Vec<usize>> = Vec::new();
        for _ in 0..nb {
            for l in [[w, w], [w, w], [w, w], [w, w]] {
                shapes.extend([l.to_vec(), vec![w]]);
            }
            shapes.extend([vec![w], vec![w], vec![w, f], vec![f], vec![f, w], vec![w]]);
            shapes.extend([vec![w], vec![w]]);
        }
        shapes.extend([vec![w, o], vec![o]]);
        // One buffer, as a parameter group holds them; views of it.
        let cw: Vec<CpuTensor> = shapes.iter().map(|sh| r.cpu(sh, -0.5, 0.5)).collect();
        let flat: Vec<f32> = cw.iter().flat_map(|t| t.to_f32()).collect();
        let all = g.upload("pass weights", &[flat.len()], &flat)?;
        let mut views = Vec::with_capacity(shapes.len());
        let mut off = 0;
        for sh in &shapes {
            let len: usize = sh.iter().product();
            views.push(ops::slice(&all, 0, off, len)?.reshape(sh)?);
            off += len;
        }
        // Reorder (q, k, v, o as listed, then the norms and FFN): `PassBlock`'s fields.
        let gp = |b: usize, i: usize| (&views[16 * b + 2 * i], &views[16 * b + 2 * i + 1]);
        let cp = |b: usize, i: usize| (cw[16 * b + 2 * i].clone(), cw[16 * b + 2 * i + 1].clone());
        let weights = ops::PassWeights {
            blocks: (0..nb)
                .map(|b| ops::PassBlock {
                    q: gp(b, 0),
                    k: gp(b, 1),
                    v: gp(b, 2),
                    o: gp(b, 3),
                    norm1: gp(b, 4),
                    ffn1: gp(b, 5),
                    ffn2: gp(b, 6),
                    norm2: gp(b, 7),
                })
                .collect(),
            out: (&views[16 * nb], &views[16 * nb + 1]),
            heads,
            eps: 1e-6,
        };
        let cblocks: Vec<cpu::CpuPassBlock> = (0..nb)
            .map(|b| cpu::CpuPassBlock {
                q: cp(b, 0),
                k: cp(b, 1),
                v: cp(b, 2),
                o: cp(b, 3),
                norm1: cp(b, 4),
                ffn1: cp(b, 5),
                ffn2: cp(b, 6),
                norm2: cp(b, 7),
            })
            .collect();
        let tv: Vec<f32> = (0..n * pos * groups)
            .map(|_| (r.next_u64() % (k as u64 + 1)) as f32)
            .collect();
        let tokens = g.upload("tokens", &[n, pos, groups], &tv)?;
        let tc = CpuTensor::from_f32(&[n, pos, groups], &tv);
        let (tables, tabc) = r.pair(g, &[groups, k + 1, w], -1.0, 1.0, false)?;
        let (base, bc) = r.pair(g, &[n, pos, w], -1.0, 1.0, false)?;
        let Some(y) = g.no_grad(|| ops::maskgit_predict(&tables, &tokens, &base, &weights))? else {
            // `matmul`: the pass runs as the op chain, checked op by op above and elsewhere.
            continue;
        };
        let out = (cw[16 * nb].clone(), cw[16 * nb + 1].clone());
        acc.check(
            &format!("maskgit pass N{n} P{pos} W{w} H{heads} F{f} O{o} blocks {nb}"),
            &read(&y)?,
            &cpu::maskgit_predict(&tabc, &tc, &bc, &cblocks, &out, heads, 1e-6),
            1e-4,
            1e-4,
        );
    }
    Ok(())
}

/// Embedding rows by index (exact) and the scattered gradient (sums of a few rows).
fn embedding(g: &Gpu, acc: &mut Acc) -> Result<()> {
    let mut r = Seeded::new(11);
    for (v, d, n) in [(1, 1, 3), (17, 5, 33), (257, 3, 17)] {
        let (t, tc) = r.pair(g, &[v, d], -1.0, 1.0, true)?;
        let iv: Vec<f32> = (0..n).map(|_| (r.next_u64() % v as u64) as f32).collect();
        let idx = g.upload("idx", &[n], &iv)?;
        let ic = CpuTensor::from_f32(&[n], &iv);
        let want = cpu::embedding(&tc, &ic);
        let w = r.cpu(&want.shape, -1.0, 1.0);
        backprop(g, &w, || ops::embedding(&t, &idx))?;
        let y = g.no_grad(|| ops::embedding(&t, &idx))?;
        let what = format!("embedding {v}×{d}, {n} indices");
        acc.check(&what, &read(&y)?, &want, 0.0, 0.0);
        acc.check(
            &format!("d {what}"),
            &grad(&t)?,
            &cpu::embedding_backward(&[v, d], &ic, &w),
            1e-6,
            1e-6,
        );
    }
    Ok(())
}

/// Threefry uniforms, bit for bit: the same counters on the GPU and the CPU.
fn random(g: &Gpu, acc: &mut Acc) -> Result<()> {
    for n in [1, 17, 257, 70_001] {
        let u = ops::uniform(g, &[n], 123, n as u64)?;
        acc.check(
            &format!("uniform ({n})"),
            &read(&u)?,
            &cpu::uniform(&[n], 123, n as u64),
            0.0,
            0.0,
        );
    }
    Ok(())
}
