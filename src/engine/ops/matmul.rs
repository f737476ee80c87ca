//! Batched matmul with either operand transposed (`shaders/matmul.wgsl`).

use super::same_gpu;
use crate::engine::params::Params;
use crate::engine::tensor::Tensor;
use crate::error::{Error, Result};

/// Below this many multiply-adds the general kernel is used: the fast one's 64×64 tile
/// wastes most of its work on small outputs.
const FAST_MIN_MACS: usize = 1 << 15;

/// Longest K one dispatch takes: the general kernel loops K times (plus its unrolled inner
/// loops) within lavapipe's 65535 loop iterations per invocation.
const MAX_K: usize = 8192;

struct Dims {
    batch_a: Vec<usize>,
    batch_b: Vec<usize>,
    m: usize,
    k: usize,
    n: usize,
}

fn dims(a: &Tensor, b: &Tensor, ta: bool, tb: bool) -> Result<Dims> {
    let (ra, rb) = (a.rank(), b.rank());
    if ra < 2 || rb < 2 {
        return Err(Error::Shape(format!(
            "matmul: `{}` {:?} and `{}` {:?} must both have rank ≥ 2 (reshape a vector to [1, n] or [n, 1])",
            a.name(),
            a.shape(),
            b.name(),
            b.shape()
        )));
    }
    let (am, ak) = (a.shape()[ra - 2], a.shape()[ra - 1]);
    let (bk, bn) = (b.shape()[rb - 2], b.shape()[rb - 1]);
    let (m, k) = if ta { (ak, am) } else { (am, ak) };
    let (k2, n) = if tb { (bn, bk) } else { (bk, bn) };
    let batch_a = a.shape()[..ra - 2].to_vec();
    let batch_b = b.shape()[..rb - 2].to_vec();
    let batch_ok = batch_a.is_empty() || batch_b.is_empty() || batch_a == batch_b;
    if k != k2 || !batch_ok {
        return Err(Error::Shape(format!(
            "matmul: `{}` {:?}{} · `{}` {:?}{}: inner dimensions {k} and {k2} must agree, and \
             batch dimensions must be equal or absent on one side",
            a.name(),
            a.shape(),
            if ta { "ᵀ" } else { "" },
            b.name(),
            b.shape(),
            if tb { "ᵀ" } else { "" },
        )));
    }
    Ok(Dims {
        batch_a,
        batch_b,
        m,
        k,
        n,
    })
}

/// The `matmul` shape class (engine/variants.rs) of a product of `batch` (M, K)·(K, N).
pub(crate) fn shape_class(batch: usize, m: usize, k: usize, n: usize) -> &'static str {
    if batch * m * n * k < 1 << 18 || m < 16 || n < 16 {
        "small"
    } else if m < 64 || n < 64 {
        "thin"
    } else {
        "large"
    }
}

/// C = op(A)·op(B) with no tape; output (batch…, M, N), with the device's `matmul` variant
/// for the shape class.
fn mm_raw(a: &Tensor, b: &Tensor, ta: bool, tb: bool) -> Result<Tensor> {
    mm_variant(a, b, ta, tb, None)
}

/// `mm_raw` with a named `matmul` variant (`None`: the device's choice); tuning times each.
pub(crate) fn mm_variant(
    a: &Tensor,
    b: &Tensor,
    ta: bool,
    tb: bool,
    variant: Option<&'static str>,
) -> Result<Tensor> {
    let d = dims(a, b, ta, tb)?;
    let (m, k, n) = (d.m, d.k, d.n);
    // A weight shared over the batch with A untransposed: fold the batch into M (one GEMM).
    if d.batch_b.is_empty() && !d.batch_a.is_empty() && !ta {
        let rows: usize = d.batch_a.iter().product::<usize>() * m;
        let a2 = super::reshape(&a.detach(), &[rows, k])?;
        let c = mm_variant(&a2, b, false, tb, variant)?;
        let mut out = d.batch_a.clone();
        out.extend([m, n]);
        return super::reshape(&c, &out);
    }
    let batch_dims = if d.batch_a.is_empty() {
        &d.batch_b
    } else {
        &d.batch_a
    };
    let batch: usize = batch_dims.iter().product();
    if batch > 65535 {
        return Err(Error::Shape(format!(
            "matmul: batch of {batch} matrices is above the 65535 one dispatch can take; \
             fold the batch into rows or split it"
        )));
    }
    let mut out = batch_dims.clone();
    out.extend([m, n]);
    let gpu = a.gpu();
    let c = gpu.empty("matmul", &out, false)?;
    if m == 0 || n == 0 {
        return Ok(c);
    }
    if k == 0 {
        super::fill_into(&c, 0.0)?;
        return Ok(c);
    }
    if k > MAX_K {
        // Split K: C = Σ_j op(A)[:, K_j] · op(B)[K_j, :] (see the loop limit in the shader).
        let (ka, kb) = (
            if ta { a.rank() - 2 } else { a.rank() - 1 },
            if tb { b.rank() - 1 } else { b.rank() - 2 },
        );
        let mut acc: Option<Tensor> = None;
        let mut start = 0;
        while start < k {
            let len = MAX_K.min(k - start);
            let ap = super::slice(&a.detach(), ka, start, len)?;
            let bp = super::slice(&b.detach(), kb, start, len)?;
            let part = mm_variant(&ap, &bp, ta, tb, variant)?;
            acc = Some(match acc {
                None => part,
                Some(c) => super::add(&c, &part)?,
            });
            start += len;
        }
        return acc.ok_or_else(|| Error::Shape("matmul: empty K".into()));
    }
    let variant = match variant {
        Some(v) => v,
        None => gpu.variant("matmul", shape_class(batch, m, k, n))?,
    };
    let a_sb = if d.batch_a.is_empty() { 0 } else { m * k };
    let b_sb = if d.batch_b.is_empty() { 0 } else { k * n };
    // vec4 loads: A rows along K and B along N (or K when transposed) in whole quads.
    let vec4_ok = k % 4 == 0 && (tb || n % 4 == 0) && b.off().is_multiple_of(4);
    let fast_ok = vec4_ok && m * n * k >= FAST_MIN_MACS && m >= 16 && n >= 16;
    let vec4_entry = match variant {
        "fast" if fast_ok => Some(("matmul_fast", 64)),
        "tiled_vec4" if vec4_ok => Some(("matmul_tiled_vec4", 64)),
        _ => None,
    };
    if let Some((entry, tile)) = vec4_entry {
        // The vec4 kernels want A rows contiguous along K: transpose a transposed A first
        // (O(MK) next to the O(MNK) product).
        let a_c = if ta {
            let r = a.rank();
            let mut perm: Vec<usize> = (0..r).collect();
            perm.swap(r - 1, r - 2);
            gpu.no_grad(|| super::permute(&a.detach(), &perm))?
        } else {
            a.clone()
        };
        if a_c.off() % 4 == 0 {
            let (b_sk, b_sn) = if tb { (1, k) } else { (n, 1) };
            let p = Params::new()
                .u(m)
                .u(n)
                .u(k)
                .u(batch)
                .u(a_c.off())
                .u(b.off())
                .u(c.off())
                .u(a_sb)
                .u(k)
                .u(1)
                .u(b_sb)
                .u(b_sk)
                .u(b_sn);
            let groups = [
                n.div_ceil(tile) as u32,
                m.div_ceil(tile) as u32,
                batch as u32,
            ];
            gpu.dispatch(
                "matmul",
                entry,
                &[("BT", if tb { 1.0 } else { 0.0 })],
                &[a_c.buf(), b.buf(), c.buf()],
                &p,
                groups,
            )?;
            return Ok(c);
        }
    }
    let (entry, tile) = match variant {
        "tiled" | "tiled_vec4" => ("matmul_tiled", 64),
        "general" | "fast" => ("matmul_general", 32),
        v => {
            return Err(Error::Invalid(format!(
                "matmul: no variant `{v}` (general, fast, tiled, tiled_vec4)"
            )));
        }
    };
    let (a_sm, a_sk) = if ta { (1, m) } else { (k, 1) };
    let (b_sk, b_sn) = if tb { (1, k) } else { (n, 1) };
    let p = Params::new()
        .u(m)
        .u(n)
        .u(k)
        .u(batch)
        .u(a.off())
        .u(b.off())
        .u(c.off())
        .u(a_sb)
        .u(a_sm)
        .u(a_sk)
        .u(b_sb)
        .u(b_sk)
        .u(b_sn);
    let groups = [
        n.div_ceil(tile) as u32,
        m.div_ceil(tile) as u32,
        batch as u32,
    ];
    gpu.dispatch(
        "matmul",
        entry,
        &[],
        &[a.buf(), b.buf(), c.buf()],
        &p,
        groups,
    )?;
    Ok(c)
}

/// `op(a) · op(b)` where op transposes the last two axes when `ta`/`tb` is set.
/// a (…, M, K) [or (…, K, M)], b (…, K, N) [or (…, N, K)] → (…, M, N); batch dimensions
/// equal, or absent on one side (shared over the other's batch).
pub fn matmul(a: &Tensor, b: &Tensor, ta: bool, tb: bool) -> Result<Tensor> {
    same_gpu("matmul", a, b)?;
    let c0 = mm_raw(a, b, ta, tb)?;
    let gpu = a.gpu();
    if !gpu.wants_grad(&[a, b]) {
        return Ok(c0);
    }
    let y = gpu.wrap(
        "matmul",
        c0.0.buf.clone(),
        c0.off(),
        c0.shape().to_vec(),
        true,
    );
    let (ad, bd) = (a.detach(), b.detach());
    gpu.record(
        &y,
        vec![a.clone(), b.clone()],
        Box::new(move |g, needs| {
            let mut r = vec![None, None];
            if needs[0] {
                let da = match (ta, tb) {
                    (false, false) => mm_raw(g, &bd, false, true)?,
                    (false, true) => mm_raw(g, &bd, false, false)?,
                    (true, false) => mm_raw(&bd, g, false, true)?,
                    (true, true) => mm_raw(&bd, g, true, true)?,
                };
                r[0] = Some(super::sum_to(&da, ad.shape())?);
            }
            if needs[1] && bd.rank() == 2 && ad.rank() > 2 && !ta {
                // Shared weight: fold the batch into rows, so the sum over it is the GEMM's.
                let rows = ad.numel() / ad.shape()[ad.rank() - 1];
                let a2 = super::reshape(&ad, &[rows, ad.shape()[ad.rank() - 1]])?;
                let g2 = super::reshape(g, &[rows, g.shape()[g.rank() - 1]])?;
                r[1] = Some(if tb {
                    mm_raw(&g2, &a2, true, false)?
                } else {
                    mm_raw(&a2, &g2, true, false)?
                });
            } else if needs[1] {
                let db = match (ta, tb) {
                    (false, false) => mm_raw(&ad, g, true, false)?,
                    (false, true) => mm_raw(g, &ad, true, false)?,
                    (true, false) => mm_raw(&ad, g, false, false)?,
                    (true, true) => mm_raw(g, &ad, true, true)?,
                };
                r[1] = Some(fold_batch(&db, bd.shape())?);
            }
            Ok(r)
        }),
    );
    Ok(y)
}

/// Sums a per-batch gradient over the batch when the operand had no batch dimensions.
fn fold_batch(d: &Tensor, shape: &[usize]) -> Result<Tensor> {
    if d.shape() == shape {
        return Ok(d.clone());
    }
    super::sum_to(d, shape)
}
